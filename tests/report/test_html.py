"""The HTML report: self-contained (inline PNGs), the headline numbers, and every image loading in a real
browser (headless Chromium; skipped when it is not installed)."""

from __future__ import annotations

import base64
import re
import shutil
import subprocess

import pytest
from matplotlib.figure import Figure

from verigan.report.html import CAPTIONS, report_page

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


FULL = {
    **SUMMARY,
    "bounds": {"cells": 4096, "both_converged_share": 0.81234, "median_gap_deg": 0.00123456, "max_gap_deg": 12.3456},
    "simulate": {
        kind: {
            "starts_p_m": [-8.0, 4.0],
            "duration_s": 20.0,
            "stayed_on_runway": 2,
            "final_abs_p_m": [0.123, 4.1],
            "final_p_m": [-0.123, 4.1 + shift],
            "final_theta_deg": [1.04, -2.0],
        }
        for kind, shift in (("rendered", 0.0), ("generated", 0.5))
    },
    "settings": {
        "grid": [4, 4],
        "state_names": ["p", "theta"],
        "state_lower": [-11.0, -30.0],
        "state_upper": [11.0, 30.0],
        "latent_bound": 0.8,
        "safe_lower": [-10.0, -float("inf")],
        "safe_upper": [10.0, float("inf")],
        "initial_lower": [-10.0, -10.0],
        "initial_upper": [10.0, 10.0],
        "max_steps": 50,
        "dynamics": "taxi",
        "coeffs": [-0.74, -0.44],
        "generator": {"file": "g.nnet", "nnet_normalization": "apply"},
        "settings": {
            "tol": 0.01,
            "max_splits": 250,
            "branching": "mixed",
            "alpha_steps": 4,
            "grid_exit": "clamp",
            "recall_images": 500,
            "recall_tol": 0.01,
            "recall_max_splits": 60,
            "r_max": 1.0,
            "seed": 8,
        },
    },
}


def _text(page: str) -> str:
    return re.sub(r"<[^>]+>", " ", page)


def test_tables_read_as_tables_with_sensible_digits():
    """No raw JSON (braces, quotes, long floats) anywhere; shares in percent, four significant digits; nested
    settings and the networks as tables; the simulation summary as one row per start."""
    page = report_page(FULL, {})
    text = _text(page.split("</style>")[1])
    assert not re.search(r"[{}\[\]\"]", text), re.findall(r".{30}[{}\[\]\"].{30}", text)
    assert all(len(x.replace(".", "").lstrip("0")) <= 4 for x in re.findall(r"\d+\.\d+", text))  # 4 digits at most
    assert "81.2%" in text and "0.001235" in text and "12.35" in text and "−0.74, −0.44" in text
    assert "<th>both bounds within tol</th>" in page and "<th>median gap (°)</th>" in page
    assert "<th>network</th><th>file</th><th>sha256</th>" in page and "<th>nnet normalization</th>" in page
    sim = page.split("<h2>Simulations</h2>")[1].split("<h2>")[0]
    rows = re.findall(r"<tr><td>(.*?)</td></tr>", sim)
    assert [re.split(r"</td><td>", r) for r in rows] == [
        ["−8", "−0.12", "1.04", "−0.12", "1.04", "0"],
        ["4", "4.1", "−2", "4.6", "−2", "0.5"],
    ]
    assert "rendered images 2 of 2" in sim and "20 s" in sim


def test_every_figure_names_its_method_and_settings():
    titles = [*CAPTIONS]
    page = report_page(FULL, {title: _figure("red") for title in titles})
    captions = re.findall(r"<figcaption>(.*?)</figcaption>", page)
    assert len(captions) == len(titles)
    for title, caption in zip(titles, captions, strict=True):
        assert 'class="how"' in caption and ("Method:" in caption or "Settings:" in caption), title
    bounds = captions[titles.index("Control bounds")]
    assert all(w in bounds for w in ("α-CROWN", "mixed branching", "gap of 0.01°", "250 bisections", "4 × 4 cells"))
    assert "φ = −0.74·p̂ − 0.44·θ̂" in bounds and "[−0.8, 0.8]²" in bounds
    recall = captions[titles.index("Recall curve")]
    assert "500" in recall and "60 splits per image" in recall and "r_max = 1" in recall
    assert "initial region p ∈ [−10, 10] m, θ ∈ [−10, 10]°" in captions[titles.index("P2: reachable sets")]
    assert "starts p = −8, 4 m" in captions[titles.index("Closed-loop trajectories")]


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
