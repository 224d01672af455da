"""Scoring a tracker against a sequence's truth.json, and the thesis-style figures.

What is measured (:func:`evaluate`):

- tip error: 3D distance (mm) between the reported tip and truth.json's tip, over the
  *visible* frames that carry a tip (``tracked`` and ``predicted`` rows); RMSE, 95th
  percentile and maximum. Visible frames reported ``lost`` are counted apart;
- frames without a visible needle (truth ``visible: false``) reported ``tracked``:
  a tracker must say it did not see the needle, so this count must be 0;
- model-parameter errors of the detection (before the filter) and of the filter's
  estimate, when the results carry models (a :class:`TrackResult` run in process;
  results.csv has no models). truth.json carries only tips and tangents, so the true
  model of a frame is fitted through all truth tips projected into that frame's plane:
  a total-least-squares line (rho, theta) for a sequence whose kinematics have no
  curvature, else a geometric least-squares circle (a, b, r). Errors are in pixels
  (and mm via the pixel spacing) and degrees; theta is compared modulo 180 degrees
  with rho's sign flipped accordingly;
- confident errors: visible frames reported ``tracked`` whose tip is more than
  :data:`CONFIDENT_ERROR_MM` from the truth, their count and the longest run of
  consecutive ones (a run is broken by any other frame); the dangerous failure, since
  a user trusts a ``tracked`` tip;
- the robot alone: the tip error of the kinematics at the robot's reported depth
  (:func:`~navapp.tracking.prior.needle_points_lps`) over the same frames, the baseline
  the images must improve on;
- the reported uncertainty (TrackResults only): the fractions of the visible frames
  with a tip whose error along, and across, the needle lies within the tracker's
  95 % interval (:data:`Z_95` times ``tip_sigma_along_mm`` / ``tip_sigma_lateral_mm``;
  0.95 for an honest uncertainty), and how many confident errors came with a 95 %
  interval along the needle of at least :data:`CONFIDENT_ERROR_MM` (the tracker
  warned that its tip might be that far off);
- counts per status and the median time per frame.

:func:`write_plots` draws the thesis' figures with matplotlib's Agg backend:
parameter error against frame, detection against filter (Figures 3.9, 3.10, 3.16-3.18),
tip error scatter (Figures 3.11, 3.15) and time against insertion depth (3.12, 3.19).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from navapp.errors import InputError
from navapp.geometry import PlaneGeometry
from navapp.sequence import ResultRow, TrackingSequence, read_frame_geometry
from navapp.tracking.prior import needle_points_lps
from navapp.tracking.result import Z_95, NeedleModel, TrackResult

__all__ = [
    "CONFIDENT_ERROR_MM",
    "Z_95",
    "EvaluationReport",
    "FrameEvaluation",
    "ParameterSummary",
    "evaluate",
    "fit_circle",
    "fit_line",
    "format_report",
    "frame_geometries",
    "model_error",
    "run_tracker",
    "true_models",
    "write_overlays",
    "write_plots",
]

LINE_PARAMS = ("rho_px", "theta_deg")
ARC_PARAMS = ("a_px", "b_px", "r_px")

#: A visible frame reported ``tracked`` with a tip further than this (mm) from the truth
#: is a confident error: the tracker vouches for a tip that is wrong by more than a
#: typical biopsy target's radius.
CONFIDENT_ERROR_MM = 2.0


# ------------------------------------------------------------------ model fits
def fit_line(points) -> NeedleModel:
    """Total-least-squares line through (N, 2) (column, row) points, N >= 2.

    Returns (rho, theta) with theta in [0, 180) degrees, ``col cos + row sin = rho``.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] < 2 or p.shape[1] != 2:
        raise ValueError(f"fit_line needs (N>=2, 2) points, got {p.shape}")
    m = p.mean(axis=0)
    _, _, vt = np.linalg.svd(p - m)
    normal = vt[1]
    theta = math.degrees(math.atan2(normal[1], normal[0]))
    rho = float(m @ normal)
    if theta < 0:
        theta += 180.0
        rho = -rho
    if theta >= 180.0:
        theta -= 180.0
        rho = -rho
    return NeedleModel("line", (rho, theta))


