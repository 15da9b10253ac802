"""TinyTaxiNet's image preprocessing: an X-Plane screen grab or a 360×200 capture → the 8×16 network input.

The pipeline (NASA ULI X-Plane simulator, as used by the paper):

1. drop the top 230 of 960 rows of the 1720×960 grab (the sky and the frame's top) and resize the rest to
   360×200 (bilinear), round to uint8 — the *capture*;
2. grayscale (PIL ``'L'``: ``L = R·299/1000 + G·587/1000 + B·114/1000``);
3. crop the box (55, 5, 360, 135) → 305×130 (drops the engine nacelle on the left and the near ground);
4. resize to 256×128 (bicubic), divide by 255;
5. 16×16 blocks → the mean of each block's 16 brightest pixels → 8×16 (keeps the thin bright markings);
6. subtract the image mean, add 0.5, clip to [0, 1].

A renderer only has to produce step 1's capture (`from_capture`); real grabs of any of the known sizes go
through `from_screenshot`. Both return float32 (N, 8, 16), the network reads them flattened row-major (N,
128).
"""

from __future__ import annotations

import numpy as np
from PIL import Image

CAPTURE_SIZE = (360, 200)
"""(width, height) of the capture stage, pixels."""
CROP_BOX = (55, 5, 360, 135)
"""(left, top, right, bottom) of the crop in the capture, pixels."""
RESIZED_SIZE = (256, 128)
"""(width, height) after the bicubic resize, pixels."""
BLOCK = 16
"""Side of the square blocks, pixels (256×128 → 16×8 blocks)."""
N_BRIGHTEST = 16
"""How many of a block's 256 pixels are averaged (the brightest)."""
OBSERVATION_SHAPE = (8, 16)
"""(rows, columns) of the network input."""
ROW_CUT_FRACTION = 230 / 960
"""Fraction of a full grab's height dropped at the top before the capture resize."""
SCREENSHOT_SIZES = ((1720, 960), (430, 240))
"""(width, height) of the X-Plane grabs `from_screenshot` accepts (full size and the 4× reduction)."""


def capture_from_screenshot(rgb: np.ndarray) -> np.ndarray:
    """The 360×200 grayscale capture of one X-Plane grab.

    Arguments: ``rgb`` uint8 (H, W, 3) with (W, H) one of `SCREENSHOT_SIZES`, or already a (200, 360[, 3])
    capture (then the row cut is skipped). Returns uint8 (200, 360).

    The cut of the top 230/960 of the rows is fractional for the 430×240 reduction (57.5 rows); PIL's resize
    with a float ``box`` samples that region exactly (bilinear, pixel centres, PIL's antialiasing filter).
    """
    rgb = np.asarray(rgb)
    height, width = rgb.shape[:2]
    image = Image.fromarray(rgb)
    if (width, height) != CAPTURE_SIZE:
        box = (0.0, height * ROW_CUT_FRACTION, float(width), float(height))
        image = image.resize(CAPTURE_SIZE, Image.Resampling.BILINEAR, box=box)
    return np.asarray(image.convert("L"))


def from_capture(capture: np.ndarray) -> np.ndarray:
    """The 8×16 observations of 360×200 grayscale captures (steps 3–6).

    Arguments: ``capture`` uint8 (N, 200, 360) or (200, 360) (a float array is rounded and clipped to uint8
    first, as a screen grab would be). Returns float32 (N, 8, 16) (or (8, 16)), values in [0, 1].
    """
    capture = np.asarray(capture)
    single = capture.ndim == 2
    if single:
        capture = capture[None]
    if capture.dtype != np.uint8:
        capture = np.clip(np.rint(capture), 0, 255).astype(np.uint8)
    left, top, right, bottom = CROP_BOX
    resized = np.stack([resize_cropped(c[top:bottom, left:right]) for c in capture])
    out = blocks_to_observation(resized)
    return out[0] if single else out


def resize_cropped(cropped: np.ndarray) -> np.ndarray:
    """Step 4 on one cropped uint8 (130, 305) capture: bicubic resize, /255 → float64 (128, 256) in [0, 1]."""
    image = Image.fromarray(np.ascontiguousarray(cropped)).resize(RESIZED_SIZE, Image.Resampling.BICUBIC)
    return np.asarray(image, dtype=np.float64) / 255.0


def blocks_to_observation(resized: np.ndarray) -> np.ndarray:
    """Steps 5–6 on (N, 128, 256) images in [0, 1]: brightest-16 block means, mean shift, clip → float32 (N,
    8, 16).

    Each 16×16 block becomes the mean of its 16 largest values; then each image has its mean subtracted and
    0.5 added, and is clipped to [0, 1] — so the network sees contrast, not absolute brightness.
    """
    resized = np.asarray(resized, dtype=np.float64)
    n = resized.shape[0]
    rows, cols = OBSERVATION_SHAPE
    blocks = resized.reshape(n, rows, BLOCK, cols, BLOCK).transpose(0, 1, 3, 2, 4).reshape(n, rows, cols, -1)
    brightest = np.partition(blocks, -N_BRIGHTEST, axis=-1)[..., -N_BRIGHTEST:]
    means = brightest.mean(axis=-1)
    shifted = means - means.mean(axis=(1, 2), keepdims=True) + 0.5
    return np.clip(shifted, 0.0, 1.0).astype(np.float32)


def from_screenshot(rgb: np.ndarray) -> np.ndarray:
    """The 8×16 observation of one X-Plane grab (uint8 (H, W, 3), see `capture_from_screenshot`) → float32 (8,
    16)."""
    return from_capture(capture_from_screenshot(rgb))


def preprocess(images: np.ndarray) -> np.ndarray:
    """TinyTaxiNet inputs of a batch of grabs or captures.

    Arguments: ``images`` uint8, either RGB grabs (N, H, W, 3) of one of `SCREENSHOT_SIZES` (or (N, 200, 360,
    3) RGB captures) or grayscale captures (N, 200, 360). Returns float32 (N, 8, 16) in [0, 1].
    """
    images = np.asarray(images)
    if images.ndim == 3:
        return from_capture(images)
    return np.stack([from_screenshot(im) for im in images])
