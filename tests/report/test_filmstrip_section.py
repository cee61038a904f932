"""The report's filmstrip: the PNG explain wrote, inlined; or why there is none."""

from __future__ import annotations

import base64
import json
import re

from PIL import Image

from skilltree.report import write_report


def _add_filmstrip(run, film: dict) -> None:
    path = run / "explain.json"
    explain = json.loads(path.read_text())
    path.write_text(json.dumps({**explain, "filmstrip": film}))


def test_the_filmstrip_is_inlined_at_its_size(make_run):
    run = make_run("run-a")
    Image.new("RGB", (48, 30), (200, 10, 10)).save(run / "figures" / "filmstrip.png")
    _add_filmstrip(run, {"file": "filmstrip.png", "every_nth_switch": 2, "frames": []})
    page = write_report(run).read_text()
    svg = re.search(r'<svg class="filmstrip" viewBox="0 0 48 30" width="48" height="30".*?'
                    r'href="data:image/png;base64,([A-Za-z0-9+/=]+)"', page)
    assert svg is not None
    assert base64.b64decode(svg.group(1)) == (run / "figures" / "filmstrip.png").read_bytes()
    assert "one of every 2 skill switches" in page
    for needle in ("http://", "https://", "src=", "<link", "url("):
        assert needle not in page, needle  # still self-contained


def test_a_skipped_or_missing_filmstrip_says_why(make_run):
    run = make_run("run-a")
    _add_filmstrip(run, {"skipped": "needs <OSMesa> (apt-get install libosmesa6)"})
    page = write_report(run).read_text()
    assert "not drawn: needs &lt;OSMesa&gt; (apt-get install libosmesa6)" in page
    assert 'class="filmstrip"' not in page
    _add_filmstrip(run, {"file": "filmstrip.png", "every_nth_switch": 1, "frames": []})
    page = write_report(run).read_text()
    assert "figures/filmstrip.png: not written yet" in page


def test_runs_without_a_filmstrip_have_no_section(make_run):
    page = write_report(make_run("run-a")).read_text()
    assert "Filmstrip" not in page