def fit_circle(points, iterations: int = 20) -> NeedleModel:
    """Geometric least-squares circle through (N, 2) points, N >= 3 (Kasa start, Gauss-Newton)."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] < 3 or p.shape[1] != 2:
        raise ValueError(f"fit_circle needs (N>=3, 2) points, got {p.shape}")
    m = p.mean(axis=0)
    q = p - m  # centred for conditioning
    a_mat = np.column_stack([q[:, 0], q[:, 1], np.ones(len(q))])
    rhs = (q**2).sum(axis=1)
    sol, *_ = np.linalg.lstsq(a_mat, rhs, rcond=None)
    c = sol[:2] / 2.0
    r = math.sqrt(max(sol[2] + c @ c, 1e-12))
    for _ in range(iterations):
        d = q - c
        dist = np.hypot(d[:, 0], d[:, 1])
        dist = np.where(dist < 1e-12, 1e-12, dist)
        res = dist - r
        jac = np.column_stack([-d[:, 0] / dist, -d[:, 1] / dist, -np.ones(len(q))])
        step, *_ = np.linalg.lstsq(jac, -res, rcond=None)
        c = c + step[:2]
        r = r + step[2]
        if np.abs(step).max() < 1e-10:
            break
    return NeedleModel("arc", (c[0] + m[0], c[1] + m[1], abs(r)))


def model_error(estimate: NeedleModel, truth: NeedleModel) -> tuple[float, ...]:
    """Estimate minus truth, per parameter (px, px, px or px, degrees).

    Lines are compared modulo 180 degrees of theta ((rho, theta) == (-rho, theta + 180)).
    """
    if estimate.kind != truth.kind:
        raise ValueError(f"cannot compare a {estimate.kind} with a {truth.kind}")
    if estimate.kind == "arc":
        return tuple(e - t for e, t in zip(estimate.params, truth.params, strict=True))
    rho_e, theta_e = estimate.params
    rho_t, theta_t = truth.params
    k = round((theta_e - theta_t) / 180.0)
    theta_e -= 180.0 * k
    if k % 2:
        rho_e = -rho_e
    return (rho_e - rho_t, theta_e - theta_t)


# ------------------------------------------------------------------ geometry
def _header_geometry(path: Path) -> PlaneGeometry:
    # the sequence reader's own: classic tags or Enhanced MR functional groups, checked
    return read_frame_geometry(path)


def frame_geometries(sequence: TrackingSequence) -> dict[int, PlaneGeometry]:
    """Each frame's plane geometry from its DICOM header (pixels are not read)."""
    return {inst: _header_geometry(path) for inst, path in sequence.frame_files}


def true_models(
    sequence: TrackingSequence,
    plane_tolerance_mm: float = 1.0,
    geometries: dict[int, PlaneGeometry] | None = None,
) -> dict[int, NeedleModel | None]:
    """The true needle model per frame instance, fitted through the truth tips in its plane.

    None where fewer than 2 (line) or 3 (arc) distinct truth tips lie within
    ``plane_tolerance_mm`` of the frame's plane.
    """
    if sequence.truth is None:
        raise InputError(f"{sequence.folder}: no truth.json")
    tips = np.array([tf.tip for tf in sequence.truth.frames], dtype=np.float64)
    curved = sequence.kinematics.curvature is not None
    cache: dict[tuple, NeedleModel | None] = {}
    out: dict[int, NeedleModel | None] = {}
    geometries = geometries or frame_geometries(sequence)
    for inst, _ in sequence.frame_files:
        g = geometries[inst]
        key = (
            tuple(np.round(g.origin, 6)),
            tuple(np.round(g.image_orientation, 8)),
            g.pixel_spacing,
        )
        if key not in cache:
            px, off = g.patient_to_pixel(tips)
            px = px[np.abs(off) <= plane_tolerance_mm]
            spread = float(np.ptp(px, axis=0).max()) if len(px) else 0.0
            model = None
            if spread > 1.0:
                if curved and len(px) >= 3:
                    model = fit_circle(px)
                elif not curved and len(px) >= 2:
                    model = fit_line(px)
            cache[key] = model
        out[inst] = cache[key]
    return out


# ------------------------------------------------------------------ evaluation
@dataclass(frozen=True)
class FrameEvaluation:
    """One frame's score.

    ``tip_error_mm`` None when the row has no tip or the frame has no truth;
    ``tip_error_px`` (d_column, d_row) in the frame's pixels; model errors are
    per parameter (see :data:`LINE_PARAMS` / :data:`ARC_PARAMS`), None when unknown.
    """

    instance: int
    visible: bool
    status: str
    depth_mm: float
    time_ms: float
    tip_error_mm: float | None
    tip_error_px: tuple[float, float] | None
    detection_error: tuple[float, ...] | None
    filter_error: tuple[float, ...] | None
    detection_tip_error_px: tuple[float, float] | None = None
    tip_along_mm: float | None = None  # signed, along the true tangent (> 0: past the tip)
    robot_tip_error_mm: float | None = None  # the kinematics alone at the robot's depth
    # the tracker's reported 1-sigma uncertainty of the tip (TrackResult; None from a CSV)
    tip_sigma_along_mm: float | None = None
    tip_sigma_lateral_mm: float | None = None


