"""Browsable, self-contained HTML reports of finished runs and comparisons of several runs."""

from skilltree.report.compare import write_comparison
from skilltree.report.run_data import find_runs, load_run
from skilltree.report.run_report import REPORT_NAME, write_report
from skilltree.report.tree_view import TreeNode, iter_nodes, tree_view

__all__ = ["REPORT_NAME", "TreeNode", "find_runs", "iter_nodes", "load_run", "tree_view",
           "write_comparison", "write_report"]
