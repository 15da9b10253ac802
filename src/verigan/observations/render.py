"""A ray-cast renderer of the right-wing camera's view of a flat runway → TinyTaxiNet observations.

The camera is a pinhole rigidly mounted on the aircraft (lateral offset, forward offset, height, yaw, pitch,
roll, horizontal field of view). The aircraft moves on a flat ground plane; its state is (p, θ, downtrack):

* ``p``: crosstrack position, metres, positive to the **left** of the centreline (X-Plane's convention in the
  NASA ULI labels; the steering law φ = −0.74 p̂ − 0.44 θ̂ steers right for positive p);
* ``theta``: heading error, degrees, positive with the nose rotated **left** (counter-clockwise from above);
* ``downtrack``: distance from the runway-04 threshold along the runway, metres.

Because pose only changes by a rotation about the vertical and a translation in the plane, each pixel's ground
hit point is fixed in the aircraft frame: it is computed once per parameter set (`_Rays`), and rendering a
state is a rigid motion of those points into runway coordinates (u lateral, right positive; v downtrack)
followed by shading: asphalt with sharp-edged tyre-mark streaks over a broad rubber haze, both with a density
that depends on v, softly painted (laterally blurred) edge lines and centreline dashes, touchdown-zone bars,
shoulders and grass, distance haze, sky above the horizon. Pixels whose ground footprint
exceeds `FAR_FOOTPRINT` (the far rows, where markings and streaks would alias) are supersampled ``ss`` ×
``ss``, the near rows need one sample (their footprint is a few cm); the capture is rounded to uint8 and goes
through exactly TinyTaxiNet's preprocessing (`preprocess.from_capture`).

Nuisance variation (what a generator's latent space has to learn) comes from a ``seed``: overall gain and
offset, tyre-mark strength and a second streak pattern blended in, image noise. Rendering is deterministic for
a seed.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from importlib import resources
from typing import Any

import numpy as np

from verigan._errors import InputError
from verigan.observations import preprocess as pp

PARAMS_RESOURCE = "renderer_params.json"
"""The fitted parameters shipped in ``verigan/data`` (see ``python -m verigan.observations.calibrate``)."""

FULL_FRAME = (430.0, 240.0)
"""(width, height) of the X-Plane frame the capture is cut from, in the 4×-reduced pixels the camera model
uses."""


@dataclass(frozen=True)
class RendererParams:
    """Camera and scene parameters. Lengths in metres, angles in degrees, gray levels in 0–255.

    The camera model is for the full X-Plane frame (`FULL_FRAME`); the capture is its rows [57.5, 240) resized
    to 360×200, as TinyTaxiNet's preprocessing does with a real grab.
    """

    # camera, in the aircraft frame (x forward, y right, z down) at the reference point where p is measured
    cam_lateral: float = 6.0
    cam_forward: float = 0.0
    cam_height: float = 2.5
    cam_yaw: float = 0.0
    """Yaw of the optical axis, degrees, positive to the right."""
    cam_pitch: float = 9.0
    """Pitch of the optical axis, degrees, positive down."""
    cam_roll: float = 0.0
    """Roll about the optical axis, degrees, positive clockwise as seen by the camera."""
    hfov: float = 60.0
    """Horizontal field of view of the full frame, degrees."""
    principal_row: float = 120.0
    """Row of the principal point in the full frame (its centre by default)."""
    # runway geometry
    runway_width: float = 30.48
    edge_line_width: float = 0.9
    center_width: float = 0.9
    dash_length: float = 15.24
    dash_period: float = 30.48
    dash_phase: float = 0.0
    """Downtrack of the start of a centreline dash, metres (the pattern repeats every ``dash_period``)."""
    shoulder_width: float = 3.0
    paint_blur: float = 0.0
    """Standard deviation of a lateral Gaussian blur of the painted lines and of the runway, shoulder and grass
    boundaries, metres (X-Plane's runway texture is soft: its edge line spreads over about a metre)."""
    tdz_bars: tuple[tuple[float, float, float, float], ...] = ()
    """Touchdown-zone / aiming-point rectangles (v_start, length, u_inner, width), mirrored about the
    centreline."""
    # gray levels
    asphalt: float = 140.0
    paint: float = 210.0
    shoulder: float = 150.0
    grass: float = 155.0
    sky: float = 218.0
    haze: float = 170.0
    haze_distance: float = 2000.0
    """Haze reaches 1 − 1/e of its level at this camera distance, metres."""
    # tyre marks: darkness factor = density(v) · streaks(u), image value multiplied by (1 − darkness)
    tyre_heavy: float = 0.5
    tyre_clean: float = 0.03
    tyre_heavy_end: float = 280.0
    """Downtrack where the heavy tyre marks fade (a logistic of width ``tyre_transition``), metres."""
    tyre_transition: float = 15.0
    tyre_spread: float = 5.0
    """Standard deviation of the streak centres about the centreline, metres."""
    tyre_offset: float = 0.0
    """Lateral offset of the streak pattern's centre, metres (right positive)."""
    tyre_streaks: int = 40
    tyre_width_min: float = 0.15
    tyre_width_max: float = 1.2
    """Range of the streaks' widths (half-widths of their profiles), metres."""
    tyre_edge: float = 2.0
    """Exponent e of a streak's profile exp(−½ |d / width|^e): 2 is Gaussian, larger values give the dark,
    sharp-edged streaks of real rubber deposits."""
    tyre_broad: float = 0.0
    """Optical depth of the broad rubber haze under the streaks (a Gaussian about ``tyre_offset``)."""
    tyre_broad_spread: float = 8.0
    """Standard deviation of the broad rubber haze, metres."""
    tyre_along: float = 40.0
    """Wavelength of the streaks' variation along the runway, metres."""
    # nuisance variation (per image, from the seed)
    gain_sd: float = 0.04
    offset_sd: float = 4.0
    tyre_sd: float = 0.25
    """Log-normal spread of the tyre-mark strength."""
    noise_sd: float = 6.0
    """Image noise, gray levels (standard deviation of a per-pixel texture)."""
    noise_blur: float = 0.0
    """Correlation length of the noise texture, capture pixels (standard deviation of a Gaussian filter of white
    noise, renormalised to unit variance; 0 is white noise). X-Plane's asphalt grain is coarser than a pixel."""
    texture_seed: int = 2021
    """Seed of the world-fixed streak pattern (the same runway for every image)."""

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)

    @classmethod
    def from_dict(cls, values: dict, *, source: str = "renderer parameters") -> RendererParams:
        """Build from a mapping, refusing unknown names and non-numbers (``source`` names the file in
        messages)."""
        known = {f.name: f for f in fields(cls)}
        unknown = sorted(set(values) - set(known))
        if unknown:
            raise InputError(f"{source}: unknown renderer parameter(s) {', '.join(unknown)}")
        clean: dict[str, Any] = {}
        for name, value in values.items():
            if name == "tdz_bars":
                try:
                    clean[name] = tuple(tuple(float(x) for x in bar) for bar in value)
                except (TypeError, ValueError):
                    raise InputError(
                        f"{source}: tdz_bars must be a list of [v_start, length, u_inner, width]"
                    ) from None
                if any(len(bar) != 4 for bar in clean[name]):
                    raise InputError(f"{source}: tdz_bars must be a list of [v_start, length, u_inner, width]")
            elif isinstance(value, bool) or not isinstance(value, int | float) or not np.isfinite(value):
                raise InputError(f"{source}: parameter {name} = {value!r} is not a finite number")
            elif name in _INTEGER and not float(value).is_integer():
                raise InputError(f"{source}: parameter {name} = {value!r} is not an integer")
            else:
                clean[name] = int(value) if name in _INTEGER else float(value)
        params = cls(**clean)
        params._check(source)
        return params

    def _check(self, source: str) -> None:
        """Refuse values no camera or runway can have (they would render garbage, divide by 0 or hang)."""
        ranges = {name: (0.0, False, np.inf) for name in _POSITIVE}
        ranges.update({name: (0.0, True, np.inf) for name in _NON_NEGATIVE})
        ranges.update({name: (0.0, True, 255.0) for name in _GRAY})
        ranges.update(tyre_heavy=(0.0, True, 1.0), tyre_clean=(0.0, True, 1.0), tyre_streaks=(0, True, MAX_STREAKS))
        for name, (low, closed, high) in ranges.items():
            value = getattr(self, name)
            if not ((value >= low if closed else value > low) and value <= high):
                what = f"{'≥' if closed else '>'} {low:g}" + (f" and ≤ {high:g}" if np.isfinite(high) else "")
                raise InputError(f"{source}: parameter {name} = {value!r} must be {what}")
        if not 0.0 < self.hfov < 180.0:
            raise InputError(f"{source}: parameter hfov = {self.hfov!r} must be between 0 and 180 degrees")
        if self.tyre_width_min > self.tyre_width_max:
            raise InputError(f"{source}: tyre_width_min {self.tyre_width_min!r} exceeds tyre_width_max")
        if any(bar[1] <= 0 or bar[3] <= 0 or not np.isfinite(bar).all() for bar in self.tdz_bars):
            raise InputError(f"{source}: tdz_bars need finite values and positive length and width")