@dataclass(frozen=True)
class ParameterSummary:
    """RMS error of one model parameter over the frames that have it (px or degrees)."""

    name: str
    detection_rms: float | None
    detection_frames: int
    filter_rms: float | None
    filter_frames: int
    unit_mm: float | None  # mm per unit (pixel spacing) for pixel parameters, None for angles

    def to_dict(self) -> dict:
        d = {
            "name": self.name,
            "detection_rms": self.detection_rms,
            "detection_frames": self.detection_frames,
            "filter_rms": self.filter_rms,
            "filter_frames": self.filter_frames,
        }
        if self.unit_mm is not None:
            d["detection_rms_mm"] = (
                None if self.detection_rms is None else self.detection_rms * self.unit_mm
            )
            d["filter_rms_mm"] = None if self.filter_rms is None else self.filter_rms * self.unit_mm
        return d


@dataclass(frozen=True)
class EvaluationReport:
    """A tracker's score on one sequence (see the module docstring for definitions)."""

    sequence: str
    model_kind: str
    pixel_spacing_mm: float
    frames: tuple[FrameEvaluation, ...]
    tip_rmse_mm: float | None
    tip_p95_mm: float | None
    tip_max_mm: float | None
    tip_frames: int
    tip_along_mean_mm: float | None
    tip_along_rmse_mm: float | None
    tip_lateral_rmse_mm: float | None
    status_counts: dict[str, int]
    visible_frames: int
    invisible_frames: int
    invisible_tracked: int
    visible_lost: int
    median_time_ms: float | None
    parameters: tuple[ParameterSummary, ...]
    robot_tip_rmse_mm: float | None = None
    confident_error_frames: int = 0
    confident_error_longest: int = 0
    confident_error_mm: float = CONFIDENT_ERROR_MM
    along_coverage_95: float | None = None
    lateral_coverage_95: float | None = None
    confident_error_flagged: int = 0

    def to_dict(self) -> dict:
        return {
            "sequence": self.sequence,
            "model": self.model_kind,
            "pixel_spacing_mm": self.pixel_spacing_mm,
            "tip_rmse_mm": self.tip_rmse_mm,
            "tip_p95_mm": self.tip_p95_mm,
            "tip_max_mm": self.tip_max_mm,
            "tip_frames": self.tip_frames,
            "tip_along_mean_mm": self.tip_along_mean_mm,
            "tip_along_rmse_mm": self.tip_along_rmse_mm,
            "tip_lateral_rmse_mm": self.tip_lateral_rmse_mm,
            "status_counts": dict(self.status_counts),
            "visible_frames": self.visible_frames,
            "invisible_frames": self.invisible_frames,
            "invisible_tracked": self.invisible_tracked,
            "visible_lost": self.visible_lost,
            "median_time_ms": self.median_time_ms,
            "robot_tip_rmse_mm": self.robot_tip_rmse_mm,
            "confident_error_mm": self.confident_error_mm,
            "confident_error_frames": self.confident_error_frames,
            "confident_error_longest": self.confident_error_longest,
            "confident_error_flagged": self.confident_error_flagged,
            "along_coverage_95": self.along_coverage_95,
            "lateral_coverage_95": self.lateral_coverage_95,
            "parameters": [p.to_dict() for p in self.parameters],
            "frames": [
                {
                    "instance": f.instance,
                    "visible": f.visible,
                    "status": f.status,
                    "depth_mm": f.depth_mm,
                    "time_ms": f.time_ms,
                    "tip_error_mm": f.tip_error_mm,
                    "tip_along_mm": f.tip_along_mm,
                    "robot_tip_error_mm": f.robot_tip_error_mm,
                    "tip_sigma_along_mm": f.tip_sigma_along_mm,
                    "tip_sigma_lateral_mm": f.tip_sigma_lateral_mm,
                    "tip_error_px": None if f.tip_error_px is None else list(f.tip_error_px),
                    "detection_error": (
                        None if f.detection_error is None else list(f.detection_error)
                    ),
                    "filter_error": None if f.filter_error is None else list(f.filter_error),
                    "detection_tip_error_px": (
                        None if f.detection_tip_error_px is None else list(f.detection_tip_error_px)
                    ),
                }
                for f in self.frames
            ],
        }


