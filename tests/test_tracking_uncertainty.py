"""The tip's reported uncertainty (``TrackResult.tip_sigma_along_mm`` and
``tip_sigma_lateral_mm``): its propagation through the shape, what each source of the
tip reports, and whether the 95 % intervals hold the real errors."""

import math

import numpy as np
import pytest
from tracking_runs import assert_same_tips_wider_intervals, track

from navapp.sequence import TrackingSequence
from navapp.tracking.curve import ArcShape
from navapp.tracking.evaluation import Z_95, evaluate
from navapp.tracking.result import TipSource, TrackStatus
from navapp.tracking.simulator import SimulationConfig, simulate_sequence
from navapp.tracking.tracker import TrackerConfig


def _lateral_by_differences(shape: ArcShape, s: float, h: float = 1e-6) -> np.ndarray:
    """d(point at s)/d(e, phi, kappa) projected on the normal at s, by central differences."""
    t = shape.tangents_local([s])[0]
    normal = np.array([-t[1], t[0]])
    out = []
    for i in range(3):
        up, down = shape.vector.copy(), shape.vector.copy()
        up[i] += h
        down[i] -= h
        diff = ArcShape.from_vector(up).points_local([s])[0]
        diff = diff - ArcShape.from_vector(down).points_local([s])[0]
        out.append(float(diff @ normal) / (2 * h))
    return np.array(out)


@pytest.mark.parametrize(
    "shape", [ArcShape(1.2, 0.3, 0.0), ArcShape(-0.5, -0.2, 1 / 180.0), ArcShape(0.0, 0.1, -0.02)]
)
def test_the_lateral_jacobian_matches_finite_differences(shape):
    for s in (0.0, 12.0, 60.0):
        assert shape.lateral_jacobian(s) == pytest.approx(
            _lateral_by_differences(shape, s), abs=1e-5
        )


def test_a_straight_needles_lateral_variance_grows_with_the_lever_arm():
    shape = ArcShape(0.0, 0.0, 0.0)
    sigma_e, sigma_phi = 0.3, math.radians(0.5)
    covariance = np.diag([sigma_e**2, sigma_phi**2, 0.0, 4.0])
    for s in (0.0, 40.0, 80.0):
        assert shape.lateral_variance(s, covariance) == pytest.approx(
            sigma_e**2 + (s * sigma_phi) ** 2
        )
    # an entry offset and an angle that compensate each other at 40 mm: no lateral error
    covariance = np.array([[1.6, -0.04, 0.0], [-0.04, 0.001, 0.0], [0.0, 0.0, 0.0]])
    assert shape.lateral_variance(40.0, covariance) == pytest.approx(0.0, abs=1e-12)


@pytest.fixture(scope="module")
def thesis_run():
    """A thesis straight sequence with the robot's kinematic errors, tracked twice: with
    the default uncertainty and with the filter's covariance alone (no void-tip offset
    error, no floor from the newest detection)."""
    sim = simulate_sequence(SimulationConfig(kinematic_errors=True, frames=60, seed=3))
    default = track(sim, TrackerConfig())
    alone = TrackerConfig(void_tip_offset_sigma_mm=0.0, lateral_sigma_from_detection=False)
    none = track(sim, alone)
    return sim, default, none


def test_each_source_reports_its_own_uncertainty(thesis_run):
    _, results, _ = thesis_run
    config = TrackerConfig()
    robot_sd = math.hypot(config.sigma_depth_mm, config.depth_noise_mm)
    late = [r for r in results[30:] if r.tip_source is not TipSource.KINEMATICS]
    assert late, "the void's end should place the tip once the needle is well in"
    assert all(r.tip_sigma_along_mm < 0.5 * robot_sd for r in late)
    # never below the void-tip offset's own error where the image placed the tip
    assert all(r.tip_sigma_along_mm > 0.5 * config.void_tip_offset_sigma_mm for r in late)
    assert all(0.0 < r.tip_sigma_lateral_mm < 1.0 for r in results if r.tip_lps is not None)
    lost = [r for r in results if r.status is TrackStatus.LOST]
    assert all(r.tip_sigma_along_mm is None and r.tip_sigma_lateral_mm is None for r in lost)


def test_the_systematic_terms_widen_the_interval_and_never_move_the_tip(thesis_run):
    _, default, none = thesis_run
    assert_same_tips_wider_intervals(default, none)
    # after many frames the filter claims more than one detection can show
    late = [(a, b) for a, b in zip(default[40:], none[40:], strict=True) if a.tip_lps is not None]
    assert any(a.tip_sigma_lateral_mm > 1.2 * b.tip_sigma_lateral_mm for a, b in late)
    image_placed = [
        (a, b) for a, b in zip(default, none, strict=True) if a.tip_source is TipSource.IMAGE
    ]
    assert image_placed
    a, b = image_placed[-1]
    assert a.tip_sigma_along_mm**2 - b.tip_sigma_along_mm**2 == pytest.approx(0.5**2, rel=0.2)


@pytest.mark.slow
def test_on_realistic_images_the_interval_holds_the_error_and_warns_of_confident_errors(
    tmp_path,
):
    # seed 15: its first 15 frames are tracked 2.2-3.2 mm too deep, at the robot's depth
    sim = simulate_sequence(SimulationConfig.realistic(seed=15))
    seq = TrackingSequence.open(sim.write(tmp_path / "seq"))
    config = TrackerConfig()
    results = track(sim, config)
    robot_sd = math.hypot(config.sigma_depth_mm, config.depth_noise_mm)
    early = results[:10]
    assert all(r.tip_source is TipSource.KINEMATICS for r in early)
    # the robot's depth alone: its depth error (and the drift since), nothing less
    assert all(r.tip_sigma_along_mm >= robot_sd for r in early)
    report = evaluate(seq, results)
    assert report.confident_error_frames >= 10
    assert report.confident_error_flagged == report.confident_error_frames
    assert report.along_coverage_95 >= 0.95
    flagged = [
        f
        for f in report.frames
        if f.tip_error_mm is not None and f.tip_error_mm > 2.0 and f.status == "tracked"
    ]
    assert all(Z_95 * f.tip_sigma_along_mm >= 2.0 for f in flagged)