_INTEGER = ("tyre_streaks", "texture_seed")
_POSITIVE = (
    "cam_height",
    "runway_width",
    "dash_period",
    "haze_distance",
    "tyre_transition",
    "tyre_along",
    "tyre_edge",
    "tyre_width_min",
    "tyre_width_max",
)
_NON_NEGATIVE = (
    "edge_line_width",
    "center_width",
    "dash_length",
    "shoulder_width",
    "paint_blur",
    "tyre_spread",
    "tyre_broad",
    "tyre_broad_spread",
    "gain_sd",
    "offset_sd",
    "tyre_sd",
    "noise_sd",
    "noise_blur",
    "texture_seed",
)
_GRAY = ("asphalt", "paint", "shoulder", "grass", "sky", "haze")
MAX_STREAKS = 1000
"""Most tyre streaks a parameter file may ask for (the calibrated scene has 40; each costs render time)."""


def default_params() -> RendererParams:
    """The calibrated parameters shipped with verigan (``verigan/data/renderer_params.json``)."""
    text = resources.files("verigan").joinpath("data", PARAMS_RESOURCE).read_text()
    return RendererParams.from_dict(json.loads(text), source=f"verigan/data/{PARAMS_RESOURCE}")


def default_params_sha256() -> str:
    """sha256 of the shipped parameter file's bytes: what a render, and a network trained on renders, was made
    with (`verigan dataset` stores it in the HDF5 file, `verigan train` in its record)."""
    return hashlib.sha256(resources.files("verigan").joinpath("data", PARAMS_RESOURCE).read_bytes()).hexdigest()