def _rms(values: list[float]) -> float | None:
    return float(np.sqrt(np.mean(np.square(values)))) if values else None


def evaluate(
    sequence: TrackingSequence,
    results: Sequence[TrackResult] | Sequence[ResultRow],
    *,
    skip_missing: bool = False,
) -> EvaluationReport:
    """Score ``results`` (TrackResults or results.csv rows) against the sequence's truth.

    Rows are matched to frames by instance; a frame without a row counts as ``lost``,
    or is left out of every count with ``skip_missing`` (a peer run on every n-th frame).
    Raises :class:`InputError` when the sequence has no truth or a row names an
    instance the sequence does not have.
    """
    if sequence.truth is None:
        raise InputError(f"{sequence.folder}: no truth.json, nothing to evaluate against")
    truth = sequence.truth.by_instance()
    files = dict(sequence.frame_files)
    by_instance: dict[int, TrackResult | ResultRow] = {}
    for r in results:
        if r.instance not in files:
            raise InputError(f"results: instance {r.instance} is not a frame of {sequence.folder}")
        by_instance[r.instance] = r
    curved = sequence.kinematics.curvature is not None
    kind = "arc" if curved else "line"
    names = ARC_PARAMS if curved else LINE_PARAMS
    have_models = any(isinstance(r, TrackResult) for r in by_instance.values())
    geometries = frame_geometries(sequence)
    models = true_models(sequence, geometries=geometries) if have_models else {}
    spacing = None

    evaluations = []
    for inst, _ in sequence.frame_files:
        r = by_instance.get(inst)
        if r is None and skip_missing:
            continue
        g = geometries[inst]
        tf = truth.get(inst)
        status = "lost" if r is None else str(getattr(r.status, "value", r.status))
        time_ms = float(r.time_ms) if r is not None else float("nan")
        depth = sequence.kinematics.depth_at(inst)
        tip_lps = None if r is None else getattr(r, "tip_lps", None)
        tip_err = tip_px = det_tip_px = tip_along = robot_err = None
        det_tip = getattr(r, "detection_tip_pixel", None) if r is not None else None
        if tf is not None and det_tip is not None:
            true_px = g.patient_to_pixel(tf.tip)[0][0]
            det_tip_px = (float(det_tip[0] - true_px[0]), float(det_tip[1] - true_px[1]))
        if tf is not None and tip_lps is not None:
            delta = np.asarray(tip_lps, dtype=np.float64) - tf.tip
            tip_err = float(np.linalg.norm(delta))
            tip_along = float(delta @ tf.direction)
            robot_tip = needle_points_lps(sequence.kinematics, [depth])[0]
            robot_err = float(np.linalg.norm(robot_tip - tf.tip))
            tip_pixel = getattr(r, "tip_pixel", None)
            if tip_pixel is not None:
                if spacing is None:
                    spacing = float(np.mean(g.pixel_spacing))
                true_px = g.patient_to_pixel(tf.tip)[0][0]
                tip_px = (
                    float(tip_pixel[0] - true_px[0]),
                    float(tip_pixel[1] - true_px[1]),
                )
        det_err = filt_err = None
        true_model = models.get(inst)
        if isinstance(r, TrackResult) and true_model is not None:
            if r.detection is not None and r.detection.kind == kind:
                det_err = model_error(r.detection, true_model)
            if r.model is not None and r.model.kind == kind:
                filt_err = model_error(r.model, true_model)
        evaluations.append(
            FrameEvaluation(
                inst,
                bool(tf.visible) if tf is not None else True,
                status,
                float(depth),
                time_ms,
                tip_err,
                tip_px,
                det_err,
                filt_err,
                det_tip_px,
                tip_along,
                robot_err,
                getattr(r, "tip_sigma_along_mm", None) if tip_err is not None else None,
                getattr(r, "tip_sigma_lateral_mm", None) if tip_err is not None else None,
            )
        )
    if spacing is None:
        spacing = float(np.mean(geometries[sequence.frame_files[0][0]].pixel_spacing))

    visible_errors = [
        f.tip_error_mm for f in evaluations if f.visible and f.tip_error_mm is not None
    ]
    errors = np.asarray(visible_errors, dtype=np.float64)
    along = np.asarray(
        [f.tip_along_mm for f in evaluations if f.visible and f.tip_along_mm is not None]
    )
    lateral_sq = np.asarray(
        [
            max(f.tip_error_mm**2 - f.tip_along_mm**2, 0.0)
            for f in evaluations
            if f.visible and f.tip_along_mm is not None
        ]
    )
    robot_errors = [
        f.robot_tip_error_mm for f in evaluations if f.visible and f.robot_tip_error_mm is not None
    ]
    confident = [
        f.visible
        and f.status == "tracked"
        and f.tip_error_mm is not None
        and f.tip_error_mm > CONFIDENT_ERROR_MM
        for f in evaluations
    ]
    flagged = sum(
        wrong
        and f.tip_sigma_along_mm is not None
        and Z_95 * f.tip_sigma_along_mm >= CONFIDENT_ERROR_MM
        for wrong, f in zip(confident, evaluations, strict=True)
    )
    along_coverage, lateral_coverage = _coverage_95(evaluations)
    longest = run = 0
    for wrong in confident:
        run = run + 1 if wrong else 0
        longest = max(longest, run)
    counts = {s: 0 for s in ("tracked", "predicted", "lost")}
    for f in evaluations:
        counts[f.status] = counts.get(f.status, 0) + 1
    times = [f.time_ms for f in evaluations if math.isfinite(f.time_ms)]
    params = []
    for i, name in enumerate(names):
        det = [f.detection_error[i] for f in evaluations if f.detection_error is not None]
        filt = [f.filter_error[i] for f in evaluations if f.filter_error is not None]
        params.append(
            ParameterSummary(
                name,
                _rms(det),
                len(det),
                _rms(filt),
                len(filt),
                None if name == "theta_deg" else spacing,
            )
        )
    return EvaluationReport(
        sequence=str(sequence.folder),
        model_kind=kind,
        pixel_spacing_mm=spacing,
        frames=tuple(evaluations),
        tip_rmse_mm=_rms(list(errors)),
        tip_p95_mm=float(np.percentile(errors, 95)) if errors.size else None,
        tip_max_mm=float(errors.max()) if errors.size else None,
        tip_frames=int(errors.size),
        tip_along_mean_mm=float(along.mean()) if along.size else None,
        tip_along_rmse_mm=_rms(list(along)),
        tip_lateral_rmse_mm=float(np.sqrt(lateral_sq.mean())) if lateral_sq.size else None,
        status_counts=counts,
        visible_frames=sum(f.visible for f in evaluations),
        invisible_frames=sum(not f.visible for f in evaluations),
        invisible_tracked=sum((not f.visible) and f.status == "tracked" for f in evaluations),
        visible_lost=sum(f.visible and f.status == "lost" for f in evaluations),
        median_time_ms=float(np.median(times)) if times else None,
        parameters=tuple(params),
        robot_tip_rmse_mm=_rms(robot_errors),
        confident_error_frames=sum(confident),
        confident_error_longest=longest,
        along_coverage_95=along_coverage,
        lateral_coverage_95=lateral_coverage,
        confident_error_flagged=flagged,
    )


