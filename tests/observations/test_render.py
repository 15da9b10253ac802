"""The renderer: determinism, agreement with the preprocessing of its own captures, geometry, parameters."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from verigan._errors import InputError
from verigan.observations import preprocess as pp
from verigan.observations import render

STATES = np.array([[0.0, 0.0, 400.0], [-5.0, 12.0, 350.0], [8.0, -25.0, 60.0]])


def plain(**changes) -> render.RendererParams:
    """Markings on a clean runway, no nuisance: for geometry checks."""
    base = render.RendererParams(
        tyre_heavy=0.0,
        tyre_clean=0.0,
        gain_sd=0.0,
        offset_sd=0.0,
        tyre_sd=0.0,
        noise_sd=0.0,
        haze_distance=1e9,
    )
    return replace(base, **changes)


def test_shapes_and_range():
    out = render.render(STATES, seed=0)
    assert out.shape == (3, 8, 16) and out.dtype == np.float32
    assert 0.0 <= out.min() and out.max() <= 1.0
    cap = render.render_capture(STATES[:1], seed=0)
    assert cap.shape == (1, 200, 360) and cap.dtype == np.uint8


def test_deterministic_for_a_seed_and_independent_of_batching():
    a = render.render(STATES, seed=7)
    np.testing.assert_array_equal(a, render.render(STATES, seed=7))
    np.testing.assert_array_equal(a, render.render(STATES, seed=7, batch=1))
    assert not np.array_equal(a, render.render(STATES, seed=8))


def test_render_equals_preprocessed_capture():
    captures = render.render_capture(STATES, seed=3)
    np.testing.assert_array_equal(render.render(STATES, seed=3), pp.from_capture(captures))


def test_progress_callback():
    calls = []
    render.render(
        np.repeat(STATES, 3, axis=0),
        seed=0,
        batch=4,
        progress=lambda done, total: calls.append((done, total)),
    )
    assert calls == [(4, 9), (8, 9), (9, 9)]


def _paint_column(capture: np.ndarray, row: int) -> float:
    """Column of the bright paint in one row of a capture (centroid of the pixels above the median)."""
    line = capture[row].astype(np.float64)
    bright = line > (line.max() + np.median(line)) / 2
    return float(np.mean(np.nonzero(bright)[0]))


def test_centreline_moves_right_as_the_nose_turns_left():
    params = plain(dash_length=30.48, dash_period=30.48, edge_line_width=0.0, center_width=1.5, cam_lateral=0.0)
    states = np.array([[0.0, -8.0, 400.0], [0.0, 0.0, 400.0], [0.0, 8.0, 400.0]])
    captures = render.render_capture(states, seed=0, params=params)
    columns = [_paint_column(c, 30) for c in captures]
    assert columns[0] < columns[1] < columns[2]
    assert abs(columns[1] - 180) < 20  # straight ahead, camera on the centreline: near the frame's centre


def test_right_edge_line_moves_right_as_the_aircraft_moves_left():
    params = plain(center_width=0.0, edge_line_width=1.0)
    states = np.array([[-4.0, 0.0, 400.0], [0.0, 0.0, 400.0], [4.0, 0.0, 400.0]])  # p > 0: left of the centreline
    captures = render.render_capture(states, seed=0, params=params)
    # the right edge line in a row where it is in view
    columns = [_paint_column(c[:, 180:], 40) + 180 for c in captures]
    assert columns[0] < columns[1] < columns[2]


def test_sky_above_the_horizon_and_ground_below():
    params = plain(cam_pitch=0.0, principal_row=120.0, cam_roll=0.0)
    capture = render.render_capture(STATES[:1], seed=0, params=params)[0]
    # pitch 0: the horizon is the principal row, full-frame row 120 → capture row (120 − 57.5) / 0.9125 ≈ 68.5
    assert np.all(capture[60] == round(params.sky))
    assert np.all(capture[80] != round(params.sky))


def test_tyre_marks_depend_on_downtrack():
    params = plain(tyre_heavy=0.8, tyre_clean=0.0, tyre_heavy_end=200.0, tyre_transition=5.0)
    near, far = render.render_capture(np.array([[0.0, 0.0, 50.0], [0.0, 0.0, 2000.0]]), seed=0, params=params)
    assert near[150].mean() < far[150].mean() - 5  # heavy marks near the threshold darken the runway


def test_bad_states_raise():
    with pytest.raises(InputError, match=r"shape \(3,\)"):
        render.render(np.zeros(3), seed=0)
    with pytest.raises(InputError, match="NaN"):
        render.render(np.array([[0.0, np.nan, 400.0]]), seed=0)


def test_params_from_dict_round_trip_and_errors():
    params = render.RendererParams(cam_height=3.3, tdz_bars=((300.0, 45.0, 6.0, 3.0),))
    assert render.RendererParams.from_dict(json.loads(params.to_json())) == params
    with pytest.raises(InputError, match="p.json: unknown renderer parameter.*camera_height"):
        render.RendererParams.from_dict({"camera_height": 2.0}, source="p.json")
    with pytest.raises(InputError, match="cam_height.*not a finite number"):
        render.RendererParams.from_dict({"cam_height": "high"})
    with pytest.raises(InputError, match="tdz_bars"):
        render.RendererParams.from_dict({"tdz_bars": [[1.0, 2.0]]})


def test_shipped_parameters_load():
    assert isinstance(render.default_params(), render.RendererParams)


def test_empty_states():
    assert render.render(np.zeros((0, 3)), seed=0).shape == (0, 8, 16)


def test_prepared_scene_gives_the_same_images():
    params = render.default_params()
    scene = render.prepare(params)
    np.testing.assert_array_equal(render.render(STATES, seed=5, params=scene), render.render(STATES, seed=5))
    np.testing.assert_array_equal(
        render.render_capture(STATES[:1], seed=5, params=scene), render.render_capture(STATES[:1], seed=5)
    )
    with pytest.raises(InputError, match="ss = 3 differs"):
        render.render(STATES, seed=0, params=scene, ss=3)
    with pytest.raises(InputError, match="expected RendererParams or a Scene"):
        render.render(STATES, seed=0, params={"cam_height": 2.0})
    with pytest.raises(InputError, match="ss = 0"):
        render.prepare(params, ss=0)