@dataclass(frozen=True)
class _Rays:
    """Ground hits of each supersample in the aircraft frame, for one parameter set and one pixel region.

    Sample arrays have shape (H, ss, W, ss) so that per-pixel terms (H, 1, W, 1) broadcast onto them and the
    box filter is a sum over axes 1 and 3.
    """

    x: np.ndarray
    """Forward coordinate of each sample's ground hit, metres, float32 (H, ss, W, ss) (0 for sky)."""
    y: np.ndarray
    """Lateral coordinate (right positive), metres."""
    keep: np.ndarray
    """Weight of each sample's surface value: ground (0/1) × (1 − haze) / ss², float32 (H, ss, W, ss)."""
    constant: np.ndarray
    """Per-pixel haze and sky contribution, gray levels, float32 (H, W)."""
    x_pixel: np.ndarray
    """Mean forward coordinate of each pixel's ground samples, float32 (H, 1, W, 1) (for smooth terms)."""
    y_pixel: np.ndarray
    shape: tuple[int, int]
    origin: tuple[int, int]
    """(row, column) of the region's first pixel in the capture."""
    ss: int


def _rays(params: RendererParams, rows: tuple[int, int], cols: tuple[int, int], ss: int) -> _Rays:
    """Cast the rays of capture pixels [rows) × [cols) (of the 200×360 capture), ``ss``² samples per pixel."""
    width, height = FULL_FRAME
    cap_w, cap_h = pp.CAPTURE_SIZE
    top = height * pp.ROW_CUT_FRACTION
    h, w = rows[1] - rows[0], cols[1] - cols[0]
    sub = (np.arange(ss) + 0.5) / ss
    r = (np.arange(rows[0], rows[1])[:, None] + sub[None, :]).ravel()
    c = (np.arange(cols[0], cols[1])[:, None] + sub[None, :]).ravel()
    # capture coordinates → full-frame coordinates (continuous, pixel edges at integers)
    fy = top + r * (height - top) / cap_h
    fx = c * width / cap_w
    focal = (width / 2) / np.tan(np.radians(params.hfov) / 2)
    right, down = np.meshgrid((fx - width / 2) / focal, (fy - params.principal_row) / focal)
    # camera frame (forward, right, down) → aircraft frame (forward, right, down)
    d = np.stack([np.ones_like(right), right, down], axis=-1) @ _camera_rotation(params).T
    dz = d[..., 2]
    ground = dz > 1e-6
    t = np.where(ground, params.cam_height / np.where(ground, dz, 1.0), 0.0)
    x = params.cam_forward + t * d[..., 0]
    y = params.cam_lateral + t * d[..., 1]
    haze = 1.0 - np.exp(-t * np.linalg.norm(d, axis=-1) / params.haze_distance)
    shape5 = (h, ss, w, ss)
    ground = ground.reshape(shape5)
    x, y, haze = x.reshape(shape5), y.reshape(shape5), haze.reshape(shape5)
    keep = ground * (1.0 - haze) / ss**2
    constant = (ground * haze).mean(axis=(1, 3)) * params.haze + (1.0 - ground.mean(axis=(1, 3))) * params.sky
    n_ground = np.maximum(ground.sum(axis=(1, 3), keepdims=True), 1)
    return _Rays(
        x=x.astype(np.float32),
        y=y.astype(np.float32),
        keep=keep.astype(np.float32),
        constant=constant.astype(np.float32),
        x_pixel=((x * ground).sum(axis=(1, 3), keepdims=True) / n_ground).astype(np.float32),
        y_pixel=((y * ground).sum(axis=(1, 3), keepdims=True) / n_ground).astype(np.float32),
        shape=(h, w),
        origin=(rows[0], cols[0]),
        ss=ss,
    )


