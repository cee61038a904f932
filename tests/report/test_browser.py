"""The report of a real tiny run, opened in a headless Chromium (Debian's, driven by Playwright).

Checks what only a browser can: the page runs without console errors and loads nothing from
outside itself, the table shows results.json's ACS values, tree nodes expand and collapse, a
decision path lights up on the tree; and it writes screenshots to the test's tmp dir.
"""

from __future__ import annotations

import json
import shutil

import pytest

from skilltree.report import write_comparison

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="no chromium on PATH: install Debian's `chromium` (.ci/run does) to run browser tests",
)


@pytest.fixture
def run_dir(tiny_run):
    """The suite's finished `skilltree run --budget tiny`; its explain stage wrote report.html."""
    return tiny_run[2]


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, headless=True)
        yield b
        b.close()


def _open(browser, path):
    """A page showing `path`, recording console errors and every request it makes."""
    page = browser.new_page(viewport={"width": 1280, "height": 900})
    errors, requests = [], []
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.on("request", lambda r: requests.append(r.url))
    page.goto(path.resolve().as_uri(), wait_until="load")
    return page, errors, requests


def _visible_children(li):
    return li.locator(":scope > details > ul > li")


def _acs_text(row):
    """What a results row's ACS cell shows: 'mean ± std', or 'n/a (why)' for a row the run
    could not produce (the tiny run's paper DC+D)."""
    if row["acs_mean"] is None:
        return f'n/a ({row["unavailable"]})'
    return f'{row["acs_mean"]:.2f} ± {row["acs_std"]:.2f}'


def test_report_in_a_browser(run_dir, browser, tmp_path):
    report = run_dir / "report.html"
    assert report.exists()  # written by the explain stage
    page, errors, requests = _open(browser, report)

    # The results table shows every row of results.json with its ACS.
    rows = json.loads((run_dir / "results.json").read_text())["rows"]
    shown = page.locator("table.results tbody tr")
    assert shown.count() == len(rows)
    for i, row in enumerate(rows):
        tr = shown.nth(i)
        assert tr.locator("th").inner_text() == row["name"]
        assert tr.locator("td.acs .v").inner_text() == _acs_text(row)

    # The explained tree's panel is the one shown; the others are hidden.
    panels = page.locator(".tree-panel")
    visible = page.locator(".tree-panel:not([hidden])")
    trees = json.loads((run_dir / "explain.json").read_text())["trees"]
    assert panels.count() == len(trees) and visible.count() == 1
    assert visible.get_attribute("data-tree") == "DC+D+DAgger"

    # Collapsing the root hides its children; expanding shows them again.
    root = visible.locator("ul.tree > li")
    children = _visible_children(root)
    assert children.count() == 2 and children.first.is_visible()
    root.locator(":scope > details > summary").click()
    assert not children.first.is_visible() and not children.nth(1).is_visible()
    root.locator(":scope > details > summary").click()
    assert children.first.is_visible() and children.nth(1).is_visible()

    # After "Collapse all", clicking the root shows only its children; clicking an inner child
    # reveals that child's children and clicking it again hides them; "Expand all" shows every
    # leaf.
    visible.locator("button[data-action=collapse]").click()
    assert not children.first.is_visible()
    root.locator(":scope > details > summary").click()
    assert children.first.is_visible()
    inner = visible.locator("ul.tree > li > details > ul > li.inner")
    if inner.count():  # a tree deeper than one split
        node = visible.locator(f'li[data-node="{inner.first.get_attribute("data-node")}"]')
        grandchildren = _visible_children(node)
        assert grandchildren.count() == 2 and not grandchildren.first.is_visible()
        node.locator(":scope > details > summary").click()
        assert grandchildren.first.is_visible() and grandchildren.nth(1).is_visible()
        node.locator(":scope > details > summary").click()
        assert not grandchildren.first.is_visible()
    visible.locator("button[data-action=expand]").click()
    leaves = visible.locator("li.leaf")
    assert leaves.count() > 0
    assert all(leaves.nth(i).is_visible() for i in range(leaves.count()))

    # A decision path lights up its nodes on the tree, leaf included, after collapsing all.
    visible.locator("button[data-action=collapse]").click()
    button = page.locator("button[data-action=path]").first
    nodes = button.get_attribute("data-nodes").split()
    button.click()
    lit = visible.locator("li.on-path")
    assert [lit.nth(i).get_attribute("data-node") for i in range(lit.count())] == nodes
    assert lit.last.is_visible() and "leaf" in (lit.last.get_attribute("class") or "")

    shot = tmp_path / "report.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 10_000

    # Another tree's tab shows that tree instead.
    page.get_by_role("tab", name="D", exact=True).click()
    assert page.locator(".tree-panel:not([hidden])").get_attribute("data-tree") == "D"
    assert errors == []
    assert all(url.startswith("file://") for url in requests), requests


def test_comparison_in_a_browser(run_dir, browser, tmp_path):
    other = tmp_path / "runs" / "copy-of-tiny"
    shutil.copytree(run_dir, other)
    out = write_comparison([run_dir, other], tmp_path / "compare.html")
    page, errors, requests = _open(browser, out)
    rows = json.loads((run_dir / "results.json").read_text())["rows"]
    table = page.locator("table.compare")
    assert table.locator("thead th").count() == 3  # policy + two runs
    for i, row in enumerate(rows):
        cells = table.locator("tbody tr").nth(i).locator("td.acs .v")
        assert [cells.nth(j).inner_text() for j in range(2)] == [_acs_text(row)] * 2
    page.screenshot(path=str(tmp_path / "compare.png"), full_page=True)
    assert errors == []
    assert all(url.startswith("file://") for url in requests), requests
