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


def test_paint_blur_softens_the_edge_line_and_keeps_its_place():
    sharp = plain(center_width=0.0)
    soft = replace(sharp, paint_blur=0.5)
    line_sharp = render.render_capture(np.array([[0.0, 0.0, 400.0]]), seed=0, params=sharp)[0, 40, 180:]
    line_soft = render.render_capture(np.array([[0.0, 0.0, 400.0]]), seed=0, params=soft)[0, 40, 180:]
    between = (line_sharp > sharp.asphalt + 2) & (line_sharp < sharp.paint - 2)
    between_soft = (line_soft > sharp.asphalt + 2) & (line_soft < sharp.paint - 2)
    assert between_soft.sum() > between.sum() + 3  # the transitions spread over more pixels
    assert line_soft.max() < line_sharp.max()  # a 0.9 m line blurred by 0.5 m loses its peak
    assert abs(_paint_column(line_soft[None], 0) - _paint_column(line_sharp[None], 0)) < 2


def test_shoulder_brightness_is_its_parameter():
    dark = plain(center_width=0.0, shoulder=120.0, grass=150.0, shoulder_width=6.0)
    bright = replace(dark, shoulder=200.0)
    states = np.array([[-6.0, 0.0, 400.0]])  # right of the centreline: the right shoulder is near
    a = render.render_capture(states, seed=0, params=dark)[0].astype(np.float64)
    b = render.render_capture(states, seed=0, params=bright)[0].astype(np.float64)
    changed = np.abs(b - a) > 1
    assert changed.any()
    np.testing.assert_allclose((b - a)[changed].max(), 80.0, atol=1.0)  # fully shoulder pixels move by 80
    # only beyond the edge lines: the changed near pixels lie 15.2–21.2 m from the centreline
    rows, cols = np.nonzero(changed[60:])
    x, y, hits = render.ground_points(dark, rows + 60.5, cols + 0.5)
    au = np.abs(y - states[0, 0])  # θ = 0: lateral runway coordinate u = −p + y
    half = dark.runway_width / 2
    assert hits.all() and np.all((au > half - 0.1) & (au < half + dark.shoulder_width + 0.1))


def test_sharp_tyre_streaks_are_flat_topped_with_sharp_edges():
    u = np.arange(-3.0, 3.0, 0.01)
    one = plain(tyre_streaks=1, tyre_spread=1e-6, tyre_width_min=1.0, tyre_width_max=1.0 + 1e-9, tyre_offset=0.5)
    gaussian = render.streak_profile(one, u, np.random.default_rng(0))
    sharp = render.streak_profile(replace(one, tyre_edge=12.0), u, np.random.default_rng(0))
    amp = sharp.max()
    assert abs(u[np.argmax(sharp)] - 0.5) < 0.9 and abs(u[np.argmax(gaussian)] - 0.5) < 0.01
    inner, outer = np.abs(u - 0.5) < 0.8, np.abs(u - 0.5) > 1.2
    assert sharp[inner].min() > 0.9 * amp and sharp[outer].max() < 0.1 * amp  # a box of half-width 1 m
    assert gaussian[inner].min() < 0.8 * amp and gaussian[outer].max() > 0.4 * amp  # a Gaussian is not


def test_broad_rubber_haze_darkens_the_heavy_stretch_beside_the_streaks():
    params = plain(tyre_heavy=0.8, tyre_clean=0.0, tyre_spread=0.5, tyre_broad=0.0)
    hazy = replace(params, tyre_broad=1.0, tyre_broad_spread=6.0)
    states = np.array([[-6.0, 0.0, 50.0], [-6.0, 0.0, 2000.0]])  # heavy marks, then the clean far end
    a = render.render_capture(states, seed=0, params=params).astype(np.float64)
    b = render.render_capture(states, seed=0, params=hazy).astype(np.float64)
    assert b[0, 150].mean() < a[0, 150].mean() - 10  # 4–10 m from the centreline: darker with the haze
    np.testing.assert_array_equal(a[1], b[1])  # no rubber density, no haze


def test_noise_bank_is_unit_variance_deterministic_and_correlated_when_blurred():
    white = render.noise_bank(3, 0.0, (2, 50, 60))
    blurred = render.noise_bank(3, 1.5, (2, 50, 60))
    np.testing.assert_array_equal(blurred, render.noise_bank(3, 1.5, (2, 50, 60)))
    np.testing.assert_allclose(blurred.std(axis=(1, 2)), 1.0, rtol=1e-9)

    def neighbour_correlation(f):
        return np.corrcoef(f[:, :, 1:].ravel(), f[:, :, :-1].ravel())[0, 1]

    assert abs(neighbour_correlation(white)) < 0.05 and neighbour_correlation(blurred) > 0.7
    default = render.prepare(plain()).noise
    np.testing.assert_array_equal(default, render.noise_bank(2022, 0.0, (8, 200, 360)).astype(np.float32))


def test_new_parameters_default_to_the_old_renderer():
    params = render.RendererParams()
    assert params.paint_blur == 0.0 and params.tyre_broad == 0.0 and params.tyre_edge == 2.0
    assert params.noise_blur == 0.0


@pytest.mark.parametrize(
    ("values", "message"),
    [
        ({"hfov": 0}, "hfov = 0.0 must be between 0 and 180"),
        ({"hfov": 200}, "hfov = 200.0 must be between 0 and 180"),
        ({"cam_height": -2}, "cam_height = -2.0 must be > 0"),
        ({"dash_period": 0}, "dash_period = 0.0 must be > 0"),
        ({"paint_blur": -1}, "paint_blur = -1.0 must be ≥ 0"),
        ({"asphalt": 1e300}, "asphalt = 1e\\+300 must be ≥ 0 and ≤ 255"),
        ({"tyre_streaks": 10**9}, "tyre_streaks = 1000000000 must be ≥ 0 and ≤ 1000"),
        ({"tyre_streaks": 2.5}, "tyre_streaks = 2.5 is not an integer"),
        ({"texture_seed": -1}, "texture_seed = -1 must be ≥ 0"),
        ({"tyre_width_min": 2.0}, "tyre_width_min 2.0 exceeds tyre_width_max"),
        ({"tdz_bars": [[float("nan"), 1, 1, 1]]}, "tdz_bars need finite values"),
    ],
)
def test_params_from_dict_refuses_impossible_scenes(values, message):
    # each of these rendered garbage, divided by zero, raised an internal error or hung before
    with pytest.raises(InputError, match=f"p.json: .*{message}"):
        render.RendererParams.from_dict(values, source="p.json")
