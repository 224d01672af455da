"""Simulated needle insertions: the thesis' Figure 3.6 protocol, plus optional MR realism.

Default (every realism option off) is the thesis' algorithm for artificial needle
images (section 3.3.1, Figure 3.6), implemented as written:

1. a white canvas (255) the size of the MR frame;
2. a black needle painted from the insertion point at the insertion angle to the
   insertion depth, ``needle_diameter_mm`` wide (1.41 mm = 4 px at 0.352 mm): a band
   with anti-aliased sides and flat ends, so the black stops exactly at the real tip;
3. a Gaussian blur with sigma 4 px along x (columns) and 3 px along y (rows);
   the blurred canvas is rounded to 8 bits, as ImageJ does for 8-bit images;
4. composited over the real MR frame (mapped to 0..255) "ignoring the white pixels":
   read here as ImageJ's transparent-white copy, i.e. the canvas *replaces* the base
   wherever it is not pure white (255). ``compositing="min"`` takes the darker of the
   two instead (measured to give the same tracking scores).

220 frames, the insertion growing by one pixel (0.352 mm) per frame from 80 px (the
range of the thesis' Figures 3.12 and 3.19: 80 to 300 px), straight or curved
(constant-radius arc tangent to the insertion direction at the entry point).
Frames are 8-bit values (0..255) in the base slice's real patient geometry.

Realism beyond the thesis, each off by default (``SimulationConfig.realistic()``
turns all on):

- ``artifact``: the needle is a signal *void* ``artifact_width_factor`` times wider
  than the needle (susceptibility artifact), multiplying the tissue signal, with a
  faint bright rim (``rim_gain``), instead of the painted black needle;
- ``gaps``: stretches along the shaft where the void nearly vanishes (partial volume);
- ``void_tip_offset_mm``: the void ends this far past (> 0) or short of (< 0) the real tip;
- ``noise_fraction``: Rician noise, sigma as a fraction of the median tissue signal;
- ``twelve_bit``: 12-bit stored values with an arbitrary RescaleSlope/Intercept;
- ``oblique_deg``: the imaging plane tilted by this angle (oblique DICOM geometry);
- ``kinematic_errors``: the robot's entry point, direction, radius and depth are wrong
  (``entry_error_mm``, ``direction_error_deg``, ``radius_error_fraction``,
  ``depth_bias_mm``, ``depth_scale_error``, ``depth_noise_mm``);
- ``distractors``: dark elongated structures (vessels, bowel gas) near the path,
  one of them parallel to the needle;
- ``invisible_fraction``: frames in which the needle cannot be seen (out of plane, or
  motion-corrupted with ghosting); truth marks them ``visible: false``.

Public API: :class:`SimulationConfig`, :func:`simulate_sequence` returning a
:class:`SimulatedSequence` (frames, kinematics, truth) whose :meth:`~SimulatedSequence.write`
writes a navapp-sequence/1 folder.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from navapp.errors import InputError
from navapp.geometry import PlaneGeometry, normalize
from navapp.sequence import (
    Curvature,
    Frame,
    KinematicFrame,
    Kinematics,
    Truth,
    TruthFrame,
    write_sequence,
)
from navapp.tracking.base_images import load_base_image
from navapp.tracking.result import NeedleModel

__all__ = [
    "NeedlePath",
    "SimulatedSequence",
    "SimulationConfig",
    "render_thesis_needle",
    "simulate_sequence",
]


@dataclass(frozen=True)
class SimulationConfig:
    """Everything that defines a simulated insertion. Lengths in mm unless ``_px``.

    Geometry (pixel coordinates are (column, row) of the frame):
        curved: constant-radius arc instead of a straight needle.
        frames: number of frames.
        pixel_spacing_mm, columns, rows: the frame grid (square pixels).
        entry_pixel: real insertion point (column, row).
        insertion_angle_deg: real insertion direction in the image, from the +column
            axis toward +row (screen clockwise).
        initial_depth_px, depth_step_px: insertion depth of the first frame and its growth
            per frame, in pixels (thesis: 80 and 1).
        needle_diameter_mm: 1.41 as in the thesis.
        radius_mm: real radius of a curved needle; ``bend_sign`` +1 bends toward
            increasing angle (clockwise on screen), -1 the other way.
        blur_sigma_px: thesis Gaussian blur (sigma x = columns, sigma y = rows).
        compositing: "replace" (ImageJ transparent-white copy) or "min".
        frame_interval_s: time between frames.
        seed: seeds every random choice (noise, gaps, distractors, errors, invisibility).

    Realism (see the module docstring; ``realistic()`` sets the marked values):
        artifact (on), artifact_width_factor (void width / needle diameter),
            void_depth (fraction of signal lost at the void's centre), rim_gain
            (relative brightening of the rim).
        gaps (on), gap_count, gap_length_mm (min, max): fixed along the shaft.
        void_tip_offset_mm (-0.5): where the void ends relative to the real tip.
        noise_fraction (0.08): Rician sigma / median tissue signal.
        twelve_bit (on), rescale_slope, rescale_intercept: stored 0..4095 values.
        oblique_deg (25): tilt of the imaging plane.
        kinematic_errors (on): entry_error_mm (in plane; 30 % of it off plane),
            direction_error_deg (in plane; 30 % of it off plane), radius_error_fraction,
            depth_bias_mm, depth_scale_error (reported = real x (1 + e) + bias + noise),
            depth_noise_mm (per-frame sd).
        distractors (on), distractor_count.
        invisible_fraction (0.06): frames without a visible needle.
    """

    curved: bool = False
    frames: int = 220
    seed: int = 0
    pixel_spacing_mm: float = 0.352
    columns: int = 576
    rows: int = 584
    entry_pixel: tuple[float, float] = (120.0, 110.0)
    insertion_angle_deg: float = 40.0
    initial_depth_px: float = 80.0
    depth_step_px: float = 1.0
    needle_diameter_mm: float = 1.41
    radius_mm: float = 200.0
    bend_sign: int = 1
    blur_sigma_px: tuple[float, float] = (4.0, 3.0)
    compositing: str = "replace"
    frame_interval_s: float = 1.0
    # ---- realism, all off by default
    artifact: bool = False
    artifact_width_factor: float = 3.0
    void_depth: float = 0.85
    rim_gain: float = 0.12
    gaps: bool = False
    gap_count: int = 3
    gap_length_mm: tuple[float, float] = (3.0, 8.0)
    void_tip_offset_mm: float = 0.0
    noise_fraction: float = 0.0
    twelve_bit: bool = False
    rescale_slope: float = 0.173
    rescale_intercept: float = -25.0
    oblique_deg: float = 0.0
    kinematic_errors: bool = False
    entry_error_mm: float = 1.5
    direction_error_deg: float = 3.0
    radius_error_fraction: float = 0.15
    depth_bias_mm: float = 1.0
    depth_scale_error: float = 0.02
    depth_noise_mm: float = 0.3
    distractors: bool = False
    distractor_count: int = 6
    invisible_fraction: float = 0.0

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise InputError(f"frames must be at least 1, got {self.frames}")
        if self.pixel_spacing_mm <= 0:
            raise InputError(f"pixel spacing must be positive, got {self.pixel_spacing_mm}")
        if self.columns < 16 or self.rows < 16:
            raise InputError(f"frame size must be at least 16x16, got {self.columns}x{self.rows}")
        if self.compositing not in ("replace", "min"):
            raise InputError(f"compositing must be 'replace' or 'min', got {self.compositing!r}")
        if self.curved and self.radius_mm <= 0:
            raise InputError(f"radius must be positive, got {self.radius_mm}")
        if self.bend_sign not in (-1, 1):
            raise InputError(f"bend_sign must be +1 or -1, got {self.bend_sign}")
        if not 0.0 <= self.invisible_fraction < 1.0:
            raise InputError(f"invisible fraction must be in [0, 1), got {self.invisible_fraction}")
        if self.noise_fraction < 0:
            raise InputError(f"noise fraction must be >= 0, got {self.noise_fraction}")
        if self.artifact_width_factor < 1.0:
            raise InputError(
                f"artifact width factor must be >= 1, got {self.artifact_width_factor}"
            )

    @classmethod
    def realistic(cls, **overrides) -> SimulationConfig:
        """Every realism option on, with the documented default strengths."""
        values = dict(
            artifact=True,
            gaps=True,
            void_tip_offset_mm=-0.5,
            noise_fraction=0.08,
            twelve_bit=True,
            oblique_deg=25.0,
            kinematic_errors=True,
            distractors=True,
            invisible_fraction=0.06,
        )
        values.update(overrides)
        return cls(**values)

    @property
    def any_realism(self) -> bool:
        return bool(
            self.artifact
            or self.gaps
            or self.void_tip_offset_mm
            or self.noise_fraction
            or self.twelve_bit
            or self.oblique_deg
            or self.kinematic_errors
            or self.distractors
            or self.invisible_fraction
        )

    def depth_px(self, index: int) -> float:
        """Real insertion depth (arc length, pixels) of frame ``index`` (0-based)."""
        return self.initial_depth_px + index * self.depth_step_px


# ------------------------------------------------------------------ needle path
@dataclass(frozen=True)
class NeedlePath:
    """A needle's centreline in pixel coordinates: a ray or a constant-radius arc.

    ``entry`` (2,) (column, row); ``angle_rad`` the tangent at the entry; ``radius_px``
    None for straight; ``bend_sign`` as in :class:`SimulationConfig`.
    """

    entry: np.ndarray
    angle_rad: float
    radius_px: float | None = None
    bend_sign: int = 1

    @property
    def direction(self) -> np.ndarray:
        return np.array([math.cos(self.angle_rad), math.sin(self.angle_rad)])

    @property
    def bend_normal(self) -> np.ndarray:
        """Unit vector from the entry toward the arc centre."""
        return self.bend_sign * np.array([-math.sin(self.angle_rad), math.cos(self.angle_rad)])

    @property
    def centre(self) -> np.ndarray:
        if self.radius_px is None:
            raise ValueError("a straight path has no centre")
        return self.entry + self.radius_px * self.bend_normal

    def point(self, s) -> np.ndarray:
        """Points at arc lengths ``s`` (N,) px from the entry, (N, 2)."""
        s = np.atleast_1d(np.asarray(s, dtype=np.float64))
        if self.radius_px is None:
            return self.entry[np.newaxis, :] + s[:, np.newaxis] * self.direction[np.newaxis, :]
        c = self.centre
        phi0 = math.atan2(self.entry[1] - c[1], self.entry[0] - c[0])
        phi = phi0 + self.bend_sign * s / self.radius_px
        return np.column_stack(
            [c[0] + self.radius_px * np.cos(phi), c[1] + self.radius_px * np.sin(phi)]
        )

    def tangent(self, s: float) -> np.ndarray:
        """Unit tangent (2,) at arc length ``s`` px."""
        a = self.angle_rad
        if self.radius_px is not None:
            a += self.bend_sign * s / self.radius_px
        return np.array([math.cos(a), math.sin(a)])

    def model(self) -> NeedleModel:
        """The true needle model in this frame: line (rho, theta) or arc (a, b, r)."""
        if self.radius_px is not None:
            c = self.centre
            return NeedleModel("arc", (c[0], c[1], self.radius_px))
        theta = math.degrees(self.angle_rad) + 90.0
        n = np.array([math.cos(math.radians(theta)), math.sin(math.radians(theta))])
        rho = float(self.entry @ n)
        theta = theta % 360.0
        if theta >= 180.0:
            theta -= 180.0
            rho = -rho
        return NeedleModel("line", (rho, theta))

    def coordinates(self, cols: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length ``s`` of the nearest centreline point and signed normal offset ``t``.

        For an arc, ``s`` is the angle swept from the entry times the radius
        (may be negative or exceed any depth) and ``t`` the distance from the circle.
        """
        if self.radius_px is None:
            dc = cols - self.entry[0]
            dr = rows - self.entry[1]
            u = self.direction
            return dc * u[0] + dr * u[1], -dc * u[1] + dr * u[0]
        c = self.centre
        dc = cols - c[0]
        dr = rows - c[1]
        phi0 = math.atan2(self.entry[1] - c[1], self.entry[0] - c[0])
        dphi = np.angle(np.exp(1j * (np.arctan2(dr, dc) - phi0)))
        s = self.bend_sign * dphi * self.radius_px
        t = np.hypot(dc, dr) - self.radius_px
        return s, t

    def distance(self, cols: np.ndarray, rows: np.ndarray, length_px: float) -> np.ndarray:
        """Distance (px) of pixel centres from the centreline segment [0, length_px]."""
        s, t = self.coordinates(cols, rows)
        d = np.abs(t)
        ends = self.point([0.0, max(length_px, 0.0)])
        d_start = np.hypot(cols - ends[0, 0], rows - ends[0, 1])
        d_end = np.hypot(cols - ends[1, 0], rows - ends[1, 1])
        outside = (s < 0) | (s > length_px)
        return np.where(outside, np.minimum(d_start, d_end), d)


def _grid_box(path: NeedlePath, length_px: float, margin: float, shape) -> tuple[slice, slice]:
    """Rows/columns slices bounding the path up to ``length_px`` plus ``margin`` px."""
    pts = path.point(np.linspace(0.0, max(length_px, 0.0), 64))
    rows, cols = shape
    c0 = max(math.floor(pts[:, 0].min() - margin), 0)
    c1 = min(math.ceil(pts[:, 0].max() + margin) + 1, cols)
    r0 = max(math.floor(pts[:, 1].min() - margin), 0)
    r1 = min(math.ceil(pts[:, 1].max() + margin) + 1, rows)
    return slice(r0, max(r0, r1)), slice(c0, max(c0, c1))


def _shaft_mask(s: np.ndarray, gaps: tuple[tuple[float, float], ...], depth: float) -> np.ndarray:
    """1 along the shaft, ~0.15 inside gaps (smooth 1 px edges); gaps beyond ``depth`` ignored."""
    m = np.ones_like(s)
    for start, end in gaps:
        if start >= depth:
            continue
        inside = np.clip(np.minimum(s - start, end - s) + 0.5, 0.0, 1.0)
        m = m * (1.0 - 0.85 * inside)
    return m


def render_thesis_needle(
    shape: tuple[int, int],
    path: NeedlePath,
    length_px: float,
    diameter_px: float,
    blur_sigma_px: tuple[float, float] = (4.0, 3.0),
    gaps: tuple[tuple[float, float], ...] = (),
) -> np.ndarray:
    """Figure 3.6 steps 1-3: the blurred needle canvas, uint8 (rows, columns), white = 255.

    The needle is painted black with anti-aliased edges (pixel coverage of the
    ``diameter_px`` band around the centreline, flat ends at arc lengths 0 and
    ``length_px``), then blurred with sigma
    (x, y) = ``blur_sigma_px`` and rounded to 8 bits.
    """
    sx, sy = blur_sigma_px
    canvas = np.full(shape, 255.0, dtype=np.float32)
    if length_px <= 0:
        return canvas.astype(np.uint8)
    kx = 2 * math.ceil(3.5 * sx) + 1 if sx > 0 else 1
    ky = 2 * math.ceil(3.5 * sy) + 1 if sy > 0 else 1
    margin = diameter_px + max(kx, ky)
    rs, cs = _grid_box(path, length_px, margin, shape)
    rr, cc = np.mgrid[rs, cs].astype(np.float64)
    s, t = path.coordinates(cc, rr)
    # a band of the needle's width with flat ends at the entry and at the insertion depth
    coverage = np.clip(diameter_px / 2.0 + 0.5 - np.abs(t), 0.0, 1.0)
    coverage *= np.clip(s + 0.5, 0.0, 1.0) * np.clip(length_px + 0.5 - s, 0.0, 1.0)
    if gaps:
        coverage = coverage * (1.0 - (1.0 - _shaft_mask(s, gaps, length_px)) / 0.85)
    patch = (255.0 * (1.0 - coverage)).astype(np.float32)
    if sx > 0 or sy > 0:
        patch = cv2.GaussianBlur(
            patch,
            (kx, ky),
            sigmaX=max(sx, 1e-6),
            sigmaY=max(sy, 1e-6),
            borderType=cv2.BORDER_REPLICATE,
        )
    canvas[rs, cs] = patch
    return np.clip(np.rint(canvas), 0, 255).astype(np.uint8)


def _artifact_modulation(
    shape: tuple[int, int],
    path: NeedlePath,
    void_length_px: float,
    width_px: float,
    void_depth: float,
    rim_gain: float,
    gaps: tuple[tuple[float, float], ...],
    strength_profile: np.ndarray | None = None,
) -> tuple[tuple[slice, slice], np.ndarray]:
    """Multiplicative signal factor (patch) of a susceptibility void with a bright rim.

    ``strength_profile`` (K,) scales the void along the shaft, sampled every pixel of
    arc length (a slowly varying, fixed pattern: the artifact is uneven).
    """
    half = width_px / 2.0
    margin = half + 8.0
    rs, cs = _grid_box(path, void_length_px, margin, shape)
    rr, cc = np.mgrid[rs, cs].astype(np.float64)
    s, t = path.coordinates(cc, rr)
    d = np.abs(t)
    edge = 1.2  # px, half-width of the void's soft edge
    across = np.clip((half + edge - d) / (2 * edge), 0.0, 1.0)
    across = across * across * (3 - 2 * across)  # smoothstep
    # flat ends: the void stops at the entry and at void_length_px, not with a round cap
    across = across * np.clip(s + 0.5, 0.0, 1.0) * np.clip(void_length_px + 0.5 - s, 0.0, 1.0)
    along = _shaft_mask(s, gaps, void_length_px) if gaps else np.ones_like(s)
    if strength_profile is not None:
        idx = np.clip(np.rint(s), 0, strength_profile.size - 1).astype(np.intp)
        along = along * strength_profile[idx]
    void = void_depth * across * along
    inside_shaft = np.clip(s + 0.5, 0.0, 1.0) * np.clip(void_length_px + 0.5 - s, 0.0, 1.0)
    rim = rim_gain * np.exp(-(((d - half - edge) / 1.5) ** 2)) * along * inside_shaft
    factor = (1.0 - void) * (1.0 + rim)
    factor = cv2.GaussianBlur(factor.astype(np.float32), (0, 0), 0.7)
    return (rs, cs), factor


def _dark_structures(
    shape: tuple[int, int], path: NeedlePath, max_length_px: float, count: int, rng
) -> np.ndarray:
    """A multiplicative factor (rows, columns) with dark elongated structures near the path.

    The first is parallel to the needle 18-26 px to one side, the second crosses the
    path, the others lie at random within 60 px of it.
    """
    rows, cols = shape
    factor = np.ones(shape, dtype=np.float32)
    rr, cc = np.mgrid[0:rows, 0:cols].astype(np.float32)
    direction = path.direction
    normal = np.array([-direction[1], direction[0]])
    for k in range(count):
        s_mid = rng.uniform(0.25, 0.85) * max_length_px
        mid = path.point([s_mid])[0]
        if k == 0:
            offset = rng.choice([-1.0, 1.0]) * rng.uniform(18.0, 26.0)
            centre = mid + offset * normal
            angle = math.atan2(direction[1], direction[0]) + math.radians(rng.uniform(-3, 3))
            length = rng.uniform(60.0, 110.0)
        elif k == 1:
            centre = mid
            angle = math.atan2(direction[1], direction[0]) + math.radians(rng.uniform(50, 130))
            length = rng.uniform(40.0, 80.0)
        else:
            centre = mid + rng.uniform(-60.0, 60.0, size=2)
            angle = rng.uniform(0.0, math.pi)
            length = rng.uniform(20.0, 90.0)
        half_width = rng.uniform(2.5, 6.0)
        strength = rng.uniform(0.45, 0.75)
        u = np.array([math.cos(angle), math.sin(angle)], dtype=np.float32)
        dc = cc - np.float32(centre[0])
        dr = rr - np.float32(centre[1])
        along = dc * u[0] + dr * u[1]
        across = -dc * u[1] + dr * u[0]
        q = (along / np.float32(length / 2.0)) ** 2 + (across / np.float32(half_width)) ** 2
        factor *= 1.0 - np.float32(strength) * np.exp(-q).astype(np.float32)
    return factor


def _gap_intervals(cfg: SimulationConfig, rng) -> tuple[tuple[float, float], ...]:
    """Gap intervals (start, end) in px of arc length, fixed for the whole insertion."""
    if not cfg.gaps or cfg.gap_count <= 0:
        return ()
    max_depth = cfg.depth_px(cfg.frames - 1)
    lo, hi = 0.15 * max_depth, 0.85 * max_depth
    out = []
    for _ in range(cfg.gap_count):
        length = rng.uniform(*cfg.gap_length_mm) / cfg.pixel_spacing_mm
        start = rng.uniform(lo, max(lo, hi - length))
        out.append((float(start), float(start + length)))
    return tuple(sorted(out))


def _invisible_frames(cfg: SimulationConfig, rng) -> set[int]:
    """0-based frame indices without a visible needle: runs of 1-4 frames after frame 5."""
    target = round(cfg.invisible_fraction * cfg.frames)
    out: set[int] = set()
    first = min(5, cfg.frames)
    guard = 0
    while len(out) < target and guard < 1000 and cfg.frames > first:
        guard += 1
        start = int(rng.integers(first, cfg.frames))
        run = int(rng.integers(1, 5))
        out.update(range(start, min(start + run, cfg.frames)))
    return set(sorted(out)[:target]) if target else set()


def _oblique_geometry(geometry: PlaneGeometry, degrees: float) -> PlaneGeometry:
    """``geometry`` rotated by ``degrees`` about a fixed tilted in-plane-ish axis, same centre."""
    if not degrees:
        return geometry
    axis = normalize(
        0.8 * geometry.row_direction + 0.45 * geometry.column_direction + 0.2 * geometry.normal
    )
    rot, _ = cv2.Rodrigues((axis * math.radians(degrees)).reshape(3, 1))
    return PlaneGeometry.from_centre(
        geometry.centre,
        rot @ geometry.row_direction,
        rot @ geometry.column_direction,
        geometry.pixel_spacing,
        geometry.rows,
        geometry.columns,
    )


def _rotate(v: np.ndarray, axis: np.ndarray, degrees: float) -> np.ndarray:
    rot, _ = cv2.Rodrigues((normalize(axis) * math.radians(degrees)).reshape(3, 1))
    return rot @ v


# ------------------------------------------------------------------ the sequence
@dataclass(frozen=True, eq=False)
class SimulatedSequence:
    """A simulated insertion in memory.

    Attributes:
        config: what produced it.
        frames: the MR frames (rescaled values, real geometry), InstanceNumber 1..N.
        kinematics: what the robot reports (with errors when ``kinematic_errors``).
        truth: the real tip, tangent and visibility per frame.
        path: the real needle centreline in the frames' pixel grid.
        true_model: the real needle model (line or arc) in that grid.
        bits_stored, rescale_slope, rescale_intercept: how :meth:`write` stores the frames.
    """

    config: SimulationConfig
    frames: tuple[Frame, ...]
    kinematics: Kinematics
    truth: Truth
    path: NeedlePath
    true_model: NeedleModel
    bits_stored: int = 8
    rescale_slope: float = 1.0
    rescale_intercept: float = 0.0
    invisible: frozenset[int] = field(default_factory=frozenset)

    def write(self, folder: str | Path) -> Path:
        """Write the navapp-sequence/1 folder (frames/, kinematics.json, truth.json)."""
        return write_sequence(
            folder,
            self.frames,
            self.kinematics,
            self.truth,
            bits_stored=self.bits_stored,
            rescale_slope=self.rescale_slope,
            rescale_intercept=self.rescale_intercept,
        )


def simulate_sequence(config: SimulationConfig | None = None) -> SimulatedSequence:
    """Simulate one insertion (see the module docstring for the protocol and options)."""
    cfg = config or SimulationConfig()
    rng = np.random.default_rng(cfg.seed)
    shape = (cfg.rows, cfg.columns)
    base = load_base_image(cfg.pixel_spacing_mm, cfg.columns, cfg.rows)
    geometry = _oblique_geometry(base.geometry, cfg.oblique_deg)
    spacing = cfg.pixel_spacing_mm
    diameter_px = cfg.needle_diameter_mm / spacing
    path = NeedlePath(
        np.asarray(cfg.entry_pixel, dtype=np.float64),
        math.radians(cfg.insertion_angle_deg),
        cfg.radius_mm / spacing if cfg.curved else None,
        cfg.bend_sign,
    )
    max_depth_px = cfg.depth_px(cfg.frames - 1)
    for s in (0.0, max_depth_px):
        c, r = path.point([s])[0]
        if not geometry.contains_pixel(c, r, margin=2.0):
            raise InputError(
                f"simulation: the needle leaves the {cfg.columns}x{cfg.rows} frame at depth "
                f"{s:.0f} px (pixel {c:.0f}, {r:.0f}); change the entry, angle, size or frame count"
            )

    base8 = base.as_8bit().astype(np.float32)
    gaps = _gap_intervals(cfg, rng)
    profile = None
    if cfg.artifact:
        n = int(max_depth_px + 64)
        knots = rng.uniform(0.75, 1.0, size=n // 20 + 2)
        profile = np.interp(np.arange(n), np.arange(knots.size) * 20.0, knots)
    if cfg.distractors:
        base8 = base8 * _dark_structures(shape, path, max_depth_px, cfg.distractor_count, rng)
    invisible = _invisible_frames(cfg, rng)
    tissue = base8[base8 > 20]
    tissue_level = float(np.median(tissue)) if tissue.size else 100.0
    noise_sigma = cfg.noise_fraction * tissue_level

    frames = []
    truth_frames = []
    kin_frames = []
    entry_err = np.zeros(3)
    dir_err = 0.0
    tilt_err = 0.0
    if cfg.kinematic_errors:
        phi = rng.uniform(0, 2 * math.pi)
        in_plane = cfg.entry_error_mm * np.array([math.cos(phi), math.sin(phi)])
        entry_err = geometry.plane_direction_to_patient(in_plane)[0] + geometry.normal * (
            rng.choice([-1, 1]) * 0.3 * cfg.entry_error_mm
        )
        dir_err = float(rng.choice([-1, 1]) * cfg.direction_error_deg)
        tilt_err = float(rng.choice([-1, 1]) * 0.3 * cfg.direction_error_deg)

    for k in range(cfg.frames):
        depth_px = cfg.depth_px(k)
        visible = k not in invisible
        void_px = depth_px + cfg.void_tip_offset_mm / spacing
        if cfg.artifact:
            signal = base8.copy()
            if visible:
                (rs, cs), factor = _artifact_modulation(
                    shape,
                    path,
                    void_px,
                    cfg.artifact_width_factor * diameter_px,
                    cfg.void_depth * float(rng.uniform(0.9, 1.0)),
                    cfg.rim_gain,
                    gaps,
                    profile,
                )
                signal[rs, cs] *= factor
        else:
            needle = render_thesis_needle(
                shape,
                path,
                void_px if visible else 0.0,
                diameter_px,
                cfg.blur_sigma_px,
                gaps,
            ).astype(np.float32)
            if cfg.compositing == "replace":
                signal = np.where(needle < 255.0, needle, base8)
            else:
                signal = np.minimum(needle, base8)
        if not visible and k % 2 == 1:
            # motion-corrupted frame: ghost copies along the phase-encoding direction
            ghost = np.roll(signal, int(rng.integers(8, 30)), axis=0)
            signal = 0.7 * signal + 0.3 * ghost
        if noise_sigma > 0:
            n1 = rng.normal(0.0, noise_sigma, shape).astype(np.float32)
            n2 = rng.normal(0.0, noise_sigma, shape).astype(np.float32)
            signal = np.sqrt((signal + n1) ** 2 + n2**2)
        if cfg.twelve_bit:
            stored = np.clip(np.rint(signal * (4000.0 / 255.0)), 0, 4095)
            pixels = stored * cfg.rescale_slope + cfg.rescale_intercept
        else:
            pixels = np.clip(np.rint(signal), 0, 255)
        time_s = k * cfg.frame_interval_s
        frames.append(Frame(pixels.astype(np.float32), geometry, instance=k + 1, time_s=time_s))

        tip_px = path.point([depth_px])[0]
        tip = geometry.pixel_to_patient(tip_px)[0]
        tangent = normalize(geometry.plane_direction_to_patient(path.tangent(depth_px))[0])
        truth_frames.append(TruthFrame(k + 1, tip, tangent, visible))

        depth_mm = depth_px * spacing
        if cfg.kinematic_errors:
            depth_mm = (
                depth_mm * (1.0 + cfg.depth_scale_error)
                + cfg.depth_bias_mm
                + float(rng.normal(0.0, cfg.depth_noise_mm))
            )
        kin_frames.append(KinematicFrame(k + 1, float(depth_mm), time_s))

    entry = geometry.pixel_to_patient(path.entry)[0] + entry_err
    direction = normalize(geometry.plane_direction_to_patient(path.direction)[0])
    bend = normalize(geometry.plane_direction_to_patient(path.bend_normal)[0])
    if dir_err or tilt_err:
        direction = normalize(_rotate(direction, geometry.normal, dir_err))
        bend = normalize(_rotate(bend, geometry.normal, dir_err))
        axis = np.cross(direction, geometry.normal)
        direction = normalize(_rotate(direction, axis, tilt_err))
        bend = normalize(bend - np.dot(bend, direction) * direction)
    curvature = None
    if cfg.curved:
        radius = cfg.radius_mm
        if cfg.kinematic_errors:
            radius *= 1.0 + float(rng.choice([-1, 1])) * cfg.radius_error_fraction
        curvature = Curvature(float(radius), bend)
    kinematics = Kinematics(entry, direction, cfg.needle_diameter_mm, curvature, tuple(kin_frames))
    return SimulatedSequence(
        config=cfg,
        frames=tuple(frames),
        kinematics=kinematics,
        truth=Truth(tuple(truth_frames)),
        path=path,
        true_model=path.model(),
        bits_stored=12 if cfg.twelve_bit else 8,
        rescale_slope=cfg.rescale_slope if cfg.twelve_bit else 1.0,
        rescale_intercept=cfg.rescale_intercept if cfg.twelve_bit else 0.0,
        invisible=frozenset(i + 1 for i in invisible),
    )
