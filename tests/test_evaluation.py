"""The evaluator: tip and model errors against truth, statuses, figures."""

import math

import numpy as np
import pytest

from navapp.sequence import ResultRow, TrackingSequence, write_results
from navapp.tracking.evaluation import (
    evaluate,
    fit_circle,
    fit_line,
    format_report,
    model_error,
    true_models,
    write_plots,
)
from navapp.tracking.result import NeedleModel, TipSource, TrackResult, TrackStatus
from navapp.tracking.simulator import SimulationConfig, simulate_sequence


@pytest.fixture(scope="module")
def straight(tmp_path_factory):
    sim = simulate_sequence(SimulationConfig(frames=12, invisible_fraction=0.2, seed=2))
    folder = sim.write(tmp_path_factory.mktemp("straight") / "seq")
    return sim, TrackingSequence.open(folder)


@pytest.fixture(scope="module")
def curved(tmp_path_factory):
    sim = simulate_sequence(SimulationConfig(frames=8, curved=True, oblique_deg=25.0))
    folder = sim.write(tmp_path_factory.mktemp("curved") / "seq")
    return sim, TrackingSequence.open(folder)


def test_fit_line_and_circle_recover_exact_models():
    t = np.linspace(0, 50, 20)
    pts = np.column_stack([10 + t * math.cos(0.7), 20 + t * math.sin(0.7)])
    rho, theta = fit_line(pts).params
    assert theta == pytest.approx(math.degrees(0.7) + 90.0)
    assert 10 * math.cos(math.radians(theta)) + 20 * math.sin(math.radians(theta)) == (
        pytest.approx(rho)
    )
    phi = np.linspace(0.2, 0.5, 30)
    arc = np.column_stack([-200 + 600 * np.cos(phi), 40 + 600 * np.sin(phi)])
    a, b, r = fit_circle(arc).params
    assert (a, b, r) == (
        pytest.approx(-200, abs=1e-6),
        pytest.approx(40, abs=1e-6),
        pytest.approx(600),
    )


def test_line_errors_are_taken_modulo_180_degrees():
    truth = NeedleModel("line", (10.0, 179.0))
    same = NeedleModel("line", (-10.0, -1.0))
    assert model_error(same, truth) == (pytest.approx(0.0), pytest.approx(0.0))
    off = NeedleModel("line", (-12.0, 1.0))  # theta 181 with rho 12
    d_rho, d_theta = model_error(off, truth)
    assert d_rho == pytest.approx(2.0) and d_theta == pytest.approx(2.0)
    with pytest.raises(ValueError):
        model_error(NeedleModel("arc", (0, 0, 1)), truth)


def test_true_models_match_the_simulators_models(straight, curved):
    for sim, seq in (straight, curved):
        models = true_models(seq)
        assert set(models) == set(seq.instances)
        for m in models.values():
            errs = model_error(m, sim.true_model)
            assert max(abs(e) for e in errs) < 1e-3


def _results_from_truth(sim, seq, tip_offset_mm, status_of=lambda tf: "tracked", model_delta=None):
    """TrackResults whose tip is the truth moved by ``tip_offset_mm`` along the row direction."""
    g = sim.frames[0].geometry
    out = []
    for tf in sim.truth.frames:
        status = TrackStatus(status_of(tf))
        tip = tf.tip + tip_offset_mm * g.row_direction
        px = g.patient_to_pixel(tip)[0][0]
        model = sim.true_model
        detection = None
        if model_delta is not None:
            detection = NeedleModel(
                model.kind, tuple(p + d for p, d in zip(model.params, model_delta, strict=True))
            )
            model = NeedleModel(
                model.kind, tuple(p + d / 2 for p, d in zip(model.params, model_delta, strict=True))
            )
        out.append(
            TrackResult(
                tf.instance,
                status,
                tip,
                px,
                tf.direction,
                model,
                detection,
                model,
                TipSource.KINEMATICS,
                seq.kinematics.depth_at(tf.instance),
                1.0 + tf.instance,
            )
        )
    return out