def ground_points(params: RendererParams, rows: np.ndarray, cols: np.ndarray):
    """Where rays through capture coordinates meet the ground, in the aircraft frame.

    Arguments: continuous capture coordinates ``rows``, ``cols`` (pixel edges at integers; a pixel's centre is
    ``r + 0.5``), any equal shapes. Returns (x forward m, y right m, hits: bool) of that shape.
    """
    width, height = FULL_FRAME
    cap_w, cap_h = pp.CAPTURE_SIZE
    top = height * pp.ROW_CUT_FRACTION
    focal = (width / 2) / np.tan(np.radians(params.hfov) / 2)
    right = (np.asarray(cols) * width / cap_w - width / 2) / focal
    down = (top + np.asarray(rows) * (height - top) / cap_h - params.principal_row) / focal
    d = np.stack([np.ones_like(right), right, down], axis=-1) @ _camera_rotation(params).T
    hits = d[..., 2] > 1e-6
    t = np.where(hits, params.cam_height / np.where(hits, d[..., 2], 1.0), 0.0)
    return params.cam_forward + t * d[..., 0], params.cam_lateral + t * d[..., 1], hits


def project(params: RendererParams, x: np.ndarray, y: np.ndarray):
    """Capture coordinates (rows, cols, in front: bool) of ground points (x forward m, y right m, aircraft
    frame)."""
    width, height = FULL_FRAME
    cap_w, cap_h = pp.CAPTURE_SIZE
    top = height * pp.ROW_CUT_FRACTION
    focal = (width / 2) / np.tan(np.radians(params.hfov) / 2)
    world = np.stack([x - params.cam_forward, y - params.cam_lateral, np.full_like(x, params.cam_height)], axis=-1)
    cam = world @ _camera_rotation(params)  # rows of R^T applied: aircraft → camera (forward, right, down)
    front = cam[..., 0] > 1e-3
    depth = np.where(front, cam[..., 0], 1.0)
    fx = width / 2 + focal * cam[..., 1] / depth
    fy = params.principal_row + focal * cam[..., 2] / depth
    return (fy - top) * cap_h / (height - top), fx * cap_w / width, front


