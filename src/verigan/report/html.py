"""A self-contained HTML report of a run: headline numbers, every figure inline (base64 PNG), settings,
network sha256s, versions and timings. It reads a summary and figures; it computes nothing.
"""

from __future__ import annotations

import base64
import html
import io
import json
from collections.abc import Mapping

from matplotlib.figure import Figure

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.6em; } h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ddd; }
.headline { display: flex; gap: 1em; flex-wrap: wrap; }
.card { border: 1px solid #ccc; border-radius: 6px; padding: 0.8em 1.2em; min-width: 14em; }
.card .value { font-size: 1.8em; font-weight: 600; } .card .what { color: #555; font-size: 0.9em; }
table { border-collapse: collapse; font-size: 0.9em; } td, th { border: 1px solid #ddd; padding: 2px 8px; }
td { font-family: ui-monospace, monospace; } figure { margin: 1em 0; } img { max-width: 100%; }
figcaption { color: #555; font-size: 0.9em; } .note { color: #8a4b00; }
"""


def figure_png(fig: Figure, dpi: int = 110) -> bytes:
    """A matplotlib figure as PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _pct(x) -> str:
    return "—" if x is None else f"{100 * x:.1f}%"


def _table(rows: Mapping) -> str:
    cells = "".join(f"<tr><th>{html.escape(str(k))}</th><td>{html.escape(_fmt(v))}</td></tr>" for k, v in rows.items())
    return f"<table>{cells}</table>"


def _fmt(v) -> str:
    if isinstance(v, dict | list):
        return json.dumps(v, default=str)
    return str(v)


def report_page(summary: Mapping, figures: Mapping[str, Figure], *, captions: Mapping[str, str] | None = None) -> str:
    """The HTML page of a run.

    Arguments:
        summary: the run's summary (``summary.json``): keys ``problem``, ``headline``, ``bounds``, ``reach``,
            ``recall``, ``simulate``, ``skipped``, ``settings``, ``networks``, ``versions``, ``timings_s``.
        figures: title -> figure, drawn in order as inline base64 PNG.
        captions: optional title -> how to read the figure.

    Returns:
        A complete HTML document that needs no other file.
    """
    captions = {**CAPTIONS, **(captions or {})}
    h = summary["headline"]
    t = h.get("p2_convergence_time_s")
    r_max = h.get("r_max")
    recall = h.get("recall_certified_lower")
    cards = [
        (
            _pct(h.get("p1_safe_share")),
            "of the cells inside the safe set certified safe (P1)",
            f"{h.get('p1_safe_cells')} of {h.get('p1_cells_inside_safe_set')} cells",
        ),
        (
            "—" if t is None else f"{t:g} s",
            "P2: time until the reachable set stops changing",
            "not converged" if t is None else f"{h.get('p2_final_cells')} cells in the final set",
        ),
        (
            _pct(recall),
            f"recall at r_max = {r_max:g} (certified lower bound)",
            "skipped"
            if recall is None
            else f"between {_pct(recall)} and {_pct(h.get('recall_certified_upper'))}; "
            f"sampling estimate {_pct(h.get('recall_sampled'))}",
        ),
    ]
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>verigan report: {html.escape(str(summary['problem']))}</title>",
        f"<style>{_STYLE}</style></head><body>",
        f"<h1>verigan report: {html.escape(str(summary['problem']))}</h1>",
        f"<p>Problem from <code>{html.escape(str(summary.get('source')))}</code>. "
        "Safe cells are certified: every closed-loop trajectory from them, for every image the generator can "
        "make in its latent box, stays in the safe set. Cells not certified are inconclusive, "
        "not unsafe.</p>",
        '<div class="headline">',
    ]
    for value, what, detail in cards:
        parts.append(
            f'<div class="card"><div class="value">{html.escape(value)}</div>'
            f'<div class="what">{html.escape(what)}</div><div>{html.escape(detail)}</div></div>'
        )
    parts.append("</div>")
    parts.append(_method_block(summary))
    for stage, why in (summary.get("skipped") or {}).items():
        parts.append(f'<p class="note">{html.escape(stage)} skipped: {html.escape(why)}</p>')
    parts.append("<h2>Figures</h2>")
    for title, fig in figures.items():
        data = base64.b64encode(figure_png(fig)).decode("ascii")
        caption = captions.get(title, "")
        parts.append(
            f'<figure><img alt="{html.escape(title)}" src="data:image/png;base64,{data}">'
            f"<figcaption><b>{html.escape(title)}.</b> {html.escape(caption)}</figcaption></figure>"
        )
    for title, key in (
        ("Control bounds", "bounds"),
        ("Reachability", "reach"),
        ("Recall", "recall"),
        ("Networks (sha256)", "networks"),
        ("Timings (s)", "timings_s"),
        ("Versions", "versions"),
        ("Run", "run"),
    ):
        value = summary.get(key)
        if value:
            if key == "networks":
                value = {k: f"{v['file']}  {v['sha256']}" for k, v in value.items()}
            parts.append(f"<h2>{html.escape(title)}</h2>{_table(value)}")
    if summary.get("simulate"):
        parts.append(f"<h2>Simulations</h2>{_table(summary['simulate'])}")
    settings = dict(summary.get("settings") or {})
    inner = settings.pop("settings", None) or {}
    parts.append(f"<h2>Problem</h2>{_table(settings)}")
    if inner:
        parts.append(f"<h2>Settings</h2>{_table(inner)}")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def _method_block(summary: Mapping) -> str:
    """Which reachability method gave the guarantees and, beside the paper's on the same bounds, what it found."""
    h, r = summary["headline"], summary.get("reach") or {}
    method = h.get("reach_method", "paper")
    steps = h.get("steps_per_edge", 1)
    how = {
        "paper": "the paper's successor graph (one steering interval per cell, snapped every step)",
        "subcell": "sub-cell successors (each sub-cell with its own certified steering bounds)",
        "unrolled": f"unrolled edges of {steps} control steps (boxes carried between snaps; P2's fixed point "
        f"is over {steps}-step edges)",
    }.get(method, method)
    text = f'<p class="note">Reachability method: <b>{html.escape(method)}</b>, {html.escape(how)}.</p>'
    if method == "paper" or "paper_p1_safe_cells" not in r:
        return text
    step = h.get("p2_converged_step")
    paper_step = r.get("paper_p2_converged_step")
    rows = [
        ("P1 safe cells", r["paper_p1_safe_cells"], h.get("p1_safe_cells")),
        ("P2 final set (cells)", r["paper_p2_final_cells"], h.get("p2_final_cells")),
        ("P2 converged at step", "—" if paper_step < 0 else paper_step, "—" if step is None else step),
    ]
    cells = "".join(f"<tr><th>{a}</th><td>{b}</td><td>{c}</td></tr>" for a, b, c in rows)
    return text + f"<table><tr><th></th><th>paper</th><th>{html.escape(method)}</th></tr>{cells}</table>"


CAPTIONS = {
    "P1: cells certified safe": "Blue: certified safe (no path in the successor graph reaches a failure "
    "cell). Orange: inconclusive. Grey: failure cells (outside the safe set, e.g. off the runway).",
    "P2: reachable sets": "Cells reachable after t control steps (1 s each) from the initial region; "
    "the last panel is the fixed point, where the set stops changing.",
    "Control bounds": "The certified minimum and maximum steering φ (degrees) over each cell and the "
    "latent box; blank cells have none usable.",
    "Recall curve": "Share of held-out rendered images within distance r of some generated image: the solid "
    "curve (certified upper distances) is a sound lower bound of recall, the other a sound upper bound.",
    "Distance histogram": "Certified distances from each held-out image to the nearest generated image.",
    "Closest and furthest held-out images": "Held-out rendered images beside their nearest generated images.",
    "Closed-loop trajectories": "The controller in closed loop seeing rendered images and generated images "
    "from the same starts; similar behaviour supports the generator as a stand-in for the camera.",
    "Controller predictions": "The controller's predictions along the runs against the true state.",
}