def test_tip_errors_statuses_and_times(straight):
    sim, seq = straight
    hidden = {tf.instance for tf in sim.truth.frames if not tf.visible}
    assert hidden
    results = _results_from_truth(
        sim,
        seq,
        0.5,
        status_of=lambda tf: "tracked" if tf.instance != 1 else "predicted",
        model_delta=(2.0, 1.0),
    )
    report = evaluate(seq, results)
    assert report.tip_rmse_mm == pytest.approx(0.5)
    assert report.tip_p95_mm == pytest.approx(0.5) and report.tip_max_mm == pytest.approx(0.5)
    # the offset along the frame's rows splits into along/across the 40-degree needle
    assert report.tip_along_mean_mm == pytest.approx(0.5 * math.cos(math.radians(40)))
    assert report.tip_lateral_rmse_mm == pytest.approx(0.5 * math.sin(math.radians(40)))
    assert report.tip_frames == 12 - len(hidden)
    assert report.invisible_frames == len(hidden)
    # every hidden frame was (wrongly) reported tracked
    assert report.invisible_tracked == len(hidden)
    assert report.status_counts == {"tracked": 11, "predicted": 1, "lost": 0}
    assert report.median_time_ms == pytest.approx(np.median([1.0 + i for i in range(1, 13)]))
    rho, theta = report.parameters
    assert rho.detection_rms == pytest.approx(2.0, abs=1e-3) and rho.filter_rms == pytest.approx(
        1.0, abs=1e-3
    )
    assert theta.detection_rms == pytest.approx(1.0, abs=1e-3)
    assert rho.to_dict()["detection_rms_mm"] == pytest.approx(2.0 * 0.352, abs=1e-3)
    f = report.frames[0]
    assert f.tip_error_px == (pytest.approx(0.5 / 0.352, abs=1e-4), pytest.approx(0.0, abs=1e-4))
    text = format_report(report)
    assert "RMSE 0.500 mm" in text and f"reported tracked: {len(hidden)}" in text


def test_results_csv_scores_tips_and_counts_missing_rows_as_lost(straight, tmp_path):
    sim, seq = straight
    results = _results_from_truth(
        sim, seq, 1.0, status_of=lambda tf: "tracked" if tf.visible else "lost"
    )
    rows = [r.to_row() for r in results[1:]]  # the first frame has no row
    rows = [
        r if r.status != "lost" else ResultRow(r.instance, "lost", None, None, None, r.time_ms)
        for r in rows
    ]
    path = write_results(tmp_path / "results.csv", rows)
    from navapp.sequence import read_results

    report = evaluate(seq, read_results(path))
    assert report.tip_rmse_mm == pytest.approx(1.0, abs=1e-4)
    assert report.invisible_tracked == 0
    assert report.status_counts["lost"] == report.invisible_frames + 1
    assert report.visible_lost == 1
    assert all(p.detection_frames == 0 for p in report.parameters)
    assert "carries tips only" in format_report(report)


def test_curved_parameters_on_an_oblique_plane(curved):
    sim, seq = curved
    results = _results_from_truth(sim, seq, 0.0, model_delta=(4.0, -2.0, 10.0))
    report = evaluate(seq, results)
    assert report.model_kind == "arc"
    assert report.tip_rmse_mm == pytest.approx(0.0, abs=1e-6)
    a, b, r = report.parameters
    assert (a.detection_rms, b.detection_rms, r.detection_rms) == (
        pytest.approx(4.0, abs=1e-3),
        pytest.approx(2.0, abs=1e-3),
        pytest.approx(10.0, abs=1e-3),
    )
    assert r.filter_rms == pytest.approx(5.0, abs=1e-3)


def test_unknown_instance_is_an_input_error(straight):
    from navapp.errors import InputError

    _, seq = straight
    bad = [ResultRow(99, "lost", None, None, None, 0.0)]
    with pytest.raises(InputError, match="instance 99"):
        evaluate(seq, bad)


def test_plots_are_written_as_pngs(straight, curved, tmp_path):
    for sim, seq in (straight, curved):
        results = _results_from_truth(
            sim, seq, 0.3, model_delta=(1.0,) * len(sim.true_model.params)
        )
        if sim is curved[0]:  # results carrying the tracker's uncertainty add a figure
            from dataclasses import replace

            results = [
                replace(r, tip_sigma_along_mm=0.2, tip_sigma_lateral_mm=0.1) for r in results
            ]
        report = evaluate(seq, results)
        out = tmp_path / sim.true_model.kind
        written = write_plots(report, out)
        names = {p.name for p in written}
        expected = {"tip_error_scatter.png", "tip_error_frames.png", "time_vs_depth.png"}
        if sim is curved[0]:
            expected.add("tip_along_interval.png")
        expected |= (
            {"error_rho_px.png", "error_theta_deg.png"}
            if sim.true_model.kind == "line"
            else {"error_a_px.png", "error_b_px.png", "error_r_px.png"}
        )
        assert names == expected
        for p in written:
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and p.stat().st_size > 5000


def test_overlays_show_prediction_detection_and_estimate(curved, tmp_path):
    from navapp.tracking.evaluation import write_overlays

    sim, seq = curved
    results = _results_from_truth(sim, seq, 0.2, model_delta=(3.0, 3.0, 5.0))
    written = write_overlays(seq, results, tmp_path)
    assert [p.name for p in written] == ["overlay_0003.png", "overlay_0008.png"]
    for p in written:
        assert p.read_bytes()[:4] == b"\x89PNG" and p.stat().st_size > 20000


