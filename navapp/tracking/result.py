"""What the tracker returns for one frame (shared by the tracker, CLI, evaluator and GUI)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from navapp.sequence import ResultRow
from navapp.tracking.frozen import build_frozen

__all__ = ["Z_95", "NeedleModel", "TipSource", "TrackResult", "TrackStatus"]

#: Standard normal 97.5 % point: a reported 1-sigma times this is a two-sided 95 %
#: interval (``TrackResult.tip_sigma_along_mm`` / ``tip_sigma_lateral_mm``).
Z_95 = 1.959963984540054


class TrackStatus(StrEnum):
    """Per-frame outcome, as written in results.csv."""

    TRACKED = "tracked"  # a trustworthy detection in this frame updated the filter
    PREDICTED = "predicted"  # no trustworthy detection; the row carries the filter's prediction
    LOST = "lost"  # nothing to report


class TipSource(StrEnum):
    """Which evidence placed the tip along the needle model."""

    KINEMATICS = "kinematics"  # the robot's insertion depth alone
    IMAGE = "image"  # the end of the artifact seen in the image
    FUSED = "fused"  # both, weighted by their uncertainties


@dataclass(frozen=True)
class NeedleModel:
    """A needle shape in one frame's pixel grid.

    ``kind`` is ``"line"`` with ``params = (rho_px, theta_deg)`` (the normal form
    ``col * cos(theta) + row * sin(theta) = rho``, as the thesis' SHT) or ``"arc"`` with
    ``params = (a_px, b_px, r_px)`` (centre column, centre row, radius). Pixel units
    are the frame's own columns and rows.
    """

    kind: str
    params: tuple[float, ...]

    def __post_init__(self) -> None:
        expected = {"line": 2, "arc": 3}.get(self.kind)
        if expected is None:
            raise ValueError(f"needle model kind must be 'line' or 'arc', got {self.kind!r}")
        if len(self.params) != expected:
            raise ValueError(
                f"a {self.kind} model has {expected} parameters, got {len(self.params)}"
            )
        object.__setattr__(self, "params", tuple(map(float, self.params)))

    @classmethod
    def of_floats(cls, kind: str, params: tuple[float, ...]) -> NeedleModel:
        """The model ``NeedleModel(kind, params)`` for a caller that already holds a valid
        ``kind`` and a tuple of Python floats of its size (:meth:`ArcShape.to_model`):
        the same fields without checking and converting them again (the tracker makes
        three models per frame; :func:`build_frozen`)."""
        return build_frozen(cls, kind=kind, params=params)


@dataclass(frozen=True, eq=False)
class TrackResult:
    """The tracker's answer for one frame.

    Attributes:
        instance: the frame's InstanceNumber.
        status: see :class:`TrackStatus`.
        tip_lps: (3,) tip in LPS mm (None when lost).
        tip_pixel: (2,) tip as (column, row), fractional (None when lost).
        direction_lps: (3,) unit needle direction at the tip, LPS (None when lost).
        model: the filter's estimate after this frame (None when lost).
        detection: the raw detection in this frame, before the filter (None when none).
        prediction: the filter's prediction for this frame, before the update.
        tip_source: which evidence placed the tip.
        insertion_depth_mm: the robot's reported depth used for this frame.
        time_ms: processing time of :meth:`NeedleTracker.step`, reading the file excluded.
        detection_tip_pixel: (2,) the tip along this frame's raw detection, at the
            same arc length as the filtered tip (None without a detection).
        tip_sigma_along_mm: one standard deviation (mm) of the tip along the needle:
            the robot's depth error while only the kinematics place it, the image
            end's once it is seen (None when lost). A tip placed by the robot's depth
            alone is worth millimetres even when the line is ``tracked``.
        tip_sigma_lateral_mm: one standard deviation (mm) of the tip across the
            needle in the frame's plane, from the filter's shape covariance and
            never below the newest accepted detection's alone (None when lost).
    """

    instance: int
    status: TrackStatus
    tip_lps: np.ndarray | None
    tip_pixel: np.ndarray | None
    direction_lps: np.ndarray | None
    model: NeedleModel | None
    detection: NeedleModel | None
    prediction: NeedleModel | None
    tip_source: TipSource
    insertion_depth_mm: float
    time_ms: float
    detection_tip_pixel: np.ndarray | None = None
    tip_sigma_along_mm: float | None = None
    tip_sigma_lateral_mm: float | None = None

    @classmethod
    def of(
        cls,
        instance: int,
        status: TrackStatus,
        tip_lps: np.ndarray | None,
        tip_pixel: np.ndarray | None,
        direction_lps: np.ndarray | None,
        model: NeedleModel | None,
        detection: NeedleModel | None,
        prediction: NeedleModel | None,
        tip_source: TipSource,
        insertion_depth_mm: float,
        time_ms: float,
        detection_tip_pixel: np.ndarray | None = None,
        tip_sigma_along_mm: float | None = None,
        tip_sigma_lateral_mm: float | None = None,
    ) -> TrackResult:
        """``TrackResult(...)`` of the same arguments without ``__init__``
        (:func:`build_frozen`; the tracker's per-frame result)."""
        return build_frozen(
            cls,
            instance=instance,
            status=status,
            tip_lps=tip_lps,
            tip_pixel=tip_pixel,
            direction_lps=direction_lps,
            model=model,
            detection=detection,
            prediction=prediction,
            tip_source=tip_source,
            insertion_depth_mm=insertion_depth_mm,
            time_ms=time_ms,
            detection_tip_pixel=detection_tip_pixel,
            tip_sigma_along_mm=tip_sigma_along_mm,
            tip_sigma_lateral_mm=tip_sigma_lateral_mm,
        )

    def to_row(self) -> ResultRow:
        """The results.csv row of this frame."""
        return ResultRow(
            self.instance,
            self.status.value,
            self.tip_lps,
            self.tip_pixel,
            self.direction_lps,
            self.time_ms,
        )
