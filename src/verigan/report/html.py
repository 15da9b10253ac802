"""A self-contained HTML report of a run: headline numbers, every figure inline (base64 PNG), settings,
network sha256s, versions and timings. It reads a summary and figures; it computes nothing.
"""

from __future__ import annotations

import base64
import html
import io
from collections.abc import Mapping
from typing import cast

from matplotlib.figure import Figure

_STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.6em; } h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ddd; }
.headline { display: flex; gap: 1em; flex-wrap: wrap; }
.card { border: 1px solid #ccc; border-radius: 6px; padding: 0.8em 1.2em; min-width: 14em; }
.card .value { font-size: 1.8em; font-weight: 600; } .card .what { color: #555; font-size: 0.9em; }
table { border-collapse: collapse; font-size: 0.9em; } td, th { border: 1px solid #ddd; padding: 2px 8px; }
td { font-family: ui-monospace, monospace; } figure { margin: 1em 0; } img { max-width: 100%; }
figcaption { color: #555; font-size: 0.9em; } .note { color: #8a4b00; } .how { color: #333; }
th { text-align: left; font-weight: 600; background: #f6f6f6; } td table { font-size: 1em; margin: 2px 0; }
"""


def figure_png(fig: Figure, dpi: int = 110) -> bytes:
    """A matplotlib figure as PNG bytes."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi)
    return buf.getvalue()


def _pct(x) -> str:
    return "—" if x is None else f"{100 * x:.1f}%"


# Row names for the summary's keys; any other key reads as its words, with its unit suffix spelled out.
LABELS = {
    "both_converged_share": "both bounds within tol",
    "median_gap_deg": "median gap (°)",
    "max_gap_deg": "largest gap (°)",
    "unknown_cells": "cells without usable bounds",
    "unusable_cells": "cells left out of the successor graph",
    "computed_chunks": "chunks computed in this run",
    "reused_chunks": "chunks reused from the store",
    "converged_share": "distances within recall tol",
    "median_upper": "median certified distance (upper bound)",
    "images": "held-out images",
    "workers": "worker processes",
    "ray": "Ray cluster",
    "r_max": "r_max",
    "p_m": "p (m)",
    "theta_deg": "θ (°)",
}
_UNITS = (("_share", ""), ("_deg", " (°)"), ("_m", " (m)"), ("_s", " (s)"))


def _label(key) -> str:
    key = str(key)
    if key in LABELS:
        return LABELS[key]
    if key[:3] in ("p1_", "p2_"):
        return key[:2].upper() + " " + _label(key[3:])
    for suffix, unit in _UNITS:
        if key.endswith(suffix) and len(key) > len(suffix):
            return key[: -len(suffix)].replace("_", " ") + unit
    return key.replace("_", " ")


def _number(v: float | str | None) -> str:
    """Four significant digits (integers in full), a real minus sign, ∞ for infinities."""
    if v is None:
        return "—"
    if isinstance(v, str):
        return v
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        text = f"{v:,}" if abs(v) >= 10_000 else str(v)
    elif v != v:
        return "—"
    elif v in (float("inf"), float("-inf")):
        text = "∞" if v > 0 else "-∞"
    elif v == int(v) and abs(v) < 1e6:
        text = str(int(v))
    else:
        text = f"{v:.4g}"
    return text.replace("-", "−")


def _cell(key, v) -> str:
    """One value as HTML: a number with sensible digits, a share in percent, a list inline, a table nested."""
    if v is None:
        return "—"
    if isinstance(v, str):
        return html.escape({"inf": "∞", "-inf": "−∞", "nan": "—"}.get(v, v))
    if isinstance(v, bool | int | float):
        return _pct(v) if str(key).endswith("_share") and not isinstance(v, bool) else _number(v)
    if isinstance(v, Mapping):
        return _table(v) if v else "—"
    if isinstance(v, list | tuple):
        if key == "grid" and len(v) == 2:
            return " × ".join(_cell(key, x) for x in v)
        if all(isinstance(x, bool | int | float | str) or x is None for x in v):
            return ", ".join(_cell(key, x) for x in v) if v else "—"
        return "<br>".join(_cell(key, x) for x in v)
    return html.escape(str(v))


def _table(rows: Mapping) -> str:
    """Two columns: what (the key in words) and its value; nested mappings become nested tables."""
    cells = "".join(f"<tr><th>{html.escape(_label(k))}</th><td>{_cell(k, v)}</td></tr>" for k, v in rows.items())
    return f"<table>{cells}</table>"


def _columns(rows: Mapping[str, Mapping], first: str) -> str:
    """One row per entry of ``rows`` (named in column ``first``), one column per key of their mappings."""
    keys = list(dict.fromkeys(k for row in rows.values() for k in row))
    head = "".join(f"<th>{html.escape(_label(k))}</th>" for k in [first, *keys])
    body = "".join(
        f"<tr><th>{html.escape(str(name))}</th>" + "".join(f"<td>{_cell(k, row.get(k))}</td>" for k in keys) + "</tr>"
        for name, row in rows.items()
    )
    return f"<table><tr>{head}</tr>{body}</table>"


def _simulations(sim: Mapping) -> str:
    """The closed-loop runs as one small table: a row per start, the end state on each kind of image."""
    kinds = list(sim)
    first = sim[kinds[0]]
    starts = first.get("starts_p_m") or []
    head = "<tr><th rowspan=2>start p (m)</th>" + "".join(
        f"<th colspan=2>on {html.escape(k)} images</th>" for k in kinds
    )
    both = len(kinds) == 2 and all("final_p_m" in sim[k] for k in kinds)
    head += "<th rowspan=2>|Δ final p| (m)</th></tr>" if both else "</tr>"
    head += "<tr>" + "<th>final p (m)</th><th>final θ (°)</th>" * len(kinds) + "</tr>"
    body = []
    for i, p0 in enumerate(starts):
        row = f"<td>{_number(p0)}</td>"
        for k in kinds:
            final_p = sim[k].get("final_p_m", sim[k].get("final_abs_p_m"))
            final_t = sim[k].get("final_theta_deg")
            row += f"<td>{_fmt_at(final_p, i)}</td><td>{_fmt_at(final_t, i)}</td>"
        if both:
            row += f"<td>{_number(round(abs(sim[kinds[0]]['final_p_m'][i] - sim[kinds[1]]['final_p_m'][i]), 2))}</td>"
        body.append(f"<tr>{row}</tr>")
    stayed = ", ".join(f"{html.escape(k)} images {sim[k].get('stayed_on_runway')} of {len(starts)}" for k in kinds)
    note = (
        f"<p>{_number(first.get('duration_s'))} s from θ = 0 at each start; stayed on the runway (|p| ≤ 10 m "
        f"throughout): {stayed}.</p>"
    )
    return f"<table>{head}{''.join(body)}</table>{note}"


def _fmt_at(values, i) -> str:
    if values is None or i >= len(values):
        return "—"
    return _number(round(float(values[i]), 2))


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
    notes = figure_notes(summary)
    for title, fig in figures.items():
        data = base64.b64encode(figure_png(fig)).decode("ascii")
        caption = captions.get(title, "")
        note = f'<br><span class="how">{html.escape(notes[title])}</span>' if title in notes else ""
        parts.append(
            f'<figure><img alt="{html.escape(title)}" src="data:image/png;base64,{data}">'
            f"<figcaption><b>{html.escape(title)}.</b> {html.escape(caption)}{note}</figcaption></figure>"
        )
    for title, key in (
        ("Control bounds", "bounds"),
        ("Reachability", "reach"),
        ("Recall", "recall"),
        ("Simulations", "simulate"),
        ("Networks (sha256)", "networks"),
        ("Timings (s)", "timings_s"),
        ("Versions", "versions"),
        ("Run", "run"),
    ):
        section = summary.get(key)
        if section:
            shown = {"networks": lambda v: _columns(v, "network"), "simulate": _simulations}.get(key, _table)
            parts.append(f"<h2>{html.escape(title)}</h2>{shown(section)}")
    settings = dict(summary.get("settings") or {})
    inner = settings.pop("settings", None) or {}
    parts.append(f"<h2>Problem</h2>{_table(settings)}")
    if inner:
        parts.append(f"<h2>Settings</h2>{_table(inner)}")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def _box(names, lower, upper, units=("m", "°")) -> str:
    return ", ".join(
        f"{n} ∈ [{_number(lo)}, {_number(hi)}]{'' if u == '°' else ' '}{u}"
        for n, lo, hi, u in zip(names, lower, upper, units, strict=False)
        if not (lo in (float("-inf"), "-inf") and hi in (float("inf"), "inf"))
    )


def figure_notes(summary: Mapping) -> dict[str, str]:
    """Figure title -> the method and the settings that made it, in words (from the summary's settings)."""
    problem = summary.get("settings") or {}
    s = problem.get("settings") or {}
    if not s:
        return {}
    names = [n if n != "theta" else "θ" for n in problem.get("state_names", ("p", "θ"))]

    def box(which):
        return _box(names, problem.get(f"{which}_lower", ()), problem.get(f"{which}_upper", ()))

    b = _number(problem.get("latent_bound"))
    grid = problem.get("grid") or ("?", "?")
    cells = f"{grid[0]} × {grid[1]} cells over {box('state')}"
    bounds = (
        f"Method: branch and bound over each cell × latent box [−{b}, {b}]² ({cells}), with α-CROWN linear "
        f"bounds over DeepZ ({s.get('alpha_steps')} slope steps per sub-box) and {s.get('branching')} branching; "
        f"each bound stops at a gap of {_number(s.get('tol'))}° or after {s.get('max_splits')} bisections."
    )
    c = problem.get("coeffs")
    if c and len(c) == 2:
        bounds += f" Control law φ = {_number(c[0])}·p̂ {'−' if c[1] < 0 else '+'} {_number(abs(c[1]))}·θ̂ (°)."
    headline = summary.get("headline") or {}
    method = headline.get("reach_method", "paper")
    if method == "unrolled":
        method += f", {headline.get('steps_per_edge', 1)} control steps per edge"
    reach = (
        f"reachability method {method}; the control bounds of the figure below ({cells}); dynamics "
        f"{problem.get('dynamics')}; safe set "
        f"{box('safe') or 'everything'}; leaving the grid: {s.get('grid_exit')}."
    )
    notes = {
        "P1: cells certified safe": f"Settings: {reach}",
        "P2: reachable sets": f"Settings: initial region {box('initial')}, at most {problem.get('max_steps')} "
        f"steps; {reach}",
        "Control bounds": bounds,
    }
    recall = (
        f"Method: the certified min over z ∈ [−{b}, {b}]² of ‖G(z, s) − o‖₂ for each of {s.get('recall_images')} "
        f"held-out renders at random states (seed {s.get('seed')}), by branch and bound (gap ≤ "
        f"{_number(s.get('recall_tol'))}, at most {s.get('recall_max_splits')} splits per image); r_max = "
        f"{_number(s.get('r_max'))}. The sampling estimate (the paper's) is the min over 1024 latent samples."
    )
    for title in ("Recall curve", "Distance histogram", "Closest and furthest held-out images"):
        notes[title] = recall
    sim = summary.get("simulate") or {}
    if sim:
        first = next(iter(sim.values()))
        starts = ", ".join(_number(p) for p in first.get("starts_p_m", []))
        notes["Closed-loop trajectories"] = notes["Controller predictions"] = (
            f"Settings: starts p = {starts} m, θ = 0, {_number(first.get('duration_s'))} s, a control step per "
            f"second; rendered images with the renderer's nuisance variation, generated images with a fresh "
            f"z ~ U[−{b}, {b}]² at every step (seed {s.get('seed')})."
        )
    return notes


def _method_block(summary: Mapping) -> str:
    """Which reachability method gave the guarantees and, beside the paper's on the same bounds, what it found."""
    h, r = summary["headline"], summary.get("reach") or {}
    method = h.get("reach_method", "paper")
    steps = h.get("steps_per_edge", 1)
    k = 1 << int(r.get("graph_level", 0))
    graph = f"on a graph of {k} × {k} sub-cells per cell, " if k > 1 else ""
    how = {
        "paper": "the paper's successor graph (one steering interval per cell, snapped every step)",
        "subcell": f"sub-cell successors ({graph}steps taken in heading × steering pieces, sub-cells refined "
        "with their own certified steering bounds where it pays)",
        "unrolled": f"unrolled edges of {steps} control steps ({graph}boxes carried between snaps; P2's fixed "
        f"point is over {steps}-step edges)",
    }.get(method, method)
    if r.get("sets_level") is not None:
        k = 1 << int(r["sets_level"])
        how += f"; P2's sets also propagated on {k} × {k} sub-cells per cell and intersected"
    text = f'<p class="note">Reachability method: <b>{html.escape(method)}</b>, {html.escape(how)}.</p>'
    if method == "paper" or "paper_p1_safe_cells" not in r:
        return text
    step = h.get("p2_converged_step")
    paper_step = cast(int, r.get("paper_p2_converged_step"))  # written with paper_p1_safe_cells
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
