"""``NeedleTracker``: the closed loop of thesis Figure 3.1 for one insertion.

Per frame (:meth:`NeedleTracker.step`):

1. prior: the robot's kinematics projected into the frame's plane
   (:mod:`navapp.tracking.prior`); the filter's state lives in that plane's
   reference frame (:mod:`navapp.tracking.curve`): ``x = (e, phi, kappa, b)`` with
   ``b`` (mm) the difference between the image's and the robot's tip arc length.
   The first frame starts from the kinematics with their uncertainty
   (thesis section 3.2); a change of plane re-expresses the state through 3D;
2. predict (random walk, ``P += Q``);
3. ROI: a band around the predicted path up to the robot's depth plus a margin,
   ``3 sigma`` of the predicted path wide (growing with depth), *straightened*
   (:mod:`navapp.tracking.roi`): only pixels near the path are read;
4. segmentation: two-sided valley darkness across the band, level from the band's
   surroundings (:mod:`navapp.tracking.segmentation`);
5. bounded Hough on the band's segmented pixels (lines: ``(rho, theta)``; arcs:
   ``(e, phi, kappa)``), a weighted least-squares refit, then a refit on the void's
   edge midpoints row by row (unbiased when the tissue differs on the two sides;
   straight needles skip the rows whose void is wider or narrower than the rows'
   median, a dark structure merged into one edge shifts their midpoint, then refit
   once without the rows far from the line);
6. quality: the refit's response must stand out from parallel lines 3-6 mm beside
   it (a local null distribution) over enough of the expected length, otherwise
   there is no detection (all-black, all-white, needle-free frames);
7. Mahalanobis gate, Kalman update of the shape; consistent rejections restart it;
8. tip: the void's end along the model (a step in the intensity, nearest the
   expected tip; until the first image end is confirmed, the far edge of what
   darkened since an earlier frame as the needle advanced, or the step when that
   finds nothing, as on the thesis' blurred images), confirmed over several
   frames and advancing with the insertion, gated against the filter's ``b`` and
   fused with the robot's depth (:mod:`navapp.tracking.tip`); after the confirmation
   an end that stops advancing while the robot advances (the tip in a gap of the
   artifact, a structure that stands still) is not used, and one far from the
   expectation yields to the moving end when the motion shows another, or is not
   used when no moving end can check it. Optionally (``entry_start``), before the
   confirmation, where the void starts near the entry point (when the entry is in
   the frame with signal before it) corrects the depth offset by the robot's entry
   error along the needle. Until the confirmation, moving ends that agree already
   pull the reported tip (tentatively: the filter waits for the confirmation), and
   so do static steps far above the profile's noise when every recent end agrees
   with them; a frame without a detection reports that tentative tip too. The
   tip is reported in the image plane.

The tuning, with the measurements behind each default, is :class:`TrackerConfig` in
:mod:`navapp.tracking.config` (re-exported here). No global state: every tracker owns
its filter; nothing here imports Qt or VTK.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, replace
from typing import NamedTuple

import cv2
import numpy as np

from navapp.geometry import PlaneGeometry, normalize
from navapp.sequence import Frame, Kinematics, TrackingSequence
from navapp.tracking.config import TrackerConfig
from navapp.tracking.curve import ArcShape
from navapp.tracking.frozen import build_frozen
from navapp.tracking.hough import (
    fit_arc,
    hough_lines_bounded,
    hough_tangent_arcs,
    residual_correlation_inflation,
)
from navapp.tracking.kalman import CHI2_999, KalmanFilter
from navapp.tracking.prior import PlanePrior, project_kinematics
from navapp.tracking.result import TipSource, TrackResult, TrackStatus
from navapp.tracking.roi import (
    StraightBand,
    band_half_width,
    column_mask_tables,
    lateral_offset,
    line_lateral_coefficients,
    line_lateral_offset,
    sample_across,
    straighten_band,
)
from navapp.tracking.segmentation import (
    DarknessLevel,
    darkness_level,
    valley_darkness,
)
from navapp.tracking.stats import (
    median_rows,
    percentile,
    percentile_columns,
    percentile_list,
)
from navapp.tracking.tip import (
    ArtifactEnd,
    find_moving_end,
    find_void_end,
    fuse_tip,
    no_signal_level,
    profile_noise,
    sample_along,
    signal_loss,
    tip_source_for_weight,
)

__all__ = ["Detection", "NeedleTracker", "TrackerConfig", "track_sequence"]

_E, _PHI, _KAPPA, _B = 0, 1, 2, 3
_NAN = float("nan")
_NAN64 = np.float64("nan")  # np.where(..., float32, _NAN64) is float64
# added to every detection's covariance (e mm^2, phi rad^2, kappa mm^-2)
_DETECTION_COVARIANCE_FLOOR = np.diag([0.05**2, math.radians(0.05) ** 2, 1e-6**2])


class EndObservation(NamedTuple):
    """One frame's artifact end, kept to confirm (or restart) the image's depth offset.

    ``frame``: the tracker's frame count when seen; ``offset_mm``: the end's tip arc
    length minus the robot's (z); ``end_arc_mm`` and ``robot_arc_mm``: the end's and
    the robot's arc lengths (mm, along the model from the entry); ``moved``: the end
    advanced with the needle since an earlier frame (a moving end); ``contrast``: its
    step in noise units; ``variance_mm2``: the end's variance.
    """

    frame: int
    offset_mm: float
    end_arc_mm: float
    robot_arc_mm: float
    moved: bool = False
    contrast: float = 0.0
    variance_mm2: float = 0.0


class TipEstimate(NamedTuple):
    """Where the tip lies along the model: ``arc_mm`` from the entry, which evidence
    placed it (``source``) and the variance of that arc length (``variance_mm2``,
    mm^2): the robot's, the image end's or their inverse-variance fusion."""

    arc_mm: float
    source: TipSource
    variance_mm2: float


@dataclass(frozen=True, eq=False)
class Detection:
    """One frame's detection before the filter.

    ``shape`` in the plane's reference frame with ``covariance`` (3, 3); ``coverage``
    and ``snr`` the quality figures; ``band``, ``strip`` (the band's samples), ``level`` and ``strip_range`` (the band's 1st and 99th intensity
    percentiles) and ``lateral`` (R,) (the detection's offset in every band row) are
    kept for the tip search. ``residual_inflation`` (>= 1): how much more the shape
    is uncertain than ``covariance`` says, its residuals erring alike along the
    needle (:func:`~navapp.tracking.hough.residual_correlation_inflation`); it widens
    the reported lateral interval only.
    """

    shape: ArcShape
    covariance: np.ndarray
    coverage: float
    snr: float
    rms_mm: float
    band: StraightBand
    strip: np.ndarray
    level: DarknessLevel
    strip_range: tuple[float, float]
    lateral: np.ndarray
    pixels: np.ndarray | None = None
    residual_inflation: float = 1.0

    @classmethod
    def _of(
        cls,
        shape,
        covariance,
        coverage,
        snr,
        rms_mm,
        band,
        strip,
        level,
        strip_range,
        lateral,
        pixels,
        residual_inflation=1.0,
    ) -> Detection:
        """``Detection(...)`` without ``__init__`` (:func:`build_frozen`; once per frame)."""
        return build_frozen(
            cls,
            shape=shape,
            covariance=covariance,
            coverage=coverage,
            snr=snr,
            rms_mm=rms_mm,
            band=band,
            strip=strip,
            level=level,
            strip_range=strip_range,
            lateral=lateral,
            pixels=pixels,
            residual_inflation=residual_inflation,
        )


def _geometry_key(g: PlaneGeometry) -> tuple:
    """An exact, cheap identity of a frame's pixel grid in space."""
    return (
        g.origin.tobytes(),
        g.row_direction.tobytes(),
        g.column_direction.tobytes(),
        g.pixel_spacing,
        g.shape,
    )


class NeedleTracker:
    """Tracks one needle insertion frame by frame.

    ``kinematics``: the robot's view (entry, direction, optional curvature, depth per
    frame instance). Frames may change plane and size between steps.
    """

    def __init__(self, kinematics: Kinematics, config: TrackerConfig | None = None) -> None:
        self.kinematics = kinematics
        self.config = config or TrackerConfig()
        self.curved = kinematics.curvature is not None
        c = self.config
        self._score_q = c.score_quantile if self.curved else c.line_score_quantile
        self._filter: KalmanFilter | None = None
        self._prior: PlanePrior | None = None
        self._prior_key: tuple | None = None
        self._missed = 0
        self._accepted_any = False  # a detection has entered the filter
        # (prior, (3, 3) covariance) of the newest detection the filter accepted
        self._last_accepted_detection: tuple[PlanePrior, np.ndarray] | None = None
        self._frames = 0
        self._end_confirmed = False
        # the artifact ends seen before the confirmation
        self._end_pending: list[EndObservation] = []
        # (frame, z mm) of the newest tentative offset from agreeing moving ends
        self._tentative_last: tuple[int, float] | None = None
        self._end_rejected: list[EndObservation] = []
        self._rejected: list[tuple[int, np.ndarray, np.ndarray]] = []
        self._last_depth: float | None = None
        # arc lengths (mm) of the void's proximal start seen so far (entry_start)
        self._entry_starts: list[float] = []
        self._entry_done = False
        self._edge_columns_cache: dict[float, tuple] = {}
        self._axes_cache: tuple | None = None  # (geometry, its axes as floats)
        # (prior, (kind, e, phi, kappa), its NeedleModel): see _model_of
        self._model_cache: tuple | None = None
        # the band masks' row tables per (column count, cleared edge columns), read only
        self._mask_tables: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}
        # the tip band's columns per (half count, step), read only:
        # (count, first offset mm, spacing mm)
        self._tip_columns: dict[tuple[int, float], tuple[int, float, float]] = {}
        # (robot arc mm, pixels, prior) of the last tracked frames, for the moving end
        # (before the image end's confirmation; after it, to check doubtful ends)
        self._tip_history: deque = deque(maxlen=self.config.moving_end_history)
        # (robot arc mm, image end arc mm) of the static ends seen since the confirmation
        self._static_ends: deque = deque(maxlen=self.config.moving_end_history)
        offsets = np.asarray(self.config.null_offsets_mm, dtype=np.float64)
        self._quality_lateral = np.concatenate([[-0.6, 0.0, 0.6], offsets, -offsets])
        # the same offsets as columns of an equally spaced grid (first, step, count,
        # columns) for _along_lines: 0.1 mm divides every offset of the defaults
        fine = 0.1
        lo = float(self._quality_lateral.min())
        cols = np.rint((self._quality_lateral - lo) / fine).astype(np.intp)
        if np.allclose(lo + cols * fine, self._quality_lateral, atol=1e-9):
            # the coarsest power-of-two multiple of the grid that still holds every
            # offset (0.2 mm for the defaults: half the columns of the 0.1 mm grid)
            while cols.any() and not (cols % 2).any():
                cols //= 2
                fine *= 2.0
            self._quality_grid = (lo, fine, int(cols.max()) + 1, cols)
        else:
            self._quality_grid = None
        self._max_depth = max((f.insertion_depth_mm for f in kinematics.frames), default=0.0)

    # ---------------------------------------------------------------- set-up
    def _kappa_sigma(self, prior: PlanePrior) -> float:
        """The robot's curvature error (1/mm, one standard deviation) in ``prior``'s plane."""
        return self.config.sigma_radius_fraction * abs(prior.kappa) + 1e-5

    def _initial_covariance(self, prior: PlanePrior) -> np.ndarray:
        c = self.config
        sk = self._kappa_sigma(prior) if self.curved else 1e-9
        return np.diag(
            [
                c.sigma_entry_mm**2,
                math.radians(c.sigma_direction_deg) ** 2,
                sk**2,
                c.sigma_depth_mm**2,
            ]
        )

    def _process_noise(self) -> np.ndarray:
        c = self.config
        qk = c.q_kappa_per_mm if self.curved else 0.0
        return np.diag(
            [c.q_entry_mm**2, math.radians(c.q_direction_deg) ** 2, qk**2, c.q_depth_mm**2]
        )

    def _prior_for(self, geometry: PlaneGeometry) -> PlanePrior:
        if self._prior is not None and (
            geometry is self._prior.geometry or _geometry_key(geometry) == self._prior_key
        ):
            return self._prior
        prior = project_kinematics(self.kinematics, geometry, max(self._max_depth, 10.0))
        if self._filter is None:
            x0 = np.array([0.0, 0.0, prior.kappa, 0.0])
            self._x0, self._P0 = x0, self._initial_covariance(prior)
            self._filter = KalmanFilter(x0, self._P0, self._process_noise())
        elif self._prior is not None:
            self._reexpress(self._prior, prior)
        self._prior = prior
        self._prior_key = _geometry_key(geometry)
        return prior

    def _reexpress(self, old: PlanePrior, new: PlanePrior) -> None:
        """Carry the state from ``old``'s plane to ``new``'s through patient coordinates."""
        f = self._filter
        x = f.x
        shape = ArcShape.from_vector(x[:3])
        s = np.linspace(0.0, max(old.arc_length(self._max_depth), 10.0), 32)
        uv_old = shape.points_plane(old.reference, s)
        pts = old.geometry.plane_to_patient(uv_old)
        uv_new, _ = new.geometry.patient_to_plane(pts)
        local = new.reference.to_local(uv_new)
        # least-squares lateral offset ~ e + phi x + kappa x^2 / 2 in the new reference
        xs, ys = local[:, 0], local[:, 1]
        cols = [np.ones_like(xs), xs] + ([0.5 * xs * xs] if self.curved else [])
        coef, *_ = np.linalg.lstsq(np.column_stack(cols), ys, rcond=None)
        x_new = x.copy()
        x_new[_E], x_new[_PHI] = coef[0], math.atan(coef[1])
        x_new[_KAPPA] = coef[2] if self.curved else 0.0
        P = f.P + np.diag(np.diag(self._initial_covariance(new))) * 0.25
        f.reset(x_new, P)

    # ------------------------------------------------------------------ step
    def step(self, frame: Frame) -> TrackResult:
        """Track the needle in ``frame``; returns this frame's :class:`TrackResult`."""
        t0 = time.perf_counter()
        self._frames += 1
        depth = self._depth_for(frame.instance)
        # the robot's depth with its calibrated scale error taken out (reported = real x
        # (1 + e)); the result still reports what the robot said
        real_depth = depth / (1.0 + self.config.robot_depth_scale_error)
        prior = self._prior_for(frame.geometry)
        f = self._filter
        f.predict()
        x_pred, P_pred = f.state(), f.P
        pred_shape = ArcShape.from_vector(x_pred)
        kind = "arc" if self.curved else "line"
        prediction_model = self._model_of(pred_shape, prior, kind)
        s_kin = prior.arc_length(real_depth)

        detection = None
        in_plane = prior.visible_in_plane and (
            prior.max_offplane(real_depth) <= self.config.max_offplane_mm
        )
        if in_plane:
            detection = self._detect(frame, prior, pred_shape, P_pred, s_kin + x_pred[_B])

        accepted = False
        if detection is not None:
            n = 3 if self.curved else 2
            z = detection.shape.vector[:n]
            R = detection.covariance[:n, :n]
            gate = f.gated_update_leading(z, R, CHI2_999[n])
            accepted = gate.accepted
            if not accepted:
                accepted = self._maybe_reinitialise(z, R, n)
            else:
                self._rejected.clear()

        if accepted and self.curved and self.config.kappa_bound_chi2 > 0:
            self._bound_curvature(prior)
        # tip along the (updated) model
        x_now = f.state()
        shape = ArcShape.from_vector(x_now)
        fused_arc = s_kin + x_now[_B]
        source = TipSource.KINEMATICS
        along_var = float(f.P[_B, _B]) + self.config.depth_noise_mm**2
        detection_tip_px = None
        if accepted:
            b_now = x_now[_B]
            if self.config.entry_start and not self._entry_done and not self._end_confirmed:
                self._use_entry_start(detection, prior)
                b_now = f.state()[_B]  # the entry start may have corrected it
            end = self._artifact_end(detection, s_kin + b_now, s_kin, prior)
            if end is not None and self._end_confirmed and self._stands_still(end, s_kin):
                end = None
            fused_arc, source, along_var = self._fuse_end(end, s_kin)
            if self._end_confirmed and self.config.end_validate_mm <= 0:
                self._tip_history.clear()
            else:
                self._tip_history.append((s_kin, detection.pixels, prior))
            self._missed = 0
            self._accepted_any = True
            cov_floor = detection.covariance
            if detection.residual_inflation > 1.0:
                cov_floor = cov_floor * detection.residual_inflation
            self._last_accepted_detection = (prior, cov_floor)
            status = TrackStatus.TRACKED
        else:
            self._missed += int(in_plane)
            status = TrackStatus.PREDICTED
            pb = f.P[_B, _B]
            source = tip_source_for_weight(1.0 - pb / self.config.sigma_depth_mm**2)
            if self.config.tentative_when_predicted:
                tentative = self._tentative_tip(fused_arc, along_var, s_kin)
                if tentative is not None:
                    fused_arc, source, along_var = tentative
        geometry = prior.geometry
        sr, sc = geometry.pixel_spacing
        if detection is not None:
            du, dv, _, _ = detection.shape.pose_plane(prior.reference, fused_arc)
            detection_tip_px = np.array([du / sc, dv / sr])
        tip_u, tip_v, tan_u, tan_v = shape.pose_plane(prior.reference, fused_arc)
        tip_col, tip_row = tip_u / sc, tip_v / sr
        tip_px = np.array([tip_col, tip_row])
        lost = (
            not in_plane
            or self._missed > self.config.lost_after_missed
            or not prior.geometry.contains_pixel(tip_col, tip_row, margin=-20.0)
        )
        detection_model = (
            detection.shape.to_model(prior.reference, prior.geometry, kind) if detection else None
        )
        if lost:
            return TrackResult.of(
                frame.instance,
                TrackStatus.LOST,
                None,
                None,
                None,
                None,
                detection_model,
                prediction_model,
                TipSource.KINEMATICS,
                depth,
                (time.perf_counter() - t0) * 1000.0,
            )
        # origin + u row_direction + v column_direction and the tangent's image, per
        # component in floats: the same IEEE products and sums as numpy's element-wise ones
        (ox, oy, oz), (rx, ry, rz), (cx, cy, cz) = self._plane_axes(geometry)
        tip_lps = np.array(
            [
                ox + tip_u * rx + tip_v * cx,
                oy + tip_u * ry + tip_v * cy,
                oz + tip_u * rz + tip_v * cz,
            ]
        )
        direction = np.array(
            [tan_u * rx + tan_v * cx, tan_u * ry + tan_v * cy, tan_u * rz + tan_v * cz]
        )
        norm = math.sqrt(float(direction @ direction))  # np.linalg.norm's value
        if math.isfinite(norm) and norm >= 1e-12:
            direction = direction / norm
        else:
            direction = normalize(direction)  # raises
        model = self._model_of(shape, prior, kind)
        lateral_var = shape.lateral_variance(fused_arc, f.P)
        last = self._last_accepted_detection
        if self.config.lateral_sigma_from_detection and last is not None and last[0] is prior:
            lateral_var = max(lateral_var, shape.lateral_variance(fused_arc, last[1]))
        along_var = self._reported_along_variance(along_var)
        return TrackResult.of(
            frame.instance,
            status,
            tip_lps,
            tip_px,
            direction,
            model,
            detection_model,
            prediction_model,
            source,
            depth,
            (time.perf_counter() - t0) * 1000.0,
            detection_tip_px,
            math.sqrt(max(along_var, 0.0)),
            math.sqrt(max(lateral_var, 0.0)),
        )

    def _reported_along_variance(self, along_var: float) -> float:
        """The reported tip's variance along the needle (mm^2): the filter's
        ``along_var`` plus the systematic error of ``void_tip_offset_mm``, weighted by
        the image's share of the tip. That share is the variance the image evidence
        removed from the robot's (inverse-variance fusion: posterior = (1 - w) prior).
        The offset is the same in every frame of a needle, so no number of frames
        averages it away, and the filter, which treats ends as independent, does not
        carry it."""
        c = self.config
        sigma = c.void_tip_offset_sigma_mm
        if sigma <= 0:
            return along_var
        robot_var = c.sigma_depth_mm**2 + c.depth_noise_mm**2
        w = min(max(1.0 - along_var / robot_var, 0.0), 1.0)
        return along_var + (w * sigma) ** 2

    def _model_of(self, shape: ArcShape, prior: PlanePrior, kind: str):
        """``shape.to_model(prior.reference, prior.geometry, kind)``, kept for the last
        shape asked: a frame's prediction is the last frame's estimate (a random walk)
        and a frame without an update reports its prediction. Reused only for the same
        prior and equal nonzero ``e`` and ``phi`` (a signed zero could round otherwise;
        the sign of a zero ``kappa`` is not read), so the model is the one computed."""
        key = (kind, shape.e, shape.phi, shape.kappa)
        cached = self._model_cache
        if cached is not None and cached[0] is prior and cached[1] == key and 0.0 not in key[1:3]:
            return cached[2]
        model = shape.to_model(prior.reference, prior.geometry, kind)
        self._model_cache = (prior, key, model)
        return model

    def _plane_axes(self, geometry: PlaneGeometry) -> tuple:
        """``geometry``'s origin, row and column directions as tuples of floats (LPS),
        kept for the last geometry seen (the same plane frame after frame)."""
        cached = self._axes_cache
        if cached is not None and cached[0] is geometry:
            return cached[1]
        axes = (
            tuple(geometry.origin.tolist()),
            tuple(geometry.row_direction.tolist()),
            tuple(geometry.column_direction.tolist()),
        )
        self._axes_cache = (geometry, axes)
        return axes

    def _maybe_reinitialise(self, z: np.ndarray, R: np.ndarray, n: int) -> bool:
        """Restart the shape from the detections after ``reinit_after`` consistent rejections.

        The gate protects the estimate from one wrong detection; when the estimate
        itself is wrong (a bad start, a needle that moved), good detections keep being
        rejected but agree with each other. Returns True when the filter was reset.
        """
        c = self.config
        recent = [r for r in self._rejected if r[0] >= self._frames - 2]
        if recent:
            _, z_prev, R_prev = recent[-1]
            y = z - z_prev
            consistent = float(y @ np.linalg.solve(R + R_prev, y)) <= CHI2_999[n]
        else:
            consistent = False
        self._rejected = [*recent, (self._frames, z, R)] if consistent else [(self._frames, z, R)]
        if len(self._rejected) < c.reinit_after:
            return False
        # never restart onto something the robot's own kinematics rule out, jointly or
        # in one parameter
        y0 = z - self._x0[:n]
        S0 = self._P0[:n, :n] + R
        if float(y0 @ np.linalg.solve(S0, y0)) > CHI2_999[n]:
            return False
        chi2 = c.reinit_component_chi2
        if chi2 > 0 and any(y0[i] * y0[i] > chi2 * S0[i, i] for i in range(n)):
            return False
        f = self._filter
        x, P = f.x, f.P
        x[:n] = z
        P[:n, :] = 0.0
        P[:, :n] = 0.0
        P[:n, :n] = R * c.reinit_inflation
        if n == 2:
            P[_KAPPA, _KAPPA] = max(f.P[_KAPPA, _KAPPA], 1e-18)
        f.reset(x, P)
        self._rejected.clear()
        self._end_confirmed = False
        self._end_pending.clear()
        self._static_ends.clear()
        self._tentative_last = None
        return True

    def _bound_curvature(self, prior: PlanePrior) -> None:
        """Keep the curvature inside the robot's ``kappa_bound_chi2`` interval.

        Detections of one needle in one anatomy err alike frame after frame, so the
        filter, which takes them as independent, can follow a consistent wrong bend
        far from the robot's curvature. A state beyond the interval is projected onto
        its edge along the covariance (estimate projection: the correlated entry
        offset and angle move with the curvature); the covariance is kept.
        """
        f = self._filter
        x = f.x
        half = math.sqrt(self.config.kappa_bound_chi2) * self._kappa_sigma(prior)
        dk = float(x[_KAPPA]) - prior.kappa
        if abs(dk) <= half:
            return
        P = f.P
        excess = dk - math.copysign(half, dk)
        f.reset(x - P[:, _KAPPA] / P[_KAPPA, _KAPPA] * excess, P)

    def _depth_for(self, instance: int) -> float:
        try:
            depth = self.kinematics.depth_at(instance)
        except Exception:
            if self._last_depth is None:
                raise
            depth = self._last_depth
        self._last_depth = depth
        return depth

    # ------------------------------------------------------------- detection
    def _detect(
        self,
        frame: Frame,
        prior: PlanePrior,
        shape: ArcShape,
        P: np.ndarray,
        s_tip: float,
    ) -> Detection | None:
        c = self.config
        geometry = prior.geometry
        step = min(geometry.pixel_spacing)
        diag = P.diagonal().tolist()
        se = math.sqrt(max(diag[_E], 0.0))
        sp = math.sqrt(max(diag[_PHI], 0.0))
        sk = math.sqrt(max(diag[_KAPPA], 0.0))
        sb = math.sqrt(max(diag[_B], 0.0))
        s_end = s_tip + max(c.roi_ahead_mm, 3.0 * sb)
        if s_end < c.min_length_mm:
            return None

        def half_width(s):
            return band_half_width(s, c.roi_base_mm, se, sp, sk, c.roi_sigmas, c.roi_max_mm)

        context = c.valley_offset_mm + max(c.null_offsets_mm) + 1.0
        band = straighten_band(
            geometry,
            prior.reference,
            shape,
            -2.0,
            s_end,
            half_width,
            context,
            step,
            c.band_step_s_mm,
        )
        if band is None:
            return None
        pixels = np.ascontiguousarray(frame.pixels, dtype=np.float32)
        strip = band.sample(pixels)
        floor, top = percentile_list(strip[::3, ::3], (1.0, 99.0))
        k = max(1, round(c.valley_offset_mm / step))
        response = valley_darkness(
            strip,
            k,
            (c.smooth_mm / step, c.smooth_mm / band.step_s),
            c.min_contrast,
            value_range=(floor, top),
        )
        if not band.all_inside:
            response[~band.inside_frame] = 0.0
        # local background: the band's surroundings, clear of the shifted-edge columns,
        # every third row (only those rows of the mask are built)
        n_cols = len(band.y)
        tables = self._mask_tables.get((n_cols, k))
        if tables is None:  # the same column count most frames: built once per count
            tables = column_mask_tables(n_cols // 2, k)
            self._mask_tables[(n_cols, k)] = tables
        inside, ring = band.masks_by_table(tables, c.background_gap_mm, 3)
        samples = response[::3][ring]
        if samples.size < 20:
            return None
        level = darkness_level(samples, noise_factor=c.noise_factor, quantile=c.background_quantile)
        if not level.usable:
            return None
        cand = inside
        cand &= response > level.level
        # flat indices: numpy's 1-D nonzero is several times faster than the 2-D one
        flat = cand.reshape(-1).nonzero()[0]
        if len(flat) < 10:
            return None
        rows_i, cols_i = np.divmod(flat, cand.shape[1])
        local, local_h = _local_points(band, rows_i, cols_i)
        weights = (response.take(flat) - level.level).astype(np.float64)  # take: flat indices
        peak = self._hough(local, weights, shape, se, sp, sk, P, local_h)
        if peak is None:
            return None
        fit = fit_arc(
            local,
            weights,
            peak,
            band_mm=c.fit_band_mm,
            fit_kappa=self.curved,
            correlation_mm=c.correlation_mm,
            s_range=(-1.0, s_end),
            points_h=local_h,
        )
        if fit is None:
            return None
        y_fit = band.lateral_of(fit.shape)
        if c.edge_refine:
            refined = self._refine_on_edges(fit, y_fit, band, strip, s_tip)
            if refined is not None:
                fit, y_fit = refined, band.lateral_of(refined.shape)
        return self._quality(fit, y_fit, band, response, level, s_tip, strip, (floor, top), pixels)

    def _refine_on_edges(
        self, fit, y_fit: np.ndarray, band: StraightBand, strip: np.ndarray, s_tip: float
    ):
        """Refit on the void's centre taken half-way between its two edges, row by row.

        The valley response leans toward the dimmer side when the tissue on the two
        sides differs; the void's edges do not: in each band row the profile across
        the fit is cut at half-way between the void's floor and each side's tissue
        level, and the midpoint of the two cuts is the centre. Rows without a clear
        void on both sides are skipped, and for a straight needle those whose void is
        wider or narrower than the rows' median by ``edge_width_tolerance`` of it (a
        dark structure merged into one edge, dark tissue on one side), then, once,
        those further from the refit than ``edge_outlier_sigmas`` robust sigmas.
        ``y_fit`` (R,): the fit's lateral offset in every band row. Returns None when
        too few rows qualify.
        """
        c = self.config
        step = band.step_y
        rel, centre, left_cols, right_cols = self._edge_columns(step)
        # about one row per millimetre: neighbouring rows are not independent
        rows_idx = _band_rows(band, 0.0, min(s_tip, float(band.s[-1])), round(1.0 / band.step_s))
        if _lines_inside(band, fit.shape, rows_idx):
            prof = _along_lines(band, strip, y_fit, float(rel[0]), step, len(rel), rows_idx)
        else:
            prof = self._along(band, strip, y_fit, rel, rows_idx)  # (R', K)
        # a finite sum means every sample is finite (the sum test is the cheaper one)
        if prof.shape[0] < 8 or not (math.isfinite(float(prof.sum())) or np.isfinite(prof).all()):
            keep = np.isfinite(prof).all(axis=1)
            prof = prof[keep]
            rows_idx = rows_idx[keep]
        if prof.shape[0] < 8:
            return None
        floor = _column_extreme(np.minimum, prof, centre.start, centre.stop)
        n_rows = len(floor)
        if left_cols.stop - left_cols.start == right_cols.stop - right_cols.start:
            # both sides' levels by one median of the (2 R, n) stack, left rows first
            # (each row's median alone: the same values as two calls)
            side_lv = median_rows(
                np.concatenate((prof[:, left_cols], prof[:, right_cols])),
                finite=True,
                overwrite_input=True,
            )
            left_lv, right_lv = side_lv[:n_rows], side_lv[n_rows:]
        else:
            side_lv = None  # stacked below, when the cuts need it
            left_lv = median_rows(prof[:, left_cols], finite=True)
            right_lv = median_rows(prof[:, right_cols], finite=True)
        contrast = np.minimum(left_lv, right_lv) - floor
        if c.edge_min_contrast > 0 and np.count_nonzero(contrast > 0.0) < 8:
            # the test below needs contrast > (a positive fraction of the span >= 0):
            # already fewer than 8 rows pass contrast > 0 (exact, without the span)
            return None
        p1, p99 = percentile_list(prof, (1.0, 99.0))
        span = float(p99 - p1)
        ok = contrast > c.edge_min_contrast * max(span, 1e-12)
        if np.count_nonzero(ok) < 8:  # the mask's sum, without ndarray.sum's wrapper
            return None
        # every row is cut (each row's cuts depend on that row alone) and the rows
        # without the contrast are dropped with the others below: the same rows and
        # values as cutting prof[ok] only, without gathering five arrays
        if side_lv is None:
            side_lv = np.concatenate((left_lv, right_lv))
        width, centre_off = _edge_cuts(prof, floor, side_lv, len(rel) // 2, step)
        # a NaN cut makes the width NaN (not > 0.5): the finite test is implied
        good = (width > 0.5) & (width < 2 * c.edge_search_mm - 1.0)
        good &= ok
        if c.edge_width_tolerance > 0 and not self.curved and np.count_nonzero(good) >= 8:
            w_typ = percentile(width[good], 50.0)
            good &= np.abs(width - w_typ) <= c.edge_width_tolerance * w_typ
        if np.count_nonzero(good) < 8:
            return None
        rows_good = rows_idx[good]
        cols = (y_fit[rows_good] + centre_off[good] - band.y[0]) / step
        local, local_h = _local_points(band, rows_good, cols)
        weights = None  # one each (the line fit then skips multiplying by ones)
        refit = fit_arc(
            local,
            weights,
            fit.shape,
            band_mm=c.fit_band_mm,
            fit_kappa=self.curved,
            correlation_mm=c.correlation_mm,
            iterations=2,
            points_h=local_h,
        )
        if refit is None or c.edge_outlier_sigmas <= 0 or self.curved:
            return refit
        # a stretch of midpoints beside the line (a structure that mimics the void,
        # e.g. in a gap of the artifact): refit once without the rows further than
        # edge_outlier_sigmas robust sigmas (at least 0.3 mm) from it
        r = np.abs(refit.lateral)
        sig = 1.4826 * percentile(r, 50.0)
        keep = r <= max(c.edge_outlier_sigmas * sig, 0.3)
        n_keep = np.count_nonzero(keep)  # all kept, or too few: the refit stands
        if n_keep == len(keep) or n_keep < 8:
            return refit
        kept_h = None if local_h is None else local_h[:, keep]
        again = fit_arc(
            local[keep] if kept_h is None else kept_h[:2].T,  # one gather, not two
            None,
            refit.shape,
            band_mm=c.fit_band_mm,
            fit_kappa=self.curved,
            correlation_mm=c.correlation_mm,
            iterations=2,
            points_h=kept_h,
        )
        return refit if again is None else again

    def _edge_columns(self, step: float) -> tuple[np.ndarray, slice, slice, slice]:
        """The edge profile's offsets (K,) mm for a column ``step`` (mm) and its column
        slices: the centre (``|rel| <= 0.6``), the left and the right tissue (the outer
        1.5 mm each side). Computed once per step.
        """
        cached = self._edge_columns_cache.get(step)
        if cached is None:
            c = self.config
            rel = np.arange(-c.edge_search_mm, c.edge_search_mm + 0.5 * step, step)
            centre = np.nonzero(np.abs(rel) <= 0.6)[0]
            n_left = int(np.count_nonzero(rel <= -c.edge_search_mm + 1.5))
            n_right = int(np.count_nonzero(rel >= c.edge_search_mm - 1.5))
            cached = (
                rel,
                slice(int(centre[0]), int(centre[-1]) + 1),
                slice(0, n_left),
                slice(len(rel) - n_right, len(rel)),
            )
            self._edge_columns_cache[step] = cached
        return cached

    def _hough(
        self, local, weights, shape: ArcShape, se: float, sp: float, sk: float, P=None, local_h=None
    ):
        c = self.config
        if len(local) > c.max_voters:
            order = np.argsort(weights)[::-1][: c.max_voters]
            weights = weights[order]
            if local_h is not None:
                local_h = local_h[:, order]
                local = local_h[:2].T  # one gather, not two
            else:
                local = local[order]
        e_half = max(c.roi_sigmas * se, 2.0 * c.e_step_mm)
        p_half = min(
            max(c.roi_sigmas * sp, math.radians(2.0 * c.phi_step_deg)),
            math.radians(c.hough_max_direction_deg),
        )
        e_step = max(c.e_step_mm, 2.0 * e_half / (c.max_bins - 1))
        p_step = max(math.radians(c.phi_step_deg), 2.0 * p_half / (c.max_bins - 1))
        if not self.curved:
            # the SHT in the reference frame: theta = 90 deg + phi, rho = e cos(phi)
            prior_cov = None
            if c.line_prior_until_accepted and not self._accepted_any and P is not None:
                # the first detection: the votes weighed by the robot's prior, so a dark
                # structure beside the needle needs far more of them; (rho, theta) =
                # (e cos phi, 90 deg + phi)
                cp, sp_ = math.cos(shape.phi), math.sin(shape.phi)
                J = np.array([[cp, -shape.e * sp_], [0.0, 1.0]])
                prior_cov = J @ P[:2, :2] @ J.T
            peak = hough_lines_bounded(
                local,
                weights,
                rho0=shape.e * math.cos(shape.phi),
                theta0=math.pi / 2 + shape.phi,
                drho=e_half,
                dtheta=p_half,
                rho_step=e_step,
                theta_step=p_step,
                points_h=local_h,
                prior=prior_cov,
            )
            if peak is None:
                return None
            phi = peak.theta - math.pi / 2
            return ArcShape(peak.rho / math.cos(phi), phi, 0.0)
        k_half = max(c.roi_sigmas * sk, 1e-4)
        n_k = min(c.max_bins, 9)
        k_step = 2.0 * k_half / (n_k - 1)
        ellipse = None
        if c.hough_ellipse_sigmas > 0 and P is not None:
            ellipse = (shape.vector[:3], P[:3, :3], c.hough_ellipse_sigmas**2)
        peak = hough_tangent_arcs(
            local,
            weights,
            (shape.e - e_half, shape.e + e_half),
            e_step,
            (shape.phi - p_half, shape.phi + p_half),
            p_step,
            (shape.kappa - k_half, shape.kappa + k_half),
            k_step,
            ellipse=ellipse,
            prior_weight=c.arc_prior_until_accepted and not self._accepted_any,
        )
        return None if peak is None else peak.shape

    @staticmethod
    def _along(
        band: StraightBand, values: np.ndarray, shape: ArcShape | np.ndarray, offsets, rows=None
    ) -> np.ndarray:
        """``values`` (R, C) of the band along ``shape`` shifted sideways by ``offsets`` (K,) mm.

        ``shape`` may also be its precomputed :meth:`StraightBand.lateral_of` (R,).
        Returns (R, K) (or only the selected ``rows``, a mask or indices): linear
        interpolation across the band's columns; NaN outside the band or the frame.
        """
        y_fit = shape if isinstance(shape, np.ndarray) else band.lateral_of(shape)
        if rows is None:
            r = np.arange(values.shape[0])
        elif rows.dtype == bool:
            r = rows.nonzero()[0]
            y_fit = y_fit[r]
        else:
            r, y_fit = rows, y_fit[rows]
        pos = y_fit[:, None] + np.asarray(offsets, dtype=np.float64)[None, :]
        pos -= band.y[0]
        pos /= band.step_y
        n_cols = values.shape[1]
        c0f = np.floor(pos)
        # every position between the first and the last column pair (a NaN fails the
        # test): then no sample is masked and the clip below changes nothing, so the
        # mask and the clip are skipped (the same values)
        all_ok = bool(
            c0f.size
            and np.minimum.reduce(c0f, axis=None) >= 0
            and np.maximum.reduce(c0f, axis=None) < n_cols - 1
        )
        if not all_ok:
            ok = (c0f >= 0) & (c0f < n_cols - 1)
        f = pos
        f -= c0f  # the fraction, in the positions' buffer
        if not all_ok:
            # np.clip(c0f, 0, n_cols - 2) by two ufuncs in place (np.clip's Python
            # wrapper costs more): the same integers once converted
            np.maximum(c0f, 0.0, out=c0f)
            np.minimum(c0f, n_cols - 2.0, out=c0f)
        flat = c0f.astype(np.intp)
        flat += (r * n_cols)[:, None]
        vflat = values.reshape(-1)
        v = vflat.take(flat) * (1.0 - f) + vflat.take(flat + 1) * f
        if not band.all_inside:
            inside = band.inside_frame.reshape(-1)
            in_frame = inside.take(flat) & inside.take(flat + 1)
            ok = in_frame if all_ok else ok & in_frame
        elif all_ok:
            return v
        v[~ok] = np.nan
        return v

    def _quality(
        self,
        fit,
        y_fit: np.ndarray,
        band: StraightBand,
        response,
        level,
        s_tip,
        strip,
        strip_range,
        pixels=None,
    ) -> Detection | None:
        """Accept the refit when its response stands out from parallel lines beside it."""
        c = self.config
        s_check = max(min(s_tip, float(band.s[-1])), c.min_length_mm)
        rows = _band_rows(band, 0.0, s_check, 2)  # every other row is enough for the statistics
        if len(rows) < 4:
            return None
        if self._quality_grid is not None and _lines_inside(band, fit.shape, rows):
            lo, step, n, cols = self._quality_grid
            grid = _along_lines(band, response, y_fit, lo, step, n, rows)[:, cols]
        else:
            grid = self._along(band, response, y_fit, self._quality_lateral, rows)
        if math.isfinite(float(grid.sum())):
            # the usual case: every sample inside the band
            prof, nulls = _column_extreme(np.maximum, grid, 0, 3), grid[:, 3:]
        else:
            prof = grid[:, :3]
            valid = np.isfinite(prof).all(axis=1)
            if valid.sum() < 4:
                return None
            prof = prof[valid].max(axis=1)
            nulls = grid[:, 3:]
            keep = np.count_nonzero(~np.isnan(nulls), axis=0) > 0.5 * nulls.shape[0]
            if keep.sum() < 4:
                return None
            nulls = nulls[:, keep]
            nulls[np.isnan(nulls)] = 0.0
        if prof.shape[0] == nulls.shape[0]:
            # the score and the null lines' quantiles from one sort of the (1 + K, R')
            # rows of a scratch array (the same values as one by one)
            rows_q = np.empty((1 + nulls.shape[1], nulls.shape[0]))
            rows_q[0] = prof
            rows_q[1:] = nulls.T
            q_all = percentile_columns(rows_q.T, self._score_q, overwrite_input=True).tolist()
            score, null = q_all[0], q_all[1:]
        else:
            null = percentile_columns(nulls, self._score_q).tolist()
            score = percentile(prof, self._score_q)
        # the null lines' median and median absolute deviation in floats (a dozen values)
        centre = _median_of_floats(null)
        spread = max(
            1.4826 * _median_of_floats([abs(v - centre) for v in null]),
            c.min_null_spread * level.scale,
        )
        snr = (score - centre) / spread
        coverage = float(np.count_nonzero(prof > centre + 2.0 * spread)) / len(rows)
        self._last_quality = (coverage, snr, score, centre, spread)
        if coverage < c.min_coverage or snr < c.min_snr:
            return None
        if fit.inlier_extent < c.min_length_mm:
            return None
        inflation = 1.0
        if c.lateral_residual_correlation:
            inl = fit.inliers
            inflation = residual_correlation_inflation(
                fit.s[inl], fit.lateral[inl], c.correlation_mm, 3 if self.curved else 2
            )
        cov = fit.covariance + _DETECTION_COVARIANCE_FLOOR
        return Detection._of(
            fit.shape,
            cov,
            coverage,
            snr,
            fit.rms,
            band,
            strip,
            level,
            strip_range,
            y_fit,
            pixels,
            inflation,
        )

    # ------------------------------------------------------------------- tip
    def _tip_profile(self, det: Detection, s_expected: float):
        """Intensity profile along the detection around ``s_expected``.

        Read from a short band around the expected tip along the same curve as the
        detection band, rows every ``tip_step_s_mm`` (the detection band's rows may
        be coarser: the shape varies slowly along the needle, its end does not).
        Returns arc lengths (M,) mm, the intensity (M,) float64 (mean of three samples
        across the centreline), NaN where both sides ``valley_offset_mm`` away lack
        signal (a void there could not be seen), and what :meth:`_now_past` needs to
        read an earlier frame at the same points: (the unmasked centreline intensity
        (M,), the detection's lateral offset from the band's curve (M,) mm, or None
        for two lines (then computed there), the curve's points and tangents (M, 2)
        when they were computed, else None), or None when the window is too short.
        """
        c = self.config
        band = det.band
        step = band.step_y
        lo = max(s_expected - c.end_search_mm - 4.0, float(band.s[0]))
        hi = min(s_expected + c.end_search_mm + 4.0, float(band.s[-1]))
        ds = c.tip_step_s_mm
        s0 = float(band.s[0])
        k0 = math.ceil((lo - s0) / ds - 1e-9)
        k1 = math.floor((hi - s0) / ds + 1e-9)
        s_start, s_stop = s0 + k0 * ds, s0 + k1 * ds
        if s_stop - s_start < 2 * ds:
            return np.zeros(0), np.zeros(0), None
        # the rows and columns of a narrow band along the detection band's curve
        s = np.arange(s_start, s_stop + 0.5 * ds, ds)
        base = band.shape
        centre_l = tang_l = None  # the band curve's points and tangents, when needed
        if band.is_straight and det.shape.kappa == 0.0 and band.all_inside:
            # a small straight band at the tip rows, sampled with one affine warp, then
            # the same interpolation across its columns as sample_across; the detection's
            # offset from the band's line is affine in s (line_lateral_offset), so its
            # first and last values, as floats, give the band's width (the largest
            # |offset|) and both line warps
            intercept, slope = line_lateral_coefficients(base, det.shape)
            y_first = intercept + slope * s_start
            y_last = intercept + slope * float(s[-1])
            y_det = None  # the whole (M,) offset only for an earlier frame's read
            n_half = self._tip_half_columns(max(abs(y_first), abs(y_last)), step)
            columns = self._tip_columns.get((n_half, step))
            if columns is None:  # a few distinct widths per plane: each built once
                y = np.arange(-n_half, n_half + 1) * step
                columns = (len(y), float(y[0]), float(y[1] - y[0]))
                self._tip_columns[(n_half, step)] = columns
            n_cols, y0, dy = columns
            tip_strip = cv2.warpAffine(
                np.ascontiguousarray(det.pixels, dtype=np.float32),
                _tip_band_affine(band, s_start, float(s[1]) - s_start, y0, dy),
                (n_cols, len(s)),
                None,
                cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                cv2.BORDER_REPLICATE,
            )
            # the centre's three columns and the two sides, each equally spaced
            v = c.valley_offset_mm
            per_row = (y_last - y_first) / max(len(s) - 1, 1)
            across = _tip_lines(tip_strip, y_first, per_row, y0, dy, -step, step, 3)
            sides = _tip_lines(tip_strip, y_first, per_row, y0, dy, -v, 2.0 * v, 2)
            centre = across[:, 0] + across[:, 1]
            centre += across[:, 2]
            centre /= 3.0
            side = np.minimum(sides[:, 0], sides[:, 1])
        else:
            offsets = np.array([-c.valley_offset_mm, -step, 0.0, step, c.valley_offset_mm])
            centre_l, tang_l = base.points_local(s), base.tangents_local(s)
            y_det = lateral_offset(centre_l, tang_l, det.shape, s)
            # an arc's band keeps its width (see _tip_half_columns)
            n_half = self._tip_half_columns(None, step)
            grid = sample_across(
                det.pixels,
                band.geometry,
                band.reference,
                base,
                s,
                y_det[:, None] + offsets[None, :],
                step,
                n_half,
                (centre_l, tang_l),
            )
            centre = (grid[:, 1] + grid[:, 2] + grid[:, 3]) / 3.0  # = mean(axis=1), cheaper
            side = np.minimum(grid[:, 0], grid[:, 4])
        floor, top = det.strip_range
        # (side - floor) / max(top - floor, 1e-12) in side's own buffer (the same values)
        floor, top = float(floor), float(top)
        side -= floor
        side /= max(top - floor, 1e-12)
        visibility = side
        curve_local = None if centre_l is None else (centre_l, tang_l)
        # NaN where not visible, as float64 (the float32 values exactly) in the same call
        prof = np.where(visibility >= c.min_visibility, centre, _NAN64)
        return s, prof, (centre, y_det, curve_local)

    def _now_past(self, det: Detection, s: np.ndarray, samples: tuple, past_pixels):
        """(now, past, zero): the unmasked centreline intensity (M,) in this frame and in
        ``past_pixels`` (an earlier frame of the same plane) at the points of
        :meth:`_tip_profile`'s arc lengths ``s`` (M,) mm, from its ``samples`` (this
        frame's profile is read once, the earlier frame only when it is needed), and
        this frame's :func:`no_signal_level`, from which both count their signal."""
        centre, y_det, curve_local = samples
        band = det.band
        if y_det is None:
            y_det = line_lateral_offset(band.shape, det.shape, s)
        if curve_local is None:
            curve_local = band.shape.points_local(s), band.shape.tangents_local(s)
        past = _centreline(past_pixels, band, *curve_local, y_det, band.step_y)
        return centre, past, no_signal_level(det.pixels)

    def _tip_half_columns(self, detection_offset_mm: float | None, step: float) -> int:
        """Half width (columns of ``step`` mm) of the band read for the tip profile: the
        sides ``valley_offset_mm`` beside the detection, which lies up to
        ``detection_offset_mm`` (the largest |offset| over the band's rows) beside the
        band's curve, plus two columns for the interpolation.

        ``detection_offset_mm`` is ignored with ``tip_band_follows_detection`` off, or when
        None (arcs): in the first frame the band's curve is the robot's prior and the
        detection may lie the robot's entry error (1.5 mm) beside it, so the sides fell
        outside the band and no end was seen.
        """
        c = self.config
        reach = c.valley_offset_mm + 2.0 * step
        if c.tip_band_follows_detection and detection_offset_mm is not None:
            reach += detection_offset_mm
        return math.ceil(reach / step)

    def _reference(self, s_kin: float, prior: PlanePrior):
        """(robot arc mm, pixels) of the newest kept frame of this plane that the robot
        has advanced past by ``moving_end_min_mm``, or None."""
        c = self.config
        for s_ref, pixels, p in reversed(self._tip_history):
            if p is not prior:
                return None
            if s_kin - s_ref >= c.moving_end_min_mm:
                return s_ref, pixels
        return None

    def _artifact_end(self, det: Detection, s_expected: float, s_kin: float, prior: PlanePrior):
        """The void's end near ``s_expected`` along the detection; None if unseen.

        Until an image end is confirmed the depth offset is unknown to a couple of
        millimetres, and the step nearest the expectation may be a bright structure
        or a dark structure's edge beyond the tip rather than the void's end. Then,
        once the robot has advanced by ``moving_end_min_mm`` since a tracked frame
        of this plane, only an end that the needle's motion confirms counts: the far
        edge of what darkened since that frame (:func:`find_moving_end`, both frames
        read along this frame's detection). After the confirmation the static end
        nearest the filtered offset is used (:func:`find_void_end`), guarded by the
        gate and the restart logic of :meth:`_fuse_end`; a static end further than
        ``end_validate_mm`` from ``s_expected`` is checked against the moving end
        (when a frame to compare with is kept): if the motion shows an end more than
        ``end_validate_mm`` away from it, the moving end is returned instead (the
        static step was a structure that stands still, e.g. a bright one beyond the
        tip the void has reached).
        """
        c = self.config
        ref = None
        if c.moving_end and not self._end_confirmed:
            ref = self._reference(s_kin, prior)
        s, prof, samples = self._tip_profile(det, s_expected)
        seen = prof[np.isfinite(prof)]
        if len(seen) < 8:
            return None
        if ref is not None:
            now_past = self._now_past(det, s, samples, ref[1])
            moved = self._moving_end(s, now_past, s_kin - ref[0], s_expected)
            if moved is not None or not c.static_end_without_motion:
                return moved
            # no moving end is no evidence either way (a blurred, noise-free tail, a
            # bright halo that moves with the tip): the static end may still count
            # toward the static confirmation, which requires confirm_end_after
            # agreeing ends that advance with the robot's depth (the doubtful-end
            # check below would only repeat the moving end that found nothing)
        noise = max(profile_noise(seen), 1e-6 * float(np.abs(seen).max()))
        end = find_void_end(
            s, prof, s_expected, c.end_search_mm, noise, sigma_floor_mm=c.sigma_end_floor_mm
        )
        if (
            end is not None
            and ref is None
            and c.moving_end
            and c.end_validate_mm > 0
            and abs(end.arc_mm - s_expected) > c.end_validate_mm
        ):
            # a doubtful association: let the needle's motion arbitrate (not rare: on
            # the realistic simulations, straight and curved, seeds 0-2, 20-37 % of the
            # frames come here, nearly all with a frame to compare with; on the thesis
            # ones none)
            ref = self._reference(s_kin, prior)
            if ref is not None:
                # this frame's profile as read above (at least 8 finite samples)
                now_past = self._now_past(det, s, samples, ref[1])
                moved = self._moving_end(s, now_past, s_kin - ref[0], s_expected)
                if moved is None and c.doubtful_end_needs_motion:
                    return None
                if moved is None or abs(moved.arc_mm - end.arc_mm) <= c.end_validate_mm:
                    return end
                return moved
        return end

    def _entry_start(self, det: Detection, prior: PlanePrior) -> ArtifactEnd | None:
        """Where the void starts along the detection near the robot's entry point, or None.

        The needle enters signal-bearing material (skin, gel, tissue) at the entry
        point: when that point lies in the frame with signal around it, the void
        starts there with a *step down* of the centreline intensity. Its arc length
        (mm, 0 = the robot's entry) is the along-needle error of the robot's entry
        point. Found with :func:`find_void_end` on the reversed profile within
        ``entry_start_search_mm`` of 0; None when the entry lies outside the frame or
        no clear step exists (the needle comes from air or a dark guide).
        """
        c = self.config
        ds = c.tip_step_s_mm
        reach = c.entry_start_search_mm + 4.0
        s = np.arange(-reach, reach + 0.5 * ds, ds)
        step = min(prior.geometry.pixel_spacing)
        grid = sample_along(
            det.pixels,
            (0, 0),
            prior.geometry,
            prior.reference,
            det.shape,
            s,
            np.array([-step, 0.0, step]),
        )
        prof = grid.mean(axis=1)
        finite = np.isfinite(prof)
        if np.count_nonzero(finite) < 0.8 * len(prof):
            return None
        seen = prof[finite]
        noise = max(profile_noise(seen), 1e-6 * float(np.abs(seen).max()))
        end = find_void_end(
            -s[::-1],
            prof[::-1],
            0.0,
            c.entry_start_search_mm,
            noise,
            sigma_floor_mm=c.sigma_end_floor_mm,
        )
        if end is None:
            return None
        return replace(end, arc_mm=-end.arc_mm)

    def _use_entry_start(self, det: Detection, prior: PlanePrior) -> None:
        """Correct the depth offset by the along-needle entry error that the void's
        proximal start shows (:meth:`_entry_start`), once ``entry_start_frames`` starts
        agree within ``end_confirm_mm``.

        The offset ``b`` is the entry error along the needle ``d`` plus the robot's own
        depth error (bias, scale, slip) of sd ``sigma_depth_robot_mm``; the prior sd of
        ``d`` is the rest of ``sigma_depth_mm``. A start measures ``d`` alone, so
        ``b`` becomes the posterior mean of ``d`` with the robot's depth error's variance
        added (not a measurement of ``b``: that would shrink toward 0 twice).
        """
        c = self.config
        start = self._entry_start(det, prior)
        if start is None:
            return
        self._entry_starts.append(start.arc_mm)
        recent = self._entry_starts[-c.entry_start_frames :]
        if len(recent) < c.entry_start_frames or max(recent) - min(recent) > c.end_confirm_mm:
            return
        self._entry_done = True
        f = self._filter
        x, P = f.x, f.P
        var_d = max(c.sigma_depth_mm**2 - c.sigma_depth_robot_mm**2, 1e-6)
        var_s = start.sigma_mm**2
        z = float(np.median(recent))
        if z * z > CHI2_999[1] * (var_d + var_s):
            return  # not the entry: something the robot's uncertainty rules out
        gain = var_d / (var_d + var_s)
        x[_B] = gain * z
        P[_B, :] = 0.0
        P[:, _B] = 0.0
        P[_B, _B] = gain * var_s + c.sigma_depth_robot_mm**2
        f.reset(x, P)

    def _moving_end(self, s: np.ndarray, now_past, advance_mm: float, s_expected: float):
        """:func:`find_moving_end` on the (now, past) centreline pair of :meth:`_tip_profile`
        at arc lengths ``s`` (M,) mm, the robot having advanced ``advance_mm`` since."""
        c = self.config
        now, past, zero = now_past
        return find_moving_end(
            s,
            signal_loss(now, past, zero=zero),
            advance_mm,
            s_expected,
            c.end_search_mm,
            inner_mm=c.moving_end_inner_mm,
            length_tolerance_mm=c.moving_end_length_tolerance_mm,
            sigma_floor_mm=c.sigma_end_floor_mm,
        )

    def _stands_still(self, end, s_kin: float) -> bool:
        """Whether the image end ``end`` failed to advance with the insertion.

        Once the end is confirmed the nearest static step is used; when the tip
        enters a gap of the artifact (the void ends at the gap's start) or passes a
        bright structure, that step stays put while the robot advances, and fusing
        it would drag the depth offset back frame by frame. Against the newest end
        seen since the confirmation at least ``end_advance_window_mm`` of robot arc
        ago, the end must have advanced by ``end_min_advance`` (a fraction) of the
        robot's advance. ``s_kin``: the robot's tip arc length (mm). ``end`` is
        recorded for the later frames either way.
        """
        c = self.config
        history = self._static_ends
        still = False
        if c.end_min_advance > 0:
            for s_old, e_old in reversed(history):
                advance = s_kin - s_old
                if advance >= c.end_advance_window_mm:
                    still = end.arc_mm - e_old < c.end_min_advance * advance
                    break
        history.append((s_kin, end.arc_mm))
        return still

    def _tentative_tip(self, kin_arc: float, kin_var: float, s_kin: float) -> TipEstimate | None:
        """Before the confirmation, the tip fused with the moving ends seen lately, or None.

        A moving end already passed the motion's tests (it advanced with the needle by
        the robot's advance, static structures cancel in it), so even one is better
        evidence than the robot's depth; but one wrong end must not enter the filter.
        A static end whose step is at least ``strong_end_contrast`` noise units counts
        too. The moving (or strong) ends kept for the confirmation (within
        ``reinit_end_window`` frames) that agree within ``end_confirm_mm`` give the offset ``z`` (their median),
        fused with the kinematic tip ``kin_arc`` (variance ``kin_var``) at the variance
        ``tentative_sigma_mm ** 2``, this frame only: the filter's offset is untouched
        until the confirmation. None when off, confirmed, without such ends, or when
        they disagree. ``s_kin``: the robot's tip arc length (mm).
        """
        c = self.config
        if c.tentative_sigma_mm <= 0 or self._end_confirmed:
            return None
        first = self._frames - c.reinit_end_window
        recent = [e for e in self._end_pending if e.frame >= first]
        strong = c.strong_end_contrast
        kept = [e for e in recent if e.moved or (strong > 0 and e.contrast >= strong)]
        z = float(np.median([e.offset_mm for e in kept])) if kept else 0.0  # the offset used
        if kept and c.tentative_chi2 > 0:
            # an offset the robot's depth makes unlikely waits for the confirmation, as
            # for static ends (static_confirm_chi2)
            img_var = _median_of_floats([e.variance_mm2 for e in kept])
            if self._beyond_robot(z, img_var, c.tentative_chi2):
                kept = []
        if not kept:
            last = self._tentative_last
            if last is None or not c.tentative_memory:
                return None
            # the robot's offset drifts by q_depth_mm per frame (the filter's own model),
            # so the newest tentative offset still beats the robot's depth alone
            var = c.tentative_sigma_mm**2 + (self._frames - last[0]) * c.q_depth_mm**2
            fused = fuse_tip(kin_arc, kin_var, s_kin + last[1], var)
            return TipEstimate(fused.arc_mm, fused.source, fused.variance)
        # a strong static step alone cannot tell the void's end from a structure that
        # stands still: only when every end seen lately agrees with it
        zs = [e.offset_mm for e in (recent if any(not e.moved for e in kept) else kept)]
        if max(zs) - min(zs) > c.end_confirm_mm:
            return None
        self._tentative_last = (self._frames, z)
        fused = fuse_tip(kin_arc, kin_var, s_kin + z, c.tentative_sigma_mm**2)
        return TipEstimate(fused.arc_mm, fused.source, fused.variance)

    def _static_confirmation_refused(self, group, img_var: float) -> bool:
        """Whether the static ``group`` (pending :class:`EndObservation` that agree and
        advance) must not confirm the image end, ``img_var`` being the end's variance.

        ``moving_end_veto``: a moving end kept from the last ``reinit_end_window``
        frames lies more than ``end_confirm_mm`` from the group. A dark structure just
        beyond the tip creeps forward as the void reaches into it, so its static edge
        can pass the advance test; a moving end is the far edge of what darkened since
        an earlier frame, which such a structure does not make.
        ``static_confirm_chi2``: static ends alone confirm only an offset the robot's
        depth makes likely.
        """
        c = self.config
        if c.static_confirm_majority:
            first, last = group[0].frame, group[-1].frame
            seen = sum(1 for e in self._end_pending if first <= e.frame <= last)
            if 2 * len(group) <= seen:
                return True
        z = float(np.median([e.offset_mm for e in group]))
        if c.moving_end_veto and any(
            e.moved and abs(e.offset_mm - z) > c.end_confirm_mm for e in self._end_pending
        ):
            return True
        return c.static_confirm_chi2 > 0 and self._beyond_robot(z, img_var, c.static_confirm_chi2)

    def _beyond_robot(self, z: float, img_var: float, chi2: float) -> bool:
        """Whether an image end ``z`` mm from the robot's depth (variance ``img_var``
        mm^2) lies outside the robot's ``chi2`` interval: its depth error
        (``sigma_depth_mm``), the end's and the frame-to-frame depth noise."""
        c = self.config
        return z * z > chi2 * (c.sigma_depth_mm**2 + img_var + c.depth_noise_mm**2)

    def _fuse_end(self, end, s_kin: float) -> TipEstimate:
        """Fuse the artifact end with the filtered depth offset into the tip's estimate."""
        c = self.config
        f = self._filter
        x, P = f.x, f.P
        # the offset and its variance as floats (the same sums, in Python floats)
        p_b = float(P[_B, _B])
        kin_arc = s_kin + float(x[_B])
        kin_var = p_b + c.depth_noise_mm**2
        if end is None:
            tentative = self._tentative_tip(kin_arc, kin_var, s_kin)
            if tentative is not None:
                return tentative
            return TipEstimate(
                kin_arc, tip_source_for_weight(1.0 - p_b / c.sigma_depth_mm**2), kin_var
            )
        img_arc = end.arc_mm - c.void_tip_offset_mm
        img_var = end.sigma_mm**2
        z = img_arc - s_kin
        # never further from the robot's own depth than its uncertainty allows
        if self._beyond_robot(z, img_var, CHI2_999[1]):
            return TipEstimate(kin_arc, TipSource.KINEMATICS, kin_var)
        if not self._end_confirmed:
            # the image end moves the tip only once several frames agree on it and it
            # advances with the robot's depth (a dark structure beyond the tip does not)
            self._end_pending = [
                e for e in self._end_pending if e.frame >= self._frames - c.reinit_end_window
            ]
            self._end_pending.append(
                EndObservation(self._frames, z, end.arc_mm, s_kin, end.moved, end.contrast, img_var)
            )
            group = None
            if end.moved and c.confirm_moved_end_after < c.confirm_end_after:
                # ends the motion confirmed: no structure that stands still made them
                moved = [e for e in self._end_pending if e.moved]
                group = _agree_and_advance(moved, c.confirm_moved_end_after, c.end_confirm_mm)
            if group is None:
                group = _agree_and_advance(self._end_pending, c.confirm_end_after, c.end_confirm_mm)
                if group is not None and self._static_confirmation_refused(group, img_var):
                    group = None
            if group is None or group[-1].frame != self._frames:
                tentative = self._tentative_tip(kin_arc, kin_var, s_kin)
                return tentative or TipEstimate(kin_arc, TipSource.KINEMATICS, kin_var)
            z = float(np.median([e.offset_mm for e in group]))
            self._end_confirmed = True
            self._static_ends.clear()
        r_b = img_var + c.depth_noise_mm**2
        gate = f.gated_update_component(_B, z, r_b, CHI2_999[1])
        if not gate.accepted:
            # consistent rejections: the filtered offset is what is wrong, restart it;
            # only with ends that advance with the robot's depth (a dark structure
            # beyond the tip makes a stationary 'end')
            recent = [
                e for e in self._end_rejected if e.frame >= self._frames - c.reinit_end_window
            ]
            recent.append(
                EndObservation(self._frames, z, end.arc_mm, s_kin, end.moved, end.contrast, img_var)
            )
            self._end_rejected = recent
            group = _agree_and_advance(recent, c.reinit_end_after, c.end_confirm_mm)
            if (group is None or group[-1].frame != self._frames) and (
                end.moved and c.reinit_moved_end_after > 0
            ):
                moved = [e for e in recent if e.moved]
                group = _agree_and_advance(moved, c.reinit_moved_end_after, c.end_confirm_mm)
            if group is None or group[-1].frame != self._frames:
                return TipEstimate(kin_arc, TipSource.KINEMATICS, kin_var)
            recent = group
            x_new, P_new = f.x, f.P
            x_new[_B] = float(np.median([e.offset_mm for e in recent]))
            P_new[_B, :] = 0.0
            P_new[:, _B] = 0.0
            P_new[_B, _B] = r_b * c.reinit_inflation
            f.reset(x_new, P_new)
            self._end_rejected = []
            var = float(P_new[_B, _B]) + c.depth_noise_mm**2
            return TipEstimate(s_kin + x_new[_B], TipSource.IMAGE, var)
        self._end_rejected = []
        fused = fuse_tip(kin_arc, kin_var, img_arc, img_var)
        return TipEstimate(fused.arc_mm, fused.source, fused.variance)


def _lines_inside(band: StraightBand, shape: ArcShape, rows: np.ndarray) -> bool:
    """Whether :func:`_along_lines` applies: a straight band inside the frame, a straight
    ``shape`` and at least two equally spaced ``rows`` (indices)."""
    return band.is_straight and shape.kappa == 0.0 and band.all_inside and len(rows) >= 2


def _along_lines(
    band: StraightBand,
    values: np.ndarray,
    y_fit: np.ndarray,
    first_offset: float,
    offset_step: float,
    n_offsets: int,
    rows: np.ndarray,
) -> np.ndarray:
    """:meth:`NeedleTracker._along` of a straight band along a straight fit, at the
    equally spaced offsets ``first_offset + k offset_step`` (k < n_offsets, mm) and the
    equally spaced ``rows`` (R',): the fit's lateral offset ``y_fit`` (R,) is affine in
    the row, so the samples are one affine image of ``values`` (R, C) float32.

    One ``cv2.warpAffine``: whole rows (no blend between rows), linear across the
    columns at 1/32 column; NaN where a neighbour lies outside the band. (R', K) float32.
    """
    r0, every = int(rows[0]), int(rows[1] - rows[0])
    dy = band.step_y
    # Python floats (the same IEEE arithmetic as numpy's scalars, with less overhead)
    y_first, y_last, y_r0 = float(y_fit[0]), float(y_fit[-1]), float(y_fit[r0])
    per_row = (y_last - y_first) / max(len(y_fit) - 1, 1)
    m = np.array(
        [
            [offset_step / dy, every * per_row / dy, (y_r0 + first_offset - float(band.y[0])) / dy],
            [0.0, float(every), float(r0)],
        ]
    )
    # positional arguments (dst, flags, borderMode, borderValue): parsed faster
    return cv2.warpAffine(
        values,
        m,
        (n_offsets, len(rows)),
        None,
        cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        cv2.BORDER_CONSTANT,
        _NAN,
    )


def _tip_band_affine(
    band: StraightBand, s_first: float, step_s: float, y_first: float, step_y: float
) -> np.ndarray:
    """(2, 3) frame pixel (column, row) of the strip (column, row) indices of the short
    straight band along ``band``'s line with rows ``s_first + i step_s`` and columns
    ``y_first + j step_y`` (mm): what ``StraightBand(...)._pixel_affine`` of that band
    gives (the same pose and float operations), without building the band."""
    sr, sc = band.geometry.pixel_spacing
    u0, v0, tu, tv = band.shape.pose_plane(band.reference, s_first)
    return np.array(
        [
            [-tv * step_y / sc, tu * step_s / sc, (u0 - y_first * tv) / sc],
            [tu * step_y / sr, tv * step_s / sr, (v0 + y_first * tu) / sr],
        ]
    )


def _tip_lines(
    strip: np.ndarray,
    y_det_first: float,
    per_row: float,
    y_first: float,
    step_y: float,
    first_offset: float,
    offset_step: float,
    n_offsets: int,
) -> np.ndarray:
    """:func:`_along_lines` of the tip band's ``strip`` (R, C) float32 on every row, from
    floats: the detection lies ``y_det_first + i per_row`` mm beside the band's line on
    row ``i``, the strip's columns at ``y_first + j step_y`` mm; the offsets are
    ``first_offset + k offset_step`` (k < n_offsets, mm). The same matrix (the same
    float operations, ``every`` 1 and ``r0`` 0) and warp, without the band. (R, K) float32.
    """
    m = np.array(
        [
            [
                offset_step / step_y,
                per_row / step_y,
                (y_det_first + first_offset - y_first) / step_y,
            ],
            [0.0, 1.0, 0.0],
        ]
    )
    return cv2.warpAffine(
        strip,
        m,
        (n_offsets, strip.shape[0]),
        None,
        cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        cv2.BORDER_CONSTANT,
        _NAN,
    )


def _local_points(band: StraightBand, rows, cols) -> tuple[np.ndarray, np.ndarray | None]:
    """Reference coordinates (N, 2) mm of strip positions ``rows``, ``cols`` (N,) and, for
    a straight band, the same points as homogeneous rows (3, N) (x, y, 1), which the
    line Hough and the line fit use as they are (else None); the (N, 2) is then a view."""
    if band.is_straight:
        local_h = band.to_local_h(rows, cols)
        return local_h[:2].T, local_h
    return band.to_local(rows, cols), None


def _column_extreme(ufunc, values: np.ndarray, start: int, stop: int) -> np.ndarray:
    """``values[:, start:stop].min(axis=1)`` (``ufunc`` np.minimum) or ``.max(axis=1)``
    (np.maximum) of a few columns, (R,): one element-wise call per column instead of a
    reduction along the short axis, which numpy runs as one short loop per row (several
    times slower here); the same values (a minimum or maximum does not round, NaN
    propagates either way)."""
    if stop - start < 2:
        return ufunc.reduce(values[:, start:stop], axis=1)
    out = ufunc(values[:, start], values[:, start + 1])
    for j in range(start + 2, stop):
        ufunc(out, values[:, j], out=out)
    return out


def _median_of_floats(values: list[float]) -> float:
    """``stats.percentile(values, 50.0)`` of a short list of floats (up to 16, the size
    that :func:`stats.percentile_list` sorts as a Python list) without the array round
    trip: the same sort, ranks and interpolation; longer lists go to ``percentile``."""
    if len(values) > 16:
        return percentile(np.array(values), 50.0)
    part = sorted(values)
    last = len(part) - 1
    pos = 50.0 * last / 100.0
    lo = min(int(pos), last)
    t = pos - lo
    x0 = part[lo]
    if t == 0.0:
        return x0
    x1 = part[min(lo + 1, last)]
    d = x1 - x0
    return x1 - d * (1.0 - t) if t >= 0.5 else x0 + d * t


def _edge_cuts(
    prof: np.ndarray, floor: np.ndarray, side_lv: np.ndarray, mid: int, step: float
) -> tuple[np.ndarray, np.ndarray]:
    """The void's width and centre offset (R,) mm in each row of the edge profile
    ``prof`` (R, K) of :meth:`NeedleTracker._refine_on_edges` (columns ``step`` mm
    apart, ``mid`` the centre's): from the centre column ``mid`` walk outward on each
    side to the first sample at or above half-way between the row's ``floor`` and that
    side's level (``side_lv`` (2 R,): the left rows' levels, then the right rows'),
    interpolated linearly; NaN where a side has no such sample.

    Both sides at once (left rows first), the samples before and at each cut by flat
    indices; the same floats as the per-side cuts (argmax's positive index is always a
    found cut, right - left equals -left + right), tested against them.
    """
    n = len(floor)
    left, right = prof[:, mid::-1], prof[:, mid:]
    width_lr = max(left.shape[1], right.shape[1])
    if left.shape[1] == right.shape[1]:
        seg = np.concatenate((left, right), dtype=np.float64)  # one copy
    else:
        seg = np.full((2 * n, width_lr), np.nan)  # NaN: never at or above a level
        seg[:n, : left.shape[1]] = left
        seg[n:, : right.shape[1]] = right
    # 0.5 (floor + level) of both sides: floor + side_lv as (2, R), by broadcasting
    level = floor + side_lv.reshape(2, n)
    level *= 0.5
    level = level.reshape(2 * n)
    # the first sample at or above the level, or 0 when none is
    first = (seg >= level[:, None]).argmax(axis=1)
    found = first > 0
    row_start = np.arange(0, 2 * n * width_lr, width_lr)
    at = np.maximum(first, 1)  # j1, the sample at the cut
    at += row_start
    flat = seg.ravel()
    b = flat[at]
    at -= 1
    a = flat[at]
    frac = level - a
    frac /= np.maximum(b - a, 1e-12)
    # clip(0, 1) (NaN stays NaN) without the wrapper
    np.maximum(frac, 0.0, out=frac)
    np.minimum(frac, 1.0, out=frac)
    at -= row_start  # j1 - 1
    frac += at
    frac *= step
    cut = np.where(found, frac, np.nan)
    # the right cut less the (negated) left one, and their mean
    width = cut[n:] + cut[:n]
    centre_off = cut[n:] - cut[:n]
    centre_off *= 0.5
    return width, centre_off


def _band_rows(band: StraightBand, s_lo: float, s_hi: float, every: int = 1) -> np.ndarray:
    """Indices (R',) of the band rows with ``s_lo <= s <= s_hi`` whose index is a multiple
    of ``every``, ascending (the band's ``s`` is sorted)."""
    every = max(int(every), 1)
    s = band.s
    if math.isfinite(s_hi) and math.isfinite(float(s[-1])):
        # both ends by one search: the count of s <= s_hi (side "right") is the count
        # of s < the next float above s_hi (side "left"), for finite s and s_hi
        first, stop = s.searchsorted((s_lo, math.nextafter(s_hi, math.inf))).tolist()
    else:
        first = int(s.searchsorted(s_lo, side="left"))
        stop = int(s.searchsorted(s_hi, side="right"))
    return np.arange(-(-first // every) * every, stop, every)


def _centreline(
    image: np.ndarray,
    band: StraightBand,
    centre_l: np.ndarray,
    tang_l: np.ndarray,
    y_det: np.ndarray,
    step: float,
) -> np.ndarray:
    """``image``'s intensity (M,) along the detection, as :meth:`NeedleTracker._tip_profile`
    reads the centreline: the mean of three bilinear samples ``step`` mm apart across it.

    The detection lies ``y_det`` (M,) mm beside the band's curve, whose points and
    tangents in the band's reference frame are ``centre_l``, ``tang_l`` (M, 2).
    NaN outside the frame.
    """
    ref = band.reference
    tx, ty = float(ref.tangent[0]), float(ref.tangent[1])
    rot_t = np.array([[tx, ty], [-ty, tx]])
    centre = centre_l @ rot_t + ref.point
    tang = tang_l @ rot_t
    lateral = y_det[:, None] + np.array([-step, 0.0, step])
    sr, sc = band.geometry.pixel_spacing
    cols = ((centre[:, 0:1] - lateral * tang[:, 1:2]) / sc).astype(np.float32)
    rows = ((centre[:, 1:2] + lateral * tang[:, 0:1]) / sr).astype(np.float32)
    v = cv2.remap(
        image, cols, rows, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan
    )
    return ((v[:, 0] + v[:, 1] + v[:, 2]) / 3.0).astype(np.float64)


def _agree_and_advance(
    ends: list[EndObservation], count: int, tolerance_mm: float
) -> list[EndObservation] | None:
    """The ends that agree and advance with depth, or None.

    Among ``ends``, the largest group whose offsets (image minus robot arc length)
    agree within ``tolerance_mm`` must hold ``count`` members and advance: the
    least-squares slope of its image ends against the robot's arc length is at least
    0.6 over at least 1 mm of insertion (a real tip moves with the insertion, a dark
    structure's edge stays put).
    """
    if len(ends) < count:
        return None
    zs = np.array([e.offset_mm for e in ends])
    best = max(
        (
            [e for e, z in zip(ends, zs, strict=True) if abs(z - z0) <= 0.5 * tolerance_mm]
            for z0 in zs
        ),
        key=len,
    )
    if len(best) < count:
        return None
    arc = np.array([e.end_arc_mm for e in best])
    robot = np.array([e.robot_arc_mm for e in best])
    if float(robot.max() - robot.min()) < 1.0:
        return None
    d = robot - robot.mean()
    slope = float(d @ (arc - arc.mean()) / (d @ d))
    return best if slope >= 0.6 else None


def track_sequence(
    sequence: TrackingSequence, config: TrackerConfig | None = None
) -> list[TrackResult]:
    """Run a fresh :class:`NeedleTracker` over every frame of ``sequence``, in order."""
    tracker = NeedleTracker(sequence.kinematics, config)
    return [tracker.step(frame) for frame in sequence.frames()]