def _camera_rotation(params: RendererParams) -> np.ndarray:
    """Rotation taking a camera-frame ray (forward, right, down) to the aircraft frame (forward, right,
    down)."""
    yaw, pitch, roll = np.radians([params.cam_yaw, params.cam_pitch, params.cam_roll])
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    roll_m = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])  # about forward
    pitch_m = np.array([[cp, 0, -sp], [0, 1, 0], [sp, 0, cp]])  # nose down: forward gets +down
    yaw_m = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])  # to the right: forward gets +right
    return yaw_m @ pitch_m @ roll_m


LATERAL_STEP = 0.01
"""Resolution of the lateral lookup table, metres."""


@dataclass(frozen=True)
class _Lateral:
    """Everything that depends on the lateral coordinate u only, tabulated on a 1 cm grid (one gather per
    sample).

    ``table`` is float32 (n, 4): surface gray level (asphalt, edge-line paint, shoulder, grass), the
    centreline's extra gray level (paint − asphalt inside the stripe, 0 elsewhere), and the two tyre-streak
    darkness profiles (0 off the runway). Beyond the table's ends the ground is grass.
    """

    u_min: float
    table: np.ndarray


def _lateral(params: RendererParams) -> _Lateral:
    half = params.runway_width / 2
    reach = half + params.shoulder_width + 1.0 + 4.0 * params.paint_blur
    u = np.arange(-reach, reach + LATERAL_STEP, LATERAL_STEP)
    au = np.abs(u)
    on_runway = au < half
    surface = np.where(
        on_runway, params.asphalt, np.where(au < half + params.shoulder_width, params.shoulder, params.grass)
    )
    surface = np.where(on_runway & (au >= half - params.edge_line_width), params.paint, surface)
    centre = np.where(au < params.center_width / 2, params.paint - params.asphalt, 0.0)
    surface, centre = (_blur(x, params.paint_blur / LATERAL_STEP) for x in (surface, centre))
    rng = np.random.default_rng(params.texture_seed)
    haze = params.tyre_broad * np.exp(-0.5 * ((u - params.tyre_offset) / max(params.tyre_broad_spread, 1e-3)) ** 2)
    streaks = [np.where(on_runway, 1.0 - np.exp(-(streak_profile(params, u, rng) + haze)), 0.0) for _ in range(2)]
    table = np.stack([surface, centre, streaks[0], streaks[1] - streaks[0]], axis=-1).astype(np.float32)
    return _Lateral(float(u[0]), np.ascontiguousarray(table))


