"""The calibration's objectives: zero (or smallest) at the parameters that made the images."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.ndimage import distance_transform_edt

from verigan.observations import calibrate, render

STATES = np.array([[-3.0, 0.5, 60.0], [5.0, -4.0, 70.0], [0.5, 20.0, 80.0], [-6.0, -10.0, 55.0]])


def _clean() -> render.RendererParams:
    return render.RendererParams(
        tyre_heavy=0.0,
        tyre_clean=0.0,
        gain_sd=0.0,
        offset_sd=0.0,
        tyre_sd=0.0,
        noise_sd=0.0,
        center_width=0.0,
        cam_lateral=4.0,
        cam_height=2.0,
        cam_pitch=10.0,
        hfov=60.0,
    )


def test_paint_mask_finds_rendered_edge_lines():
    params = _clean()
    capture = render.render_capture(STATES[:1], seed=0, params=params)[0]
    mask = calibrate.paint_mask(capture)
    assert mask.sum() > 100
    rows, cols = np.nonzero(mask)
    x, y, hits = render.ground_points(params, rows + 0.5, cols + 0.5)
    u = -STATES[0, 0] - x * np.sin(np.radians(STATES[0, 1])) + y * np.cos(np.radians(STATES[0, 1]))
    edge = params.runway_width / 2 - params.edge_line_width / 2
    assert hits.all()
    assert np.median(np.abs(np.abs(u) - edge)) < 0.5  # the mask's pixels lie on the edge lines


def test_geometry_error_is_smallest_at_the_true_camera():
    params = _clean()
    captures = render.render_capture(STATES, seed=0, params=params)
    masks = np.stack([calibrate.paint_mask(c) for c in captures])
    distances = [distance_transform_edt(~m) for m in masks]
    at_truth = calibrate.geometry_error(params, STATES, masks, distances)
    for change in ({"cam_lateral": 5.0}, {"cam_height": 2.4}, {"cam_yaw": 2.0}, {"runway_width": 34.0}):
        assert calibrate.geometry_error(replace(params, **change), STATES, masks, distances) > at_truth + 0.5


def test_pixel_error_is_zero_on_its_own_renders():
    params = replace(render.RendererParams(), noise_sd=3.0)
    images = render.render(STATES, seed=calibrate.FIT_SEED, params=calibrate.objective_params(params))
    assert calibrate.pixel_error(params, STATES, images) == 0.0
    assert calibrate.pixel_error(replace(params, paint=params.paint + 30), STATES, images) > 0.0


def test_lateral_profile_reads_the_surface_levels():
    params = replace(_clean(), asphalt=120.0, shoulder=170.0, grass=90.0, haze_distance=1e9, paint=220.0)
    captures = render.render_capture(STATES, seed=0, params=params)
    profile = calibrate.lateral_profile(params, captures, STATES)
    centres = (calibrate.PROFILE_BINS[1:] + calibrate.PROFILE_BINS[:-1]) / 2
    half = params.runway_width / 2
    asphalt = np.abs(centres) < half - params.edge_line_width - 0.5
    shoulder = (np.abs(centres) > half + 0.5) & (np.abs(centres) < half + params.shoulder_width - 0.5)
    assert np.isfinite(profile[asphalt]).sum() > 10 and np.isfinite(profile[shoulder]).sum() >= 2
    np.testing.assert_allclose(profile[asphalt][np.isfinite(profile[asphalt])], 120.0, atol=1.0)
    np.testing.assert_allclose(profile[shoulder][np.isfinite(profile[shoulder])], 170.0, atol=1.0)


def test_profile_error_is_zero_on_its_own_renders_and_sees_the_shoulder():
    params = replace(_clean(), shoulder=150.0)
    captures = render.render_capture(STATES, seed=calibrate.FIT_SEED, params=calibrate.objective_params(params))
    target = calibrate.lateral_profile(params, captures, STATES)
    assert calibrate.profile_error(params, STATES, target) == 0.0
    brighter = calibrate.profile_error(replace(params, shoulder=180.0), STATES, target)
    assert brighter > calibrate.profile_error(replace(params, shoulder=155.0), STATES, target) > 0.0
