"""The HTML report: self-contained (inline PNGs), the headline numbers, and every image loading in a real
browser (headless Chromium; skipped when it is not installed)."""

from __future__ import annotations

import base64
import re
import shutil
import subprocess

import pytest
from matplotlib.figure import Figure

from verigan.report.html import report_page

SUMMARY = {
    "problem": "demo <&>",
    "source": "demo.toml",
    "headline": {
        "p1_safe_share": 0.625,
        "p1_safe_cells": 5,
        "p1_cells_inside_safe_set": 8,
        "p2_converged_step": 7,
        "p2_convergence_time_s": 7.0,
        "p2_final_cells": 3,
        "r_max": 1.0,
        "recall_certified_lower": 0.25,
        "recall_certified_upper": 0.5,
        "recall_sampled": 0.3,
    },
    "bounds": {"cells": 16},
    "skipped": {"simulate": "simulate = false"},
    "settings": {"grid": [4, 4], "settings": {"tol": 0.01}},
    "networks": {"generator": {"file": "g.nnet", "sha256": "ab" * 32}},
    "versions": {"numpy": "2"},
    "timings_s": {"bounds": 1.5},
}


def _figure(colour: str) -> Figure:
    fig = Figure(figsize=(2, 1.5))
    fig.add_subplot().plot([0, 1], [0, 1], color=colour)
    return fig


def test_page_is_self_contained_with_the_headline():
    page = report_page(SUMMARY, {"One": _figure("red"), "Two": _figure("blue")})
    images = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert len(images) == 2
    assert all(base64.b64decode(i).startswith(b"\x89PNG") for i in images)
    assert "62.5%" in page and "7 s" in page and "25.0%" in page and "between 25.0% and 50.0%" in page
    assert "demo &lt;&amp;&gt;" in page and "ab" * 32 in page and "simulate skipped" in page
    assert "http" not in page.replace("http-equiv", "")  # nothing fetched from elsewhere


def test_missing_headline_numbers_show_a_dash():
    summary = {
        **SUMMARY,
        "headline": {**SUMMARY["headline"], "recall_certified_lower": None, "p2_convergence_time_s": None},
    }
    page = report_page(summary, {})
    assert "not converged" in page and "—" in page


COUNT_IMAGES = (
    '<script>window.addEventListener("load", function () { var im = Array.from(document.images); '
    'document.title = "loaded " + im.filter(function (i) { return i.complete && i.naturalWidth > 0; })'
    '.length + " of " + im.length; });</script></body>'
)


def test_every_image_loads_in_chromium(tmp_path):
    """A real pipeline report (all figure kinds) opened in headless Chromium: every <img> decodes."""
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        pytest.skip("chromium not found: apt-get install -y chromium to check the report in a browser")
    from tests.pipeline._fixtures import write_problem
    from verigan.pipeline import load_problem, run

    problem = load_problem(write_problem(tmp_path / "p", recall_images=2, recall_max_splits=2, simulate=True))
    run(problem, tmp_path / "out")
    page = (tmp_path / "out" / "report.html").read_text()
    n_images = page.count("<img ")
    assert n_images == 8  # safe map, P2, bounds, recall curve, histogram, pairs, trajectories, predictions
    probe = tmp_path / "probe.html"
    probe.write_text(page.replace("</body>", COUNT_IMAGES))
    flags = [
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--no-first-run",
        f"--user-data-dir={tmp_path / 'profile'}",
    ]
    dom = subprocess.run(
        [chromium, *flags, "--virtual-time-budget=10000", "--dump-dom", probe.as_uri()],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert dom.returncode == 0, dom.stderr[-2000:]
    title = re.search(r"<title>([^<]*)</title>", dom.stdout)
    assert title is not None and title.group(1) == f"loaded {n_images} of {n_images}"
