"""`skilltree report RUN... [-o FILE]`: one run's report, or a comparison of several runs."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import tyro

from skilltree.errors import SkillTreeError
from skilltree.report.compare import write_comparison
from skilltree.report.run_data import find_runs
from skilltree.report.run_report import REPORT_NAME, write_report


@dataclass
class ReportConfig:
    """What `skilltree report` reads and writes."""

    runs: tyro.conf.Positional[list[Path]]
    """Run directories, or folders (e.g. a sweep's) whose finished runs are found by their
    results.json. One run directory gives that run's full report; anything else a comparison."""
    output: Annotated[Path | None, tyro.conf.arg(aliases=("-o",), metavar="FILE")] = None
    """The HTML file to write. Default: report.html inside the one run directory or folder
    given, else ./report.html."""


def run_report(cfg: ReportConfig) -> Path:
    """Write the report `cfg` asks for; return its path. Bad paths raise `ArtifactError`."""
    if not cfg.runs:
        raise SkillTreeError("usage: skilltree report RUN... [-o FILE] (RUN: a run directory "
                             "or a folder of runs, e.g. a sweep's)")
    found = find_runs(cfg.runs)
    single_input = len(cfg.runs) == 1
    default = cfg.runs[0] / REPORT_NAME if single_input else Path(REPORT_NAME)
    out = cfg.output if cfg.output is not None else default
    if single_input and found == [cfg.runs[0]]:
        return write_report(found[0], out)
    return write_comparison(found, out)