@pytest.fixture(scope="module")
def depth_biased(tmp_path_factory):
    """A straight sequence whose robot reports its depth 1.5 mm too long, nothing else."""
    cfg = SimulationConfig(
        frames=12,
        seed=4,
        kinematic_errors=True,
        entry_error_mm=0.0,
        direction_error_deg=0.0,
        depth_bias_mm=1.5,
        depth_scale_error=0.0,
        depth_noise_mm=0.0,
    )
    sim = simulate_sequence(cfg)
    return sim, TrackingSequence.open(sim.write(tmp_path_factory.mktemp("biased") / "seq"))


def test_confident_errors_count_tracked_frames_over_2_mm_and_their_longest_run(depth_biased):
    sim, seq = depth_biased
    wrong = {3, 4, 5, 6, 9, 11}  # instances 1-based; 11 is only predicted
    results = []
    for r in _results_from_truth(sim, seq, 0.5):
        if r.instance in wrong:
            g = sim.frames[0].geometry
            tip = r.tip_lps + 2.5 * g.row_direction  # 3.0 mm off in all
            status = TrackStatus.PREDICTED if r.instance == 11 else r.status
            r = _moved(r, tip, status, g)
        results.append(r)
    report = evaluate(seq, results)
    assert report.confident_error_frames == 5
    assert report.confident_error_longest == 4
    assert report.tip_max_mm == pytest.approx(3.0)
    # the robot alone is off by exactly its depth bias, along the needle
    assert report.robot_tip_rmse_mm == pytest.approx(1.5, abs=1e-6)
    assert all(f.robot_tip_error_mm == pytest.approx(1.5, abs=1e-6) for f in report.frames)
    text = format_report(report)
    assert "more than 2 mm off: 5 (longest run 4)" in text
    assert "the robot alone" in text and "RMSE 1.500 mm" in text
    d = report.to_dict()
    assert d["confident_error_frames"] == 5 and d["robot_tip_rmse_mm"] == pytest.approx(1.5)


def _moved(result, tip, status, geometry):
    """``result`` with its tip at ``tip`` (LPS mm) and ``status``."""
    from dataclasses import replace

    return replace(
        result, status=status, tip_lps=tip, tip_pixel=geometry.patient_to_pixel(tip)[0][0]
    )


def test_no_confident_error_when_every_tip_is_close(straight):
    sim, seq = straight
    report = evaluate(seq, _results_from_truth(sim, seq, 1.9))
    assert report.confident_error_frames == 0 and report.confident_error_longest == 0


def test_coverage_of_the_reported_uncertainty(depth_biased):
    from dataclasses import replace

    sim, seq = depth_biased
    wrong = {3, 4, 5}
    results = []
    for r in _results_from_truth(sim, seq, 0.5):
        # 0.5 mm along the rows: 0.383 mm along the 40-degree needle, 0.321 across;
        # odd instances claim 0.1 mm along (1.96 sigma = 0.196: not covered)
        sigma_along, sigma_lateral = (0.1 if r.instance % 2 else 1.0), 1.0
        if r.instance in wrong:
            # 3.0 mm off along the rows: 2.298 along, 1.928 across; 3 and 4 warn
            # (1.96 x 1.5 = 2.94 mm), 5 does not (0.98 mm); none covers the 1.928 across
            g = sim.frames[0].geometry
            r = _moved(r, r.tip_lps + 2.5 * g.row_direction, r.status, g)
            sigma_along, sigma_lateral = (0.5 if r.instance == 5 else 1.5), 0.9
        results.append(
            replace(r, tip_sigma_along_mm=sigma_along, tip_sigma_lateral_mm=sigma_lateral)
        )
    report = evaluate(seq, results)
    visible = [f.instance for f in report.frames if f.visible]
    along_held = [i for i in visible if i in {3, 4} or (i % 2 == 0 and i not in wrong)]
    assert report.along_coverage_95 == pytest.approx(len(along_held) / len(visible))
    assert report.lateral_coverage_95 == pytest.approx((len(visible) - 3) / len(visible))
    assert report.confident_error_frames == 3 and report.confident_error_flagged == 2
    d = report.to_dict()
    assert d["along_coverage_95"] == report.along_coverage_95
    assert d["confident_error_flagged"] == 2
    assert d["frames"][0]["tip_sigma_along_mm"] == 0.1
    text = format_report(report)
    assert "of the frames tracked more than 2 mm off, 2 had a 95 % interval" in text


def test_coverage_is_unknown_for_results_csv_rows(straight):
    sim, seq = straight
    rows = [r.to_row() for r in _results_from_truth(sim, seq, 0.5)]
    report = evaluate(seq, rows)
    assert report.along_coverage_95 is None and report.lateral_coverage_95 is None
    assert "held the error along the needle in n/a" in format_report(report)