def _coverage_95(evaluations) -> tuple[float | None, float | None]:
    """Fractions of the visible frames with a tip and a reported uncertainty whose
    error along, and across, the needle lies within the reported 95 % interval
    (``Z_95`` sigmas); (None, None) without such frames (results.csv rows)."""
    scored = [
        f
        for f in evaluations
        if f.visible and f.tip_along_mm is not None and f.tip_sigma_along_mm is not None
    ]
    if not scored:
        return None, None
    along = np.mean([abs(f.tip_along_mm) <= Z_95 * f.tip_sigma_along_mm for f in scored])
    across = np.mean(
        [
            math.sqrt(max(f.tip_error_mm**2 - f.tip_along_mm**2, 0.0))
            <= Z_95 * f.tip_sigma_lateral_mm
            for f in scored
        ]
    )
    return float(along), float(across)


def run_tracker(sequence: TrackingSequence, config=None) -> list[TrackResult]:
    """Run navapp's tracker (``config``: a ``TrackerConfig``, default tuning when None)
    over every frame of ``sequence``."""
    try:
        from navapp.tracking.tracker import track_sequence
    except ImportError as exc:
        raise InputError(
            f"the tracker (navapp.tracking.tracker) is not available ({exc}); "
            "pass --results results.csv"
        ) from None
    return list(track_sequence(sequence, config))


def _num(v: float | None, fmt: str = ".3f") -> str:
    return "n/a" if v is None else format(v, fmt)


def _percent(v: float | None) -> str:
    return "n/a" if v is None else f"{100.0 * v:.1f} %"


