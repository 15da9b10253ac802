"""TinyTaxiNet preprocessing: hand-computed blocks, the crop, and the published network's error on real
frames."""

from __future__ import annotations

import numpy as np
import pytest

from tests._shared import published, xplane_dir
from verigan.observations import preprocess as pp


def test_blocks_brightest_sixteen_mean_shift_and_clip():
    image = np.zeros((1, 128, 256))
    image[0, :16, :16].flat[:16] = 1.0  # block (0, 0): exactly 16 bright pixels → mean 1
    image[0, :16, 16:32] = np.arange(256).reshape(16, 16) / 255  # block (0, 1): brightest 240..255 → 247.5/255
    image[0, 16:32, 0:16] = 0.25  # block (1, 0): uniform → 0.25
    out = pp.blocks_to_observation(image)
    assert out.shape == (1, 8, 16) and out.dtype == np.float32
    means = np.zeros((8, 16))
    means[0, 0], means[0, 1], means[1, 0] = 1.0, 247.5 / 255, 0.25
    expected = np.clip(means - means.mean() + 0.5, 0, 1)
    np.testing.assert_allclose(out[0], expected, atol=1e-6)
    assert out[0, 0, 0] == 1.0  # 1 − mean + 0.5 > 1: clipped
    assert out[0, 5, 5] == pytest.approx(0.5 - means.mean(), abs=1e-6)


def test_clip_at_zero():
    image = np.ones((1, 128, 256))
    image[0, :16, :16] = 0.0  # one dark block in a bright image: 0 − (127/128) + 0.5 < 0
    out = pp.blocks_to_observation(image)
    assert out[0, 0, 0] == 0.0
    assert out[0, 3, 3] == pytest.approx(1.0 - 127 / 128 + 0.5, abs=1e-6)


def test_uniform_capture_gives_one_half():
    out = pp.from_capture(np.full((200, 360), 97, dtype=np.uint8))
    np.testing.assert_array_equal(out, np.full((8, 16), 0.5, dtype=np.float32))


def test_pixels_outside_the_crop_do_not_matter(rng):
    capture = rng.integers(0, 256, (200, 360), dtype=np.uint8)
    changed = capture.copy()
    left, top, right, bottom = pp.CROP_BOX
    changed[:, :left] = 255
    changed[:top] = 0
    changed[bottom:] = 17
    np.testing.assert_array_equal(pp.from_capture(capture), pp.from_capture(changed))


def test_bright_stripe_lands_in_its_block_column():
    capture = np.full((200, 360), 100, dtype=np.uint8)
    capture[5:135, 200:203] = 230  # a thin vertical paint line, crop column 145..148 of 305
    out = pp.from_capture(capture)
    column = int(np.argmax(out.mean(axis=0)))
    assert column == int((200 - 55 + 1.5) * 256 / 305) // 16


def test_screenshot_sizes_share_the_capture(rng):
    small = rng.integers(0, 256, (240, 430, 3), dtype=np.uint8)
    assert pp.capture_from_screenshot(small).shape == (200, 360)
    large = np.repeat(np.repeat(small, 4, axis=0), 4, axis=1)
    diff = np.abs(pp.capture_from_screenshot(large).astype(int) - pp.capture_from_screenshot(small).astype(int))
    assert diff.mean() < 30  # same scene, different sampling of a noise image: close, not equal
    capture = rng.integers(0, 256, (200, 360, 3), dtype=np.uint8)
    np.testing.assert_array_equal(
        pp.capture_from_screenshot(capture),
        np.asarray(__import__("PIL.Image", fromlist=["Image"]).fromarray(capture).convert("L")),
    )


def test_published_tinytaxinet_error_on_real_frames():
    from verigan.networks import load_nnet
    from verigan.observations.datasets import read_xplane_folder

    images, states = read_xplane_folder(xplane_dir())
    net = load_nnet(published("TinyTaxiNet.nnet"), normalization="ignore")
    y = net.evaluate(images.reshape(len(images), 128).astype(np.float64))
    mae_p = np.mean(np.abs(y[:, 0] - states[:, 0]))
    mae_theta = np.mean(np.abs(y[:, 1] - states[:, 1]))
    assert len(images) == 126
    assert 1.10 < mae_p < 1.20, mae_p  # the reference: about 1.15 m
    assert 2.60 < mae_theta < 2.85, mae_theta  # about 2.7°
    assert np.mean(np.abs(states[:, 0])) > 3 * mae_p  # far better than always saying 0