def streak_profile(params: RendererParams, u: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Optical depth of one random pattern of ``tyre_streaks`` tyre streaks across the runway at lateral ``u``
    (metres, right positive): centres ~ N(``tyre_offset``, ``tyre_spread``²), widths ~ U[``tyre_width_min``,
    ``tyre_width_max``], strengths ~ U[0.2, 1], profiles exp(−½ |d / width|^``tyre_edge``)."""
    k = max(int(params.tyre_streaks), 1)
    centres = params.tyre_offset + rng.normal(0.0, params.tyre_spread, k)
    widths = rng.uniform(params.tyre_width_min, params.tyre_width_max, k)
    amps = rng.uniform(0.2, 1.0, k)
    d = np.abs(u[None, :] - centres[:, None]) / widths[:, None]
    return (amps[:, None] * np.exp(-0.5 * d ** max(params.tyre_edge, 0.1))).sum(0)


def _blur(values: np.ndarray, sd_samples: float) -> np.ndarray:
    """Gaussian blur (standard deviation ``sd_samples`` grid steps) of a 1-D profile, edges held constant."""
    if sd_samples < 0.5:
        return values
    half = int(np.ceil(4 * sd_samples))
    kernel = np.exp(-0.5 * (np.arange(-half, half + 1) / sd_samples) ** 2)
    padded = np.pad(values, half, mode="edge")
    return np.convolve(padded, kernel / kernel.sum(), mode="valid")


@dataclass(frozen=True)
class _Nuisance:
    gain: np.ndarray
    offset: np.ndarray
    tyre: np.ndarray
    blend_phase: np.ndarray
    noise_index: np.ndarray
    noise_shift: np.ndarray


def _nuisance(params: RendererParams, n: int, rng: np.random.Generator, n_noise: int) -> _Nuisance:
    return _Nuisance(
        gain=1.0 + params.gain_sd * rng.standard_normal(n),
        offset=params.offset_sd * rng.standard_normal(n),
        tyre=np.exp(params.tyre_sd * rng.standard_normal(n) - 0.5 * params.tyre_sd**2),
        blend_phase=rng.uniform(0.0, 2 * np.pi, n),
        noise_index=rng.integers(0, n_noise, n),
        noise_shift=rng.integers(0, 1 << 16, (n, 2)),
    )


def _shade(
    rays: _Rays,
    states: np.ndarray,
    params: RendererParams,
    nuis: _Nuisance,
    lateral: _Lateral,
    noise: np.ndarray,
) -> np.ndarray:
    """Gray levels (float32 (B, H, W)) of a batch of states: shading of the supersamples, then box-averaged.

    Sharp features (markings, runway and shoulder boundaries, streaks across the runway) are evaluated per
    sample; smooth ones (tyre-mark density along the runway, the streaks' slow variation, haze) per pixel.
    """
    b = states.shape[0]
    f32 = np.float32
    theta = np.radians(states[:, 1]).astype(f32).reshape(b, 1, 1, 1, 1)
    s, c = np.sin(theta), np.cos(theta)
    u0 = (-states[:, 0]).astype(f32).reshape(b, 1, 1, 1, 1)
    v0 = states[:, 2].astype(f32).reshape(b, 1, 1, 1, 1)
    x, y = rays.x[None], rays.y[None]
    # forward (x) points to (−sin θ, cos θ) in runway (u, v); right (y) to (cos θ, sin θ)
    u = y * c
    u -= x * s
    u += u0
    index = u
    index -= f32(lateral.u_min)
    index *= f32(1 / LATERAL_STEP)
    np.clip(index, 0, lateral.table.shape[0] - 1, out=index)
    looked = lateral.table.view(np.complex128)[:, 0][index.astype(np.int32)].view(f32)
    looked = looked.reshape(*index.shape, 4)
    surface, centre, streak0, streak_d = (looked[..., k] for k in range(4))
    # centreline dashes: phase of v within the pattern
    v = x * c
    v += y * s
    v += v0 - f32(params.dash_phase)
    v *= f32(1 / params.dash_period)
    v -= np.floor(v)
    value = centre * (v < f32(params.dash_length / params.dash_period))
    value += surface
    if params.tdz_bars:
        vv = v0 + x * c + y * s
        au = np.abs(u0 - x * s + y * c)
        for v_start, length, u_inner, bar_width in params.tdz_bars:
            bar = (vv >= v_start) & (vv < v_start + length) & (au >= u_inner) & (au < u_inner + bar_width)
            value = np.where(bar, f32(params.paint), value)
    # tyre marks: per-pixel density(v) and slow blend of the two streak profiles
    v_pix = v0 + rays.x_pixel[None] * c + rays.y_pixel[None] * s
    blend = f32(0.5) + f32(0.5) * np.sin(
        v_pix * f32(2 * np.pi / params.tyre_along) + nuis.blend_phase.astype(f32).reshape(b, 1, 1, 1, 1)
    )
    logistic = f32(1) / (
        f32(1) + np.exp(np.clip((v_pix - f32(params.tyre_heavy_end)) / f32(params.tyre_transition), -30, 30))
    )
    density = f32(params.tyre_clean) + f32(params.tyre_heavy - params.tyre_clean) * logistic
    density *= nuis.tyre.astype(f32).reshape(b, 1, 1, 1, 1)
    darkness = streak_d * blend
    darkness += streak0
    darkness *= density
    np.clip(darkness, 0, 1, out=darkness)
    value *= f32(1) - darkness
    value *= rays.keep[None]
    ss = rays.ss
    gray = rays.constant[None] + value[:, :, 0, :, 0]
    for i in range(ss):
        for j in range(ss):
            if i or j:
                gray += value[:, :, i, :, j]
    # nuisance: gain, offset, noise texture (a shifted window of one of a bank of noise fields)
    h, w = rays.shape
    bank_h, bank_w = noise.shape[1:]
    for i in range(b):
        r = (np.arange(rays.origin[0], rays.origin[0] + h) + nuis.noise_shift[i, 0]) % bank_h
        cc = (np.arange(rays.origin[1], rays.origin[1] + w) + nuis.noise_shift[i, 1]) % bank_w
        field = noise[nuis.noise_index[i]][np.ix_(r, cc)]
        gray[i] = gray[i] * f32(nuis.gain[i]) + f32(nuis.offset[i]) + f32(params.noise_sd) * field
    return gray


def _check_states(states) -> np.ndarray:
    states = np.asarray(states, dtype=np.float64)
    if states.ndim != 2 or states.shape[1] != 3:
        raise InputError(f"states: shape {states.shape}, expected (N, 3) rows (p m, theta deg, downtrack m)")
    if not np.isfinite(states).all():
        raise InputError("states: contains NaN or infinite values")
    return states


FAR_FOOTPRINT = 0.2
"""Rows whose pixels span more than this many metres downtrack on the ground are supersampled, metres."""


def _bands(params: RendererParams, rows: tuple[int, int], cols: tuple[int, int], ss: int) -> list[_Rays]:
    """Rays of capture rows [rows) in bands: ``ss``² samples per pixel where the ground footprint is large
    (far from the camera, where markings and streaks would alias), one sample per pixel near the camera."""
    probe = _rays(params, (0, pp.CAPTURE_SIZE[1]), (pp.CAPTURE_SIZE[0] // 2, pp.CAPTURE_SIZE[0] // 2 + 1), 1)
    x = probe.x[:, 0, 0, 0].astype(np.float64)
    ground = probe.keep[:, 0, 0, 0] > 0
    footprint = np.abs(np.diff(x, prepend=x[0]))
    far = ~ground | (footprint > FAR_FOOTPRINT)
    far[0] = True
    split = int(np.max(np.nonzero(far)[0])) + 1 if ss > 1 else 0
    split = min(max(split, rows[0]), rows[1])
    bands = []
    if split > rows[0]:
        bands.append(_rays(params, (rows[0], split), cols, ss))
    if rows[1] > split:
        bands.append(_rays(params, (split, rows[1]), cols, 1))
    return bands


@dataclass(frozen=True)
class Scene:
    """Everything `render` precomputes for one parameter set: rays of the crop, lateral table, noise bank.

    Build it once with `prepare` and pass it as ``params`` to render many small batches (a closed-loop
    simulation renders one batch per control step): the setup (~50 ms) is then paid once.
    """

    params: RendererParams
    ss: int
    crop_bands: tuple[_Rays, ...]
    lateral: _Lateral
    noise: np.ndarray
    """Unit-variance noise fields over the capture, float32 (8, 200, 360), from ``texture_seed + 1`` (`noise_bank`)."""


def prepare(params: RendererParams | None = None, *, ss: int = 2) -> Scene:
    """Precompute a `Scene` for ``params`` (default: the calibrated `default_params`), ``ss`` supersamples."""
    params = default_params() if params is None else params
    if not isinstance(params, RendererParams):
        raise InputError(f"params: expected RendererParams or a Scene, got {type(params).__name__}")
    if int(ss) < 1:
        raise InputError(f"ss = {ss}: supersamples per pixel side must be ≥ 1")
    left, top, right, bottom = pp.CROP_BOX
    cap_w, cap_h = pp.CAPTURE_SIZE
    noise = noise_bank(params.texture_seed + 1, params.noise_blur, (8, cap_h, cap_w))
    return Scene(
        params=params,
        ss=int(ss),
        crop_bands=tuple(_bands(params, (top, bottom), (left, right), int(ss))),
        lateral=_lateral(params),
        noise=noise.astype(np.float32),
    )


def noise_bank(seed: int, blur: float, shape: tuple[int, int, int]) -> np.ndarray:
    """Unit-variance noise fields float64 ``shape`` (K, H, W): white Gaussian noise, Gaussian-filtered with
    standard deviation ``blur`` pixels (periodic edges, so shifted windows stay seamless) and renormalised."""
    noise = np.random.default_rng(seed).standard_normal(shape)
    if blur <= 0:
        return noise
    from scipy.ndimage import gaussian_filter

    smooth = gaussian_filter(noise, sigma=(0.0, blur, blur), mode="wrap")
    return smooth / smooth.std(axis=(1, 2), keepdims=True)


def _scene(params, ss) -> Scene:
    if isinstance(params, Scene):
        if ss is not None and int(ss) != params.ss:
            raise InputError(f"ss = {ss} differs from the prepared scene's ss = {params.ss}")
        return params
    return prepare(params, ss=2 if ss is None else ss)


def _render(states, seed, scene: Scene, bands, batch, progress, finish: Callable):
    states = _check_states(states)
    rng = np.random.default_rng(seed)
    n = states.shape[0]
    nuis = _nuisance(scene.params, n, rng, scene.noise.shape[0])
    outputs = []
    for start in range(0, n, batch):
        stop = min(start + batch, n)
        part = _Nuisance(*(getattr(nuis, f.name)[start:stop] for f in fields(_Nuisance)))
        gray = np.concatenate(
            [_shade(r, states[start:stop], scene.params, part, scene.lateral, scene.noise) for r in bands],
            axis=1,
        )
        outputs.append(finish(np.clip(np.rint(gray), 0, 255).astype(np.uint8)))
        if progress is not None:
            progress(stop, n)
    if not outputs:
        h = sum(r.shape[0] for r in bands)
        return finish(np.zeros((0, h, bands[0].shape[1]), dtype=np.uint8))
    return np.concatenate(outputs)


def render_capture(
    states,
    *,
    seed: int | np.random.Generator | None = 0,
    params: RendererParams | Scene | None = None,
    ss: int | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> np.ndarray:
    """The full 360×200 grayscale captures of states (for figures, and for `preprocess.from_capture`).

    Arguments as for `render`. Returns uint8 (N, 200, 360). ``preprocess.from_capture`` of the result equals
    `render` for the same seed.
    """
    scene = _scene(params, ss)
    cap_w, cap_h = pp.CAPTURE_SIZE
    bands = _bands(scene.params, (0, cap_h), (0, cap_w), scene.ss)
    return _render(states, seed, scene, bands, 32, progress, lambda g: g)


def render(
    states,
    *,
    seed: int | np.random.Generator | None = 0,
    params: RendererParams | Scene | None = None,
    ss: int | None = None,
    batch: int = 64,
    progress: Callable[[int, int], None] | None = None,
) -> np.ndarray:
    """TinyTaxiNet observations of states: render the capture, then TinyTaxiNet's preprocessing.

    Arguments:
        states: (N, 3) rows (p m, θ deg, downtrack m). seed: int or ``np.random.Generator`` for the nuisance
        variation; the result is deterministic for a
            seed and does not depend on ``batch``.
        params: `RendererParams` (default: the calibrated `default_params`), or a `Scene` from `prepare`
            to reuse its precomputation across calls.
        ss: supersamples per pixel side in the far rows (default 2; must match a given `Scene`). progress:
        ``progress(done, total)``, called after each batch.

    Returns: float32 (N, 8, 16) in [0, 1], the network reads them flattened row-major.

    Only the capture pixels inside TinyTaxiNet's crop are rendered: the crop discards the others, so the
    result equals ``preprocess.from_capture(render_capture(...))`` for the same seed.
    """
    scene = _scene(params, ss)

    def finish(gray):
        if len(gray) == 0:
            return np.zeros((0, *pp.OBSERVATION_SHAPE), dtype=np.float32)
        return pp.blocks_to_observation(np.stack([pp.resize_cropped(g) for g in gray]))

    out = _render(states, seed, scene, scene.crop_bands, batch, progress, finish)
    return out.reshape(-1, *pp.OBSERVATION_SHAPE)