def format_report(report: EvaluationReport) -> str:
    """The report as a few human-readable lines."""
    c = report.status_counts
    lines = [
        f"sequence: {report.sequence} ({report.model_kind} model, "
        f"{len(report.frames)} frames, {report.visible_frames} with a visible needle)",
        f"tip error over {report.tip_frames} visible frames with a tip: "
        f"RMSE {_num(report.tip_rmse_mm)} mm, p95 {_num(report.tip_p95_mm)} mm, "
        f"max {_num(report.tip_max_mm)} mm",
        f"  along the needle: mean {_num(report.tip_along_mean_mm)} mm (> 0 past the tip), "
        f"RMS {_num(report.tip_along_rmse_mm)} mm; across: RMS {_num(report.tip_lateral_rmse_mm)} mm",
        f"  the robot alone (kinematics at its reported depth), same frames: "
        f"RMSE {_num(report.robot_tip_rmse_mm)} mm",
        f"status: tracked {c.get('tracked', 0)}, predicted {c.get('predicted', 0)}, "
        f"lost {c.get('lost', 0)}; visible frames lost {report.visible_lost}",
        f"frames reported tracked more than {report.confident_error_mm:g} mm off: "
        f"{report.confident_error_frames} (longest run {report.confident_error_longest})",
        f"reported tip uncertainty: the 95 % interval held the error along the needle in "
        f"{_percent(report.along_coverage_95)} of the frames, across in "
        f"{_percent(report.lateral_coverage_95)}; of the frames tracked more than "
        f"{report.confident_error_mm:g} mm off, {report.confident_error_flagged} had a "
        f"95 % interval along the needle of at least {report.confident_error_mm:g} mm",
        f"frames without a visible needle reported tracked: {report.invisible_tracked} "
        f"of {report.invisible_frames}",
        f"median time per frame: {_num(report.median_time_ms)} ms",
    ]
    for p in report.parameters:
        if p.detection_frames == 0 and p.filter_frames == 0:
            continue
        unit = "deg" if p.unit_mm is None else "px"
        extra = ""
        if p.unit_mm is not None:
            extra = (
                f" (detection {_num(None if p.detection_rms is None else p.detection_rms * p.unit_mm)}"
                f" mm, filter {_num(None if p.filter_rms is None else p.filter_rms * p.unit_mm)} mm)"
            )
        lines.append(
            f"{p.name} RMS error: detection {_num(p.detection_rms)} {unit} "
            f"over {p.detection_frames} frames, filter {_num(p.filter_rms)} {unit} "
            f"over {p.filter_frames} frames{extra}"
        )
    if all(p.detection_frames == 0 and p.filter_frames == 0 for p in report.parameters):
        lines.append("model parameters: not in the results (results.csv carries tips only)")
    return "\n".join(lines)


