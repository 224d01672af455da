"""navapp.tracking: real-time needle tracking in 2D MR frames (thesis chapter 3).

Public API::

    from navapp.tracking import NeedleTracker, TrackerConfig, track_sequence
    tracker = NeedleTracker(kinematics)          # navapp.sequence.Kinematics
    result = tracker.step(frame)                 # navapp.sequence.Frame -> TrackResult
    results = track_sequence(TrackingSequence.open(folder))

The stages are importable on their own: :mod:`~navapp.tracking.prior`,
:mod:`~navapp.tracking.roi`, :mod:`~navapp.tracking.segmentation`,
:mod:`~navapp.tracking.hough`, :mod:`~navapp.tracking.tip`,
:mod:`~navapp.tracking.kalman`, with the shape model in :mod:`~navapp.tracking.curve`.
"""

from navapp.tracking.result import NeedleModel, TipSource, TrackResult, TrackStatus
from navapp.tracking.tracker import NeedleTracker, TrackerConfig, track_sequence

__all__ = [
    "NeedleModel",
    "NeedleTracker",
    "TipSource",
    "TrackResult",
    "TrackStatus",
    "TrackerConfig",
    "track_sequence",
]
