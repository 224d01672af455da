"""The image end on the thesis' blurred, noise-free images when the robot's kinematics are wrong.

There the moving end never qualifies (the blurred needle darkens its tail far less than
the white halo of the compositing brightens the tissue ahead of it; the step found is
the halo's front, whose darkened stretch fails the length test), so once a frame to
compare with exists only the static ends can confirm the image end: they keep counting
when the moving end finds nothing (``static_end_without_motion``). Without that the
tip follows the robot's depth, wrong by ~3 mm on seeds 2 and 3.
"""

from __future__ import annotations

import numpy as np
import pytest

from navapp.tracking import NeedleTracker
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.tracker import TrackerConfig


def _run(sim, config: TrackerConfig) -> tuple[int | None, int, float, int]:
    """(frame the image end was confirmed or None, moving ends among the confirming
    frames' pending ends, tip RMSE mm over frames 10.., the newest frame that gave an
    image end before the confirmation, 0 if none)."""
    tracker = NeedleTracker(sim.kinematics, config)
    confirmed, moved, errors = None, 0, []
    for frame, truth in zip(sim.frames, sim.truth.frames, strict=True):
        r = tracker.step(frame)
        if confirmed is None and tracker._end_confirmed:
            confirmed = frame.instance
            moved = sum(bool(e.moved) for e in tracker._end_pending)
        if frame.instance >= 10:
            errors.append(float(np.linalg.norm(r.tip_lps - truth.tip)))
    rmse = float(np.sqrt(np.mean(np.square(errors))))
    return confirmed, moved, rmse, max((e.frame for e in tracker._end_pending), default=0)


@pytest.mark.parametrize(
    ("seed", "rmse_on", "rmse_off"),
    # measured (frames 10-30): seed 2 0.315 / 2.513 mm, seed 3 0.248 / 3.235 mm
    [(2, 0.33, 2.45), (3, 0.27, 3.15)],
)
def test_static_ends_confirm_the_image_end_when_no_moving_end_is_found(seed, rmse_on, rmse_off):
    sim = simulate_sequence(SimulationConfig(kinematic_errors=True, seed=seed, frames=30))
    on = _run(sim, TrackerConfig())
    # without the strong static ends' tentative pull either (strong_end_contrast), which
    # would use the first four frames' ends for twelve frames more
    off = _run(sim, TrackerConfig(static_end_without_motion=False, strong_end_contrast=0.0))
    # measured: confirmed at frame 6 (seed 2) and 8 (seed 3), by static ends only
    assert on[0] is not None and on[0] <= 8
    assert on[1] == 0
    assert on[2] < rmse_on
    assert off[0] is None
    assert off[2] > rmse_off
    # only moving ends count there once a frame to compare with exists (frame 5 on),
    # and none was found: the last image end is from the first four frames
    assert 1 <= off[3] <= 4
