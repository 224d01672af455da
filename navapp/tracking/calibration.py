"""Void-tip calibration: where the needle's signal void ends relative to its real tip.

In MRI the void around a needle does not end exactly at the tip: depending on the
needle, the sequence and the angle to B0 it ends up to a few millimetres short of or
past it. :class:`~navapp.tracking.tracker.TrackerConfig` takes that offset as
``void_tip_offset_mm`` (the void ends this far *past* the real tip; the tracker
subtracts it from the image end before fusing it with the robot's depth). A site
measures it once on phantom runs whose true tip is known (truth.json):

1. track each sequence with the tracker (``config``, uncalibrated by default);
2. keep the frames whose tip the image placed: status ``tracked``, tip source
   ``image`` or ``fused`` (after the tracker confirmed the void's end), needle
   visible in the truth. Frames placed by the kinematics alone carry the robot's
   depth error, not the void's;
3. the signed along-needle error of each kept tip, ``(tip - true tip) . true
   direction`` (mm, > 0: the reported tip lies past the real one);
4. the offset is the config's own offset plus the median of those errors.

Sign: a void that ends 1.5 mm past the tip makes the uncalibrated tracker report its
tip 1.5 mm too far, the median error is +1.5 mm, and the tracker given
``void_tip_offset_mm = +1.5`` moves its image end back by 1.5 mm. Step 4 adds the
config's offset because the tracker subtracts it exactly from every image end, so a
run already calibrated with ``c`` shows a residual of ``true - c`` (on the
realistic straight simulation, seed 1000: residual -0.459 mm at 0, +0.042 mm at
-0.5: a slope of -1.00).

Why the reported tip and not the raw image end: the raw end is internal to the
tracker, and the quantity a calibration must cancel is the bias of what the tracker
reports, which is what is measured here (including any bias of the end detector
itself).

Spread: the robust per-frame scatter (1.4826 x the median absolute deviation) and a
95 % interval of the median from a moving-block bootstrap (blocks of
``block_frames`` consecutive kept frames of one sequence: the filtered tips of
neighbouring frames are correlated, so resampling single frames would understate
the uncertainty). With ``verify`` the sequences are tracked once more with the
estimate and the residual median along-needle error is reported (about 0 when the
calibration holds).

The robot's depth scale: a robot whose depth encoder (or the needle's slip in
tissue) reports ``real x (1 + e)`` makes the tracker's depth offset drift by ``e`` per
mm of insertion, which the offset's random walk follows a few frames late (about
0.1 mm at 3 %), and puts every frame before the void's end is seen ``e x depth``
further off. The same phantom runs measure ``e`` without any tracking
(:func:`fit_robot_depth_scale`): the reported depth against the true tip's advance
(``c + (1 + e) x advance``, one constant per run, one slope). The constant (the depth
bias and the registration's entry error) is not measured: one run's entry error is
as large as a bias. The scale is measured first, and the void-tip offset is then
measured with it taken out, so the offset holds the void's and the end detector's
bias alone.

One phantom run is not the last word: on the realistic straight simulation three
runs (seeds 1000-1002) give -0.436, -0.349 and -0.403 mm, so several runs (pooled,
their frames together) are worth their time.

Pure numpy on top of the tracker; no Qt, no VTK.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import NamedTuple

import numpy as np

from navapp.errors import InputError
from navapp.sequence import TrackingSequence
from navapp.tracking.result import Z_95, TipSource, TrackResult, TrackStatus
from navapp.tracking.tracker import TrackerConfig, track_sequence

__all__ = [
    "CALIBRATED_OFFSET_SIGMA_FLOOR_MM",
    "CALIBRATION_FORMAT",
    "MAX_DEPTH_SCALE_ERROR",
    "MAX_TIP_OFFSET_MM",
    "MIN_DEPTH_SCALE_SPAN_MM",
    "DepthScaleFit",
    "SequenceCalibration",
    "StoredCalibration",
    "VoidTipCalibration",
    "along_tip_errors",
    "calibrate_void_tip_offset",
    "check_depth_scale_error",
    "check_tip_offset",
    "fit_robot_depth_scale",
    "format_calibration",
    "parse_tip_offset",
    "read_calibration",
    "read_calibration_file",
    "true_advance",
    "write_calibration",
]

#: The ``format`` field of a calibration JSON file.
CALIBRATION_FORMAT = "navapp-void-tip-calibration/1"
#: Offsets beyond this (mm, either sign) are refused: a void never ends a centimetre
#: away from the tip, and the tracker's tip search would not reach it.
MAX_TIP_OFFSET_MM = 10.0
#: The least standard error (mm) a calibration gives its offset for the tracker's
#: reported intervals (``TrackerConfig.void_tip_offset_sigma_mm``). A bootstrap
#: interval sees only the phantom runs measured; the offset moves more than that
#: between runs: three realistic straight phantom seeds (1000-1002) spread by
#: 0.044 mm (sd), and on test seeds 5-39 tracked with seed 1000's offset the tips the
#: image placed were still +0.08 (straight) and +0.12 mm (curved) long in the median.
CALIBRATED_OFFSET_SIGMA_FLOOR_MM = 0.1
#: A robot depth scale error beyond this (either sign) is refused: a robot that
#: reports 20 % too much or too little depth is broken, or the phantom's kinematics
#: are not the robot's, and no calibration should hide it.
MAX_DEPTH_SCALE_ERROR = 0.2
#: The least range of reported depths (mm, over the phantom runs) that measures the
#: scale: over a shorter insertion the slope is mostly the depth's frame noise.
MIN_DEPTH_SCALE_SPAN_MM = 20.0
#: The tip sources whose position along the needle came from the image's void end.
IMAGE_SOURCES = (TipSource.IMAGE, TipSource.FUSED)


@dataclass(frozen=True)
class SequenceCalibration:
    """One phantom sequence's share of a calibration.

    ``frames_used`` of ``frames_total`` frames qualified; ``median_mm`` is the median
    signed along-needle error of those frames (None when none qualified).
    """

    sequence: str
    frames_total: int
    frames_used: int
    median_mm: float | None

    def to_dict(self) -> dict:
        return {
            "sequence": self.sequence,
            "frames_total": self.frames_total,
            "frames_used": self.frames_used,
            "median_mm": self.median_mm,
        }


@dataclass(frozen=True)
class DepthScaleFit:
    """The robot's depth scale error measured on phantom runs.

    Attributes:
        scale_error: ``e`` in ``reported = real x (1 + e)`` (0.02: the robot reports 2 %
            more depth than the needle went), for
            ``TrackerConfig.robot_depth_scale_error``.
        sigma: its standard error (OLS, widened for the residuals' lag-1 correlation).
        residual_mm: sd of the per-frame residuals (the robot's depth noise, mm).
        frames_used: frames fitted, over all runs.
        span_mm: the longest true advance of one run (mm).
    """

    scale_error: float
    sigma: float
    residual_mm: float
    frames_used: int
    span_mm: float

    def to_dict(self) -> dict:
        return {
            "scale_error": self.scale_error,
            "sigma": self.sigma,
            "residual_mm": self.residual_mm,
            "frames_used": self.frames_used,
            "span_mm": self.span_mm,
        }


@dataclass(frozen=True)
class VoidTipCalibration:
    """A measured void-tip offset (mm; > 0: the void ends past the real tip).

    Attributes:
        void_tip_offset_mm: the value for ``TrackerConfig.void_tip_offset_mm``.
        spread_mm: 1.4826 x median absolute deviation of the per-frame errors.
        ci95_mm: (low, high) 95 % moving-block bootstrap interval of the offset.
        frames_used: frames that qualified, over all sequences.
        base_offset_mm: the offset of the tracker runs that were measured (0:
            uncalibrated); the estimate is this plus the median error.
        block_frames: the bootstrap's block length (kept frames).
        sequences: per-sequence counts and medians.
        residual_bias_mm: median along-needle error of the qualifying frames when
            tracked with the estimate (None without verification or when none
            qualified); ``residual_frames`` their count.
        depth_scale: the robot's depth scale error, measured first and taken out of
            the runs the offset was measured on (None: not measured, the runs too
            short or the fit turned off).
    """

    void_tip_offset_mm: float
    spread_mm: float
    ci95_mm: tuple[float, float]
    frames_used: int
    base_offset_mm: float
    block_frames: int
    sequences: tuple[SequenceCalibration, ...]
    residual_bias_mm: float | None = None
    residual_frames: int = 0
    depth_scale: DepthScaleFit | None = None

    @property
    def offset_sigma_mm(self) -> float:
        """The offset's standard error (mm) for the tracker's reported intervals: the
        bootstrap interval's (its half width / 1.96) and, with two or more sequences,
        the spread of their medians (sd), in quadrature; at least
        :data:`CALIBRATED_OFFSET_SIGMA_FLOOR_MM`."""
        lo, hi = self.ci95_mm
        variance = ((hi - lo) / (2.0 * Z_95)) ** 2
        medians = [s.median_mm for s in self.sequences if s.median_mm is not None]
        if len(medians) >= 2:
            variance += float(np.var(medians, ddof=1))
        return max(math.sqrt(variance), CALIBRATED_OFFSET_SIGMA_FLOOR_MM)

    def tracker_config(self, base: TrackerConfig | None = None) -> TrackerConfig:
        """``base`` (default tuning when None) with this offset, its standard error and,
        when measured, the robot's depth scale error: what its file gives
        (:meth:`StoredCalibration.tracker_config`)."""
        scale = None if self.depth_scale is None else self.depth_scale.scale_error
        stored = StoredCalibration(self.void_tip_offset_mm, self.offset_sigma_mm, scale)
        return stored.tracker_config(base)

    def to_dict(self) -> dict:
        return {
            "format": CALIBRATION_FORMAT,
            "void_tip_offset_mm": self.void_tip_offset_mm,
            "void_tip_offset_sigma_mm": self.offset_sigma_mm,
            "spread_mm": self.spread_mm,
            "ci95_mm": list(self.ci95_mm),
            "frames_used": self.frames_used,
            "base_offset_mm": self.base_offset_mm,
            "block_frames": self.block_frames,
            "residual_bias_mm": self.residual_bias_mm,
            "residual_frames": self.residual_frames,
            "sequences": [s.to_dict() for s in self.sequences],
            "robot_depth_scale_error": (
                None if self.depth_scale is None else self.depth_scale.scale_error
            ),
            "robot_depth_scale": None if self.depth_scale is None else self.depth_scale.to_dict(),
        }


# ------------------------------------------------------------------ measuring
def along_tip_errors(
    sequence: TrackingSequence, results: Sequence[TrackResult]
) -> tuple[np.ndarray, int]:
    """Signed along-needle tip errors (M,) mm of the frames whose tip the image placed.

    A frame qualifies when its result is ``tracked`` with tip source ``image`` or
    ``fused`` and truth.json shows the needle visible; the error is
    ``(tip_lps - truth tip) . truth direction`` (> 0: past the real tip), in frame
    order. Returns (errors, number of frames with a result). Raises
    :class:`InputError` when the sequence has no truth.json.
    """
    _require_truth(sequence)
    truth = sequence.truth.by_instance()
    errors = []
    for r in results:
        tf = truth.get(r.instance)
        if (
            tf is None
            or not tf.visible
            or r.tip_lps is None
            or r.status != TrackStatus.TRACKED
            or r.tip_source not in IMAGE_SOURCES
        ):
            continue
        delta = np.asarray(r.tip_lps, dtype=np.float64) - tf.tip
        errors.append(float(delta @ tf.direction))
    return np.asarray(errors, dtype=np.float64), len(results)


def true_advance(sequence: TrackingSequence) -> tuple[np.ndarray, np.ndarray]:
    """(reported depths (N,) mm, true advance (N,) mm) of the frames that have both
    kinematics and truth, in instance order, visible or not (neither needs the image).

    The true advance is how far the real tip has moved along the needle since the first
    such frame: the sum of the true tip's steps, each along the true direction there
    (signed, so a retraction counts back). It needs neither the robot's entry nor its
    direction nor its curvature, so their errors do not enter the scale's fit (fitting
    the robot's tip error instead, a curved needle's 15 % radius error read as +1.8 %
    of scale). InputError without truth.json.
    """
    _require_truth(sequence)
    truth = sequence.truth.by_instance()
    rows = sorted(
        (f.instance, f.insertion_depth_mm)
        for f in sequence.kinematics.frames
        if f.instance in truth
    )
    if not rows:
        return np.zeros(0), np.zeros(0)
    depths = np.array([d for _, d in rows], dtype=np.float64)
    tips = np.array([truth[i].tip for i, _ in rows], dtype=np.float64)
    directions = np.array([truth[i].direction for i, _ in rows], dtype=np.float64)
    steps = np.einsum("ij,ij->i", tips[1:] - tips[:-1], directions[1:])
    return depths, np.concatenate([[0.0], np.cumsum(steps)])


def fit_robot_depth_scale(
    sequences: Sequence[TrackingSequence], *, min_span_mm: float = MIN_DEPTH_SCALE_SPAN_MM
) -> DepthScaleFit | None:
    """The robot's depth scale error from phantom ``sequences`` (each with truth.json).

    Fits ``reported depth = c_run + (1 + e) x true advance`` (:func:`true_advance`) over
    every run, with one intercept per run and one slope. Runs whose true advance spans
    less than 1 mm, or that hold fewer than 3 frames, add nothing. None when no run
    spans ``min_span_mm``. InputError without truth, or for a scale beyond
    :data:`MAX_DEPTH_SCALE_ERROR`.
    """
    xs, ys, spans = [], [], []
    for seq in sequences:
        depths, advance = true_advance(seq)
        span = float(advance.max() - advance.min()) if len(advance) else 0.0
        if len(advance) < 3 or span < 1.0:
            continue
        xs.append(advance - advance.mean())
        ys.append(depths - depths.mean())
        spans.append(span)
    if not spans or max(spans) < min_span_mm:
        return None
    x, y = np.concatenate(xs), np.concatenate(ys)
    sxx = float(x @ x)
    slope = float(x @ y) / sxx
    residuals = [yi - slope * xi for xi, yi in zip(xs, ys, strict=True)]
    r = np.concatenate(residuals)
    var = float(r @ r) / max(len(r) - len(residuals) - 1, 1)
    # neighbouring frames' depth errors may be correlated (a robot's slip is): widen the
    # OLS error by the AR(1) factor of the residuals within each run
    num = sum(float(ri[1:] @ ri[:-1]) for ri in residuals)
    den = float(r @ r)
    rho = min(max(num / den, 0.0), 0.95) if den > 0 else 0.0
    scale = slope - 1.0
    if not abs(scale) <= MAX_DEPTH_SCALE_ERROR:
        raise InputError(
            f"calibration: the robot reports {100.0 * slope:.1f} % of the needle's "
            f"depth, more than {100.0 * MAX_DEPTH_SCALE_ERROR:g} % off: check the robot, or "
            "that the phantom's kinematics are the robot's"
        )
    return DepthScaleFit(
        scale_error=scale,
        sigma=math.sqrt(var / sxx * (1.0 + rho) / (1.0 - rho)),
        residual_mm=math.sqrt(var),
        frames_used=len(r),
        span_mm=max(spans),
    )


def _require_truth(sequence: TrackingSequence) -> None:
    if sequence.truth is None:
        raise InputError(
            f"{sequence.folder}: no truth.json; calibration needs a phantom run with the "
            "true tip of every frame"
        )


def _robust_spread(values: np.ndarray) -> float:
    return float(1.4826 * np.median(np.abs(values - np.median(values))))


def _block_bootstrap_median(
    series: Sequence[np.ndarray], block_frames: int, resamples: int, seed: int
) -> tuple[float, float]:
    """95 % percentile interval of the pooled median under a moving-block bootstrap.

    Blocks are ``block_frames`` consecutive values of one series (a shorter series is
    one block); each resample draws blocks with replacement until it holds as many
    values as the pool.
    """
    blocks = []
    for s in series:
        if len(s) == 0:
            continue
        n = max(len(s) - block_frames + 1, 1)
        blocks.extend(s[i : i + block_frames] for i in range(n))
    total = sum(len(s) for s in series)
    rng = np.random.default_rng(seed)
    sizes = np.array([len(b) for b in blocks])
    medians = np.empty(resamples)
    mean_size = float(sizes.mean())
    draws = math.ceil(total / mean_size) + 1
    for k in range(resamples):
        picked = rng.integers(0, len(blocks), size=draws)
        sample = np.concatenate([blocks[i] for i in picked])[:total]
        while len(sample) < total:  # rare: short blocks drawn
            sample = np.concatenate([sample, blocks[rng.integers(0, len(blocks))]])[:total]
        medians[k] = np.median(sample)
    lo, hi = np.percentile(medians, (2.5, 97.5))
    return float(lo), float(hi)


def calibrate_void_tip_offset(
    sequences: Sequence[TrackingSequence],
    *,
    config: TrackerConfig | None = None,
    min_frames: int = 20,
    verify: bool = True,
    block_frames: int = 20,
    resamples: int = 2000,
    seed: int = 0,
    depth_scale: bool = True,
) -> VoidTipCalibration:
    """Measure the void-tip offset on phantom ``sequences`` (each with truth.json).

    With ``depth_scale`` the robot's depth scale error is measured first
    (:func:`fit_robot_depth_scale`) and set in ``config`` for the tracking below. Each
    sequence is tracked with ``config`` (default tuning, uncalibrated, when None); see
    the module docstring for which frames count and how. The estimate is
    ``config.void_tip_offset_mm`` plus the median along-needle error over every
    qualifying frame of every sequence. Raises :class:`InputError` when a sequence
    has no truth, when fewer than ``min_frames`` frames qualify in all, or when the
    estimate (or the robot's scale) is beyond :data:`MAX_TIP_OFFSET_MM`
    (:data:`MAX_DEPTH_SCALE_ERROR`).
    """
    if not sequences:
        raise InputError("calibration: no sequence given")
    if min_frames < 1:
        raise InputError(f"calibration: min_frames must be >= 1, got {min_frames}")
    config = config or TrackerConfig()
    base = float(config.void_tip_offset_mm)
    for seq in sequences:  # refuse before spending time tracking any of them
        _require_truth(seq)
    scale_fit = fit_robot_depth_scale(sequences) if depth_scale else None
    if scale_fit is not None:
        config = replace(config, robot_depth_scale_error=scale_fit.scale_error)
    series, parts = [], []
    for seq in sequences:
        errors, total = along_tip_errors(seq, track_sequence(seq, config))
        series.append(errors)
        parts.append(
            SequenceCalibration(
                str(seq.folder),
                total,
                len(errors),
                float(np.median(errors)) if len(errors) else None,
            )
        )
    pooled = np.concatenate(series)
    if len(pooled) < min_frames:
        names = ", ".join(str(s.folder) for s in sequences)
        raise InputError(
            f"calibration: only {len(pooled)} frames of {names} have a tip placed by the "
            f"void's end (tracked, tip source image or fused, needle visible); at least "
            f"{min_frames} are needed: use a longer phantom run in which the void's end "
            "is visible"
        )
    median = float(np.median(pooled))
    offset = base + median
    if abs(offset) > MAX_TIP_OFFSET_MM:
        raise InputError(
            f"calibration: the measured offset {offset:+.2f} mm is beyond "
            f"+-{MAX_TIP_OFFSET_MM:g} mm; the phantom runs do not show a usable void end"
        )
    lo, hi = _block_bootstrap_median(series, block_frames, resamples, seed)
    calibration = VoidTipCalibration(
        void_tip_offset_mm=offset,
        spread_mm=_robust_spread(pooled),
        ci95_mm=(base + lo, base + hi),
        frames_used=len(pooled),
        base_offset_mm=base,
        block_frames=block_frames,
        sequences=tuple(parts),
        depth_scale=scale_fit,
    )
    if not verify:
        return calibration
    calibrated = calibration.tracker_config(config)
    residual = np.concatenate(
        [along_tip_errors(seq, track_sequence(seq, calibrated))[0] for seq in sequences]
    )
    return replace(
        calibration,
        residual_bias_mm=float(np.median(residual)) if len(residual) else None,
        residual_frames=len(residual),
    )


def format_calibration(calibration: VoidTipCalibration) -> str:
    """A few human-readable lines."""
    c = calibration
    off = c.void_tip_offset_mm
    where = "past" if off > 0 else "short of"
    total = sum(s.frames_total for s in c.sequences)
    lines = [
        f"void-tip offset: {off:+.3f} mm (the void ends {abs(off):.3f} mm {where} the real tip)",
        f"spread: {c.spread_mm:.3f} mm per frame (1.4826 MAD); 95% interval of the offset "
        f"{c.ci95_mm[0]:+.3f} .. {c.ci95_mm[1]:+.3f} mm (block bootstrap, {c.block_frames} "
        "frames a block)",
        f"frames used: {c.frames_used} of {total} (tracked, tip from the void's end, "
        "needle visible)",
        f"standard error given to the tracker's intervals: {c.offset_sigma_mm:.3f} mm",
    ]
    if c.base_offset_mm:
        lines.append(f"measured on runs with offset {c.base_offset_mm:+.3f} mm")
    if len(c.sequences) > 1:
        for s in c.sequences:
            med = "n/a" if s.median_mm is None else f"{c.base_offset_mm + s.median_mm:+.3f} mm"
            lines.append(f"  {s.sequence}: {s.frames_used} of {s.frames_total} frames, {med}")
    d = c.depth_scale
    if d is not None:
        more = "more" if d.scale_error >= 0 else "less"
        lines.append(
            f"robot depth scale: {100.0 * d.scale_error:+.2f} % +- {100.0 * d.sigma:.2f} % "
            f"(the robot reports {abs(100.0 * d.scale_error):.2f} % {more} depth than the "
            f"needle went; {d.frames_used} frames, depth noise {d.residual_mm:.2f} mm); "
            "taken out before the offset was measured"
        )
    else:
        lines.append(
            "robot depth scale: not measured; the tracker keeps the robot's depth as reported"
        )
    if c.residual_bias_mm is not None:
        lines.append(
            f"tracked with it: along-needle bias {c.residual_bias_mm:+.3f} mm "
            f"({c.residual_frames} frames)"
        )
    return "\n".join(lines)


# ------------------------------------------------------------------ files and values
def check_tip_offset(value: float, source: str) -> float:
    """``value`` as a float if finite and within :data:`MAX_TIP_OFFSET_MM`, else InputError."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{source}: expected a number of millimetres, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{source}: expected a finite number of millimetres, got {value!r}")
    if abs(v) > MAX_TIP_OFFSET_MM:
        raise InputError(
            f"{source}: {v:g} mm is beyond +-{MAX_TIP_OFFSET_MM:g} mm (the void ends a few "
            "mm from the tip at most)"
        )
    return v


def parse_tip_offset(text: str, source: str = "--tip-offset") -> float:
    """A void-tip offset typed by a person (mm), e.g. ``"-0.46"``; InputError otherwise."""
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise InputError(f"{source}: expected a number of millimetres, got {text!r}") from None
    return check_tip_offset(value, source)


def write_calibration(path: str | Path, calibration: VoidTipCalibration) -> Path:
    """Write ``calibration`` as JSON (:data:`CALIBRATION_FORMAT`); returns the path."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a folder; name the calibration JSON file to write")
    path.write_text(json.dumps(calibration.to_dict(), indent=2) + "\n")
    return path


def read_calibration(path: str | Path) -> float:
    """The void-tip offset (mm) stored in a calibration JSON file
    (:func:`read_calibration_file`'s first value)."""
    return read_calibration_file(path)[0]


class StoredCalibration(NamedTuple):
    """What a calibration JSON file gives the tracker (:func:`read_calibration_file`)."""

    void_tip_offset_mm: float
    #: None: a file written before the standard error was stored
    void_tip_offset_sigma_mm: float | None
    #: None: not measured, or a file written before it was
    robot_depth_scale_error: float | None = None

    def tracker_config(self, base: TrackerConfig | None = None) -> TrackerConfig:
        """``base`` (default tuning when None) with every value the file holds."""
        values = {"void_tip_offset_mm": self.void_tip_offset_mm}
        if self.void_tip_offset_sigma_mm is not None:
            values["void_tip_offset_sigma_mm"] = self.void_tip_offset_sigma_mm
        if self.robot_depth_scale_error is not None:
            values["robot_depth_scale_error"] = self.robot_depth_scale_error
        return replace(base or TrackerConfig(), **values)


def check_depth_scale_error(value, source: str) -> float:
    """``value`` as a float if finite and within :data:`MAX_DEPTH_SCALE_ERROR`, else
    InputError naming ``source``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(f"{source}: expected a number (0.02 for 2 %), got {value!r}")
    v = float(value)
    if not math.isfinite(v) or abs(v) > MAX_DEPTH_SCALE_ERROR:
        raise InputError(
            f"{source}: expected a finite scale error within +-{MAX_DEPTH_SCALE_ERROR:g} "
            f"(0.02 for 2 %), got {value!r}"
        )
    return v


def read_calibration_file(path: str | Path) -> StoredCalibration:
    """The void-tip offset (mm), its standard error (mm or None) and the robot's depth
    scale error (or None) stored in a calibration JSON file.

    Needs the ``format`` field :data:`CALIBRATION_FORMAT` and a finite
    ``void_tip_offset_mm`` within :data:`MAX_TIP_OFFSET_MM`; ``void_tip_offset_sigma_mm``
    is optional (None: a file written before it was stored), a finite number from 0
    to :data:`MAX_TIP_OFFSET_MM` when present; ``robot_depth_scale_error`` is optional
    (None or absent: not measured), a finite number within
    :data:`MAX_DEPTH_SCALE_ERROR` when present; InputError naming the file and field
    otherwise.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no such calibration file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read the calibration file ({exc})") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}: not JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise InputError(f"{path}: expected a JSON object")
    if data.get("format") != CALIBRATION_FORMAT:
        raise InputError(
            f"{path}: field 'format' must be {CALIBRATION_FORMAT!r}, got {data.get('format')!r}"
        )
    if "void_tip_offset_mm" not in data:
        raise InputError(f"{path}: missing field 'void_tip_offset_mm'")
    offset = check_tip_offset(data["void_tip_offset_mm"], f"{path}: field 'void_tip_offset_mm'")
    sigma = data.get("void_tip_offset_sigma_mm")
    if sigma is not None:
        field = f"{path}: field 'void_tip_offset_sigma_mm'"
        sigma = check_tip_offset(sigma, field)
        if sigma < 0:
            raise InputError(f"{field}: a standard error cannot be negative, got {sigma:g}")
    scale = data.get("robot_depth_scale_error")
    if scale is not None:
        scale = check_depth_scale_error(scale, f"{path}: field 'robot_depth_scale_error'")
    return StoredCalibration(offset, sigma, scale)