# ------------------------------------------------------------------ figures
def write_plots(report: EvaluationReport, folder: str | Path) -> list[Path]:
    """Write the thesis-style PNG figures into ``folder``; returns the paths written."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    frames = report.frames
    idx = np.array([f.instance for f in frames])
    names = ARC_PARAMS if report.model_kind == "arc" else LINE_PARAMS
    labels = {
        "rho_px": "rho",
        "theta_deg": "theta",
        "a_px": "centre column a",
        "b_px": "centre row b",
        "r_px": "radius r",
    }

    def save(fig, name):
        path = folder / name
        FigureCanvasAgg(fig).print_png(str(path))
        written.append(path)

    for i, name in enumerate(names):
        det = [(f.instance, f.detection_error[i]) for f in frames if f.detection_error]
        filt = [(f.instance, f.filter_error[i]) for f in frames if f.filter_error]
        if not det and not filt:
            continue
        fig = Figure(figsize=(7, 4))
        ax = fig.add_subplot()
        if det:
            d = np.array(det)
            ax.plot(d[:, 0], d[:, 1], "r+", ms=4, label="needle detection")
        if filt:
            q = np.array(filt)
            ax.plot(q[:, 0], q[:, 1], "b-", lw=1.2, label="Kalman filter estimate")
        ax.axhline(0.0, color="0.5", lw=0.6)
        # a robust vertical range: a few wild detections must not flatten the rest
        values = np.array([v for _, v in det + filt], dtype=np.float64)
        values = values[np.isfinite(values)]
        if values.size:
            lo, hi = np.percentile(values, (3.0, 97.0))
            span = max(hi - lo, 1e-3)
            y0, y1 = min(lo - 0.5 * span, 0.0), max(hi + 0.5 * span, 0.0)
            outside = int(np.sum((values < y0) | (values > y1)))
            ax.set_ylim(y0, y1)
            if outside:
                ax.text(
                    0.01,
                    0.02,
                    f"{outside} values outside the plotted range",
                    transform=ax.transAxes,
                    fontsize=8,
                    color="0.3",
                )
        unit = "degrees" if name == "theta_deg" else "pixels"
        ax.set_xlabel("frame (instance)")
        ax.set_ylabel(f"error in {labels[name]} [{unit}]")
        ax.set_title(
            f"{labels[name]}: detection and filter minus truth"
            + ("" if name == "theta_deg" else f" (pixel {report.pixel_spacing_mm:g} mm)")
        )
        ax.legend(loc="best", fontsize=8)
        fig.tight_layout()
        save(fig, f"error_{name}.png")

    tips = [f for f in frames if f.tip_error_px is not None and f.visible]
    det_tips = [f.detection_tip_error_px for f in frames if f.detection_tip_error_px and f.visible]
    fig = Figure(figsize=(5.5, 5.5))
    ax = fig.add_subplot()
    if det_tips:
        pts = np.array(det_tips)
        ax.plot(
            pts[:, 0],
            pts[:, 1],
            "o",
            mfc="none",
            mec="tab:blue",
            ms=5,
            label=f"needle detection ({len(pts)})",
        )
    for status, style in (("tracked", "r+"), ("predicted", "m.")):
        pts = np.array([f.tip_error_px for f in tips if f.status == status])
        if pts.size:
            ax.plot(pts[:, 0], pts[:, 1], style, ms=6, label=f"filter, {status} ({len(pts)})")
    lim = max(
        [2.0]
        + [abs(v) for f in tips for v in f.tip_error_px if math.isfinite(v)]
        + [abs(v) for t in det_tips for v in t if math.isfinite(v)]
    )
    lim = min(lim * 1.1, 60.0)
    ax.set_xlim(-lim, lim)
    ax.set_ylim(-lim, lim)
    ax.set_aspect("equal")
    ax.axhline(0, color="0.6", lw=0.5)
    ax.axvline(0, color="0.6", lw=0.5)
    ax.set_xlabel("error in column (x) [pixels]")
    ax.set_ylabel("error in row (y) [pixels]")
    ax.set_title(
        f"tip error, RMSE {_num(report.tip_rmse_mm)} mm (pixel {report.pixel_spacing_mm:g} mm)"
    )
    if tips or det_tips:
        ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    save(fig, "tip_error_scatter.png")

    fig = Figure(figsize=(7, 4))
    ax = fig.add_subplot()
    err = np.array([np.nan if f.tip_error_mm is None else f.tip_error_mm for f in frames])
    vis = np.array([f.visible for f in frames])
    ax.plot(idx, err, "k-", lw=1.0, label="tip error")
    if (~vis).any():
        ax.plot(idx[~vis], np.zeros((~vis).sum()), "mx", ms=5, label="needle not visible")
    ax.set_xlabel("frame (instance)")
    ax.set_ylabel("tip error [mm]")
    ax.set_title("tip error against frame")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    save(fig, "tip_error_frames.png")

    # the signed error along the needle inside the tracker's 95 % interval (TrackResults)
    with_sigma = [
        f for f in frames if f.tip_along_mm is not None and f.tip_sigma_along_mm is not None
    ]
    if with_sigma:
        fig = Figure(figsize=(7, 4))
        ax = fig.add_subplot()
        inst = np.array([f.instance for f in with_sigma])
        along = np.array([f.tip_along_mm for f in with_sigma])
        half = Z_95 * np.array([f.tip_sigma_along_mm for f in with_sigma])
        ax.fill_between(inst, -half, half, color="c", alpha=0.35, lw=0, label="95 % interval")
        ax.plot(inst, along, "k-", lw=1.0, label="error along the needle")
        outside = np.abs(along) > half
        if outside.any():
            ax.plot(inst[outside], along[outside], "r.", ms=4, label="outside the interval")
        ax.axhline(0.0, color="0.5", lw=0.5)
        held = _percent(report.along_coverage_95)
        ax.set_xlabel("frame (instance)")
        ax.set_ylabel("tip error along the needle [mm] (> 0 past the tip)")
        ax.set_title(f"tip along the needle and its reported 95 % interval (held {held})")
        ax.legend(loc="best", fontsize=8)
        fig.tight_layout()
        save(fig, "tip_along_interval.png")

    fig = Figure(figsize=(7, 4))
    ax = fig.add_subplot()
    depth_px = np.array([f.depth_mm for f in frames]) / report.pixel_spacing_mm
    t = np.array([f.time_ms for f in frames])
    ax.plot(depth_px, t, "b.", ms=3)
    ax.set_xlabel(f"insertion depth [pixels of {report.pixel_spacing_mm:g} mm]")
    ax.set_ylabel("time per frame [ms]")
    ax.set_title(f"tracking time against insertion depth (median {_num(report.median_time_ms)} ms)")
    ax.set_ylim(bottom=0)
    fig.tight_layout()
    save(fig, "time_vs_depth.png")
    return written


def _model_curve(model: NeedleModel, start: np.ndarray, end: np.ndarray, n: int = 200):
    """(n, 2) pixel points of ``model`` between the points nearest ``start`` and ``end``."""
    if model.kind == "line":
        rho, theta = model.params
        t = math.radians(theta)
        normal = np.array([math.cos(t), math.sin(t)])
        u = np.array([-normal[1], normal[0]])
        foot = rho * normal
        s0, s1 = float((start - foot) @ u), float((end - foot) @ u)
        s = np.linspace(s0, s1, n)
        return foot + s[:, None] * u
    a, b, r = model.params
    c = np.array([a, b])
    p0, p1 = start - c, end - c
    f0 = math.atan2(p0[1], p0[0])
    f1 = f0 + float(np.angle(np.exp(1j * (math.atan2(p1[1], p1[0]) - f0))))
    f = np.linspace(f0, f1, n)
    return np.column_stack([a + r * np.cos(f), b + r * np.sin(f)])


def write_overlays(
    sequence: TrackingSequence,
    results: Sequence[TrackResult],
    folder: str | Path,
    instances: Sequence[int] | None = None,
) -> list[Path]:
    """Thesis Figure 3.8/3.14-style pictures: a frame with the filter's prediction (green),
    the detection (blue), the corrected estimate (red) and the true tip (white cross).

    ``instances`` defaults to a frame a third of the way in and the last visible frame.
    Frames without a model are skipped.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    if sequence.truth is None:
        raise InputError(f"{sequence.folder}: no truth.json")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    by_instance = {r.instance: r for r in results if isinstance(r, TrackResult)}
    truth = sequence.truth.by_instance()
    if instances is None:
        visible = [i for i in sequence.instances if i in truth and truth[i].visible]
        instances = sorted({visible[len(visible) // 3], visible[-1]}) if visible else []
    files = dict(sequence.frame_files)
    written = []
    from navapp.sequence import read_dicom_frame

    for inst in instances:
        r = by_instance.get(inst)
        if r is None or inst not in files or inst not in truth:
            continue
        frame = read_dicom_frame(files[inst])
        g = frame.geometry
        entry = g.patient_to_pixel(sequence.kinematics.entry_point)[0][0]
        tip = g.patient_to_pixel(truth[inst].tip)[0][0]
        end = entry + 1.08 * (tip - entry)
        fig = Figure(figsize=(7, 7))
        ax = fig.add_subplot()
        lo, hi = np.percentile(frame.pixels, (0.5, 99.5))
        ax.imshow(frame.pixels, cmap="gray", vmin=lo, vmax=hi, interpolation="nearest")
        for model, colour, label in (
            (r.prediction, "lime", "prediction (prior)"),
            (r.detection, "deepskyblue", "detection"),
            (r.model, "red", "filter estimate"),
        ):
            if model is not None:
                pts = _model_curve(model, entry, end)
                ax.plot(pts[:, 0], pts[:, 1], "-", color=colour, lw=1.0, label=label)
        ax.plot(*tip, "x", color="white", ms=9, mew=1.5, label="true tip")
        if r.tip_pixel is not None:
            ax.plot(
                *r.tip_pixel, "+", color="red", ms=11, mew=1.5, label=f"reported tip ({r.status})"
            )
        margin = 40
        xs = [entry[0], tip[0]]
        ys = [entry[1], tip[1]]
        ax.set_xlim(max(min(xs) - margin, -0.5), min(max(xs) + margin, g.columns - 0.5))
        ax.set_ylim(min(max(ys) + margin, g.rows - 0.5), max(min(ys) - margin, -0.5))
        ax.set_title(f"frame {inst}: depth {r.insertion_depth_mm:.1f} mm")
        ax.legend(loc="lower left", fontsize=8, framealpha=0.7)
        fig.tight_layout()
        path = folder / f"overlay_{inst:04d}.png"
        FigureCanvasAgg(fig).print_png(str(path))
        written.append(path)
    return written
