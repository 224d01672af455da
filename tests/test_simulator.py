"""The simulator: the thesis' Figure 3.6 protocol and each realism option."""

import math

import numpy as np
import pytest

from navapp.errors import InputError
from navapp.sequence import TrackingSequence
from navapp.tracking.base_images import base_image_path, load_base_image
from navapp.tracking.simulator import (
    NeedlePath,
    SimulationConfig,
    render_thesis_needle,
    simulate_sequence,
)

FEW = 4


def test_base_image_is_a_real_installed_mr_slice_resampled_to_the_thesis_grid():
    path = base_image_path()
    assert path.is_file() and path.suffix == ".dcm"
    base = load_base_image(0.352, 576, 584)
    assert base.pixels.shape == (584, 576)
    assert base.geometry.pixel_spacing == (0.352, 0.352)
    # real MR: a wide value range with tissue in most of the frame
    assert base.pixels.max() > 500
    assert np.mean(base.pixels > 50) > 0.5
    eight = base.as_8bit()
    assert eight.dtype == np.uint8 and eight.max() == 255


def test_base_image_at_native_spacing_reproduces_the_file():
    import pydicom

    ds = pydicom.dcmread(base_image_path())
    native = load_base_image(float(ds.PixelSpacing[0]), int(ds.Columns), int(ds.Rows))
    np.testing.assert_allclose(native.pixels, ds.pixel_array.astype(np.float32), atol=1e-3)
    np.testing.assert_allclose(native.geometry.origin, [float(v) for v in ds.ImagePositionPatient])


def test_thesis_painter_is_a_black_band_blurred_4_by_3():
    shape = (120, 200)
    path = NeedlePath(np.array([20.0, 60.0]), 0.0)  # horizontal needle along row 60
    canvas = render_thesis_needle(shape, path, 150.0, 4.0, (4.0, 3.0))
    assert canvas.dtype == np.uint8
    assert canvas[0, 0] == 255 and canvas[60, 16] < 250  # blur reaches a few px past the end
    centre = canvas[60, 100]
    assert 100 < centre < 200  # a 4 px line blurred with sigma 3 across never gets near black
    column = canvas[:, 100].astype(float)
    assert int(np.argmin(column)) == 60
    # sigma 3 px across the needle (rows): half-minimum half-width close to a 4-px box * N(3)
    dip = 255 - column
    half = np.flatnonzero(dip >= dip.max() / 2)
    assert 7 <= half.size <= 9
    unblurred = render_thesis_needle(shape, path, 150.0, 4.0, (0.0, 0.0))
    assert unblurred[60, 100] == 0 and unblurred[55, 100] == 255
    # flat ends: the black stops at the insertion depth (column 20 + 150), not a cap beyond it
    assert unblurred[60, 169] == 0 and unblurred[60, 171] == 255
    assert unblurred[60, 21] == 0 and unblurred[60, 19] == 255


def test_default_is_the_thesis_protocol():
    seq = simulate_sequence(SimulationConfig(frames=FEW))
    cfg = seq.config
    assert not cfg.any_realism
    assert cfg.pixel_spacing_mm == 0.352 and (cfg.columns, cfg.rows) == (576, 584)
    assert cfg.needle_diameter_mm == 1.41 and cfg.blur_sigma_px == (4.0, 3.0)
    assert SimulationConfig().frames == 220
    assert len(seq.frames) == FEW and seq.bits_stored == 8
    depths = [f.insertion_depth_mm for f in seq.kinematics.frames]
    np.testing.assert_allclose(np.diff(depths), 0.352)
    assert depths[0] == pytest.approx(80 * 0.352)
    frame = seq.frames[-1]
    assert frame.pixels.shape == (584, 576)
    assert frame.pixels.min() >= 0 and frame.pixels.max() <= 255
    # truth tip lies on the painted needle's centre, at the kinematic depth from the entry
    tip = seq.truth.frames[-1].tip
    entry = seq.kinematics.entry_point
    assert np.linalg.norm(tip - entry) == pytest.approx(depths[-1], abs=1e-6)
    _, off = frame.geometry.patient_to_pixel(tip)
    assert abs(off[0]) < 1e-9
    assert seq.truth.frames[-1].visible
    # "replace where the canvas is not white": pixels along the shaft hold blurred needle values
    mid = seq.path.point([60.0])[0]
    c, r = round(mid[0]), round(mid[1])
    assert 100 < frame.pixels[r, c] < 200


def test_replace_and_min_compositing_differ_only_where_the_needle_is():
    a = simulate_sequence(SimulationConfig(frames=1)).frames[0].pixels
    b = simulate_sequence(SimulationConfig(frames=1, compositing="min")).frames[0].pixels
    differs = a != b
    assert differs.any()
    assert differs.mean() < 0.05
    assert np.all(b <= a + 1e-6) or np.all(b[differs] <= a[differs])


def test_straight_and_curved_true_models_match_the_truth_tips():
    straight = simulate_sequence(SimulationConfig(frames=FEW))
    rho, theta = straight.true_model.params
    assert straight.true_model.kind == "line"
    assert theta == pytest.approx(130.0)  # 40 degrees insertion, normal at +90
    for tf in straight.truth.frames:
        c, r = straight.frames[0].geometry.patient_to_pixel(tf.tip)[0][0]
        t = math.radians(theta)
        assert c * math.cos(t) + r * math.sin(t) == pytest.approx(rho, abs=1e-6)
    curved = simulate_sequence(SimulationConfig(frames=FEW, curved=True))
    a, b, radius = curved.true_model.params
    assert radius == pytest.approx(200.0 / 0.352)
    for tf in curved.truth.frames:
        c, r = curved.frames[0].geometry.patient_to_pixel(tf.tip)[0][0]
        assert math.hypot(c - a, r - b) == pytest.approx(radius, abs=1e-6)
    # the curved needle leaves the entry along the insertion direction and bends away
    assert curved.kinematics.curvature is not None
    assert np.dot(curved.kinematics.curvature.bend_direction, curved.kinematics.direction) == (
        pytest.approx(0.0, abs=1e-9)
    )
    tan = curved.truth.frames[-1].direction
    assert np.degrees(np.arccos(np.dot(tan, curved.kinematics.direction))) > 5


def test_same_seed_same_frames_other_seed_other_noise():
    cfg = SimulationConfig(frames=2, noise_fraction=0.08)
    a = simulate_sequence(cfg).frames[1].pixels
    b = simulate_sequence(cfg).frames[1].pixels
    c = simulate_sequence(SimulationConfig(frames=2, noise_fraction=0.08, seed=1)).frames[1].pixels
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).mean() > 1


def test_artifact_is_a_wide_void_with_a_bright_rim():
    seq = simulate_sequence(SimulationConfig(frames=1, artifact=True))
    pix, base = seq.frames[0].pixels, load_base_image().as_8bit().astype(np.float32)
    path = seq.path
    s = 40.0
    p = path.point([s])[0]
    n = np.array([-path.direction[1], path.direction[0]])
    ratios = []
    for t in np.arange(-12, 12.5, 0.5):
        c, r = p + t * n
        ratios.append((t, pix[round(r), round(c)] / max(base[round(r), round(c)], 1)))
    inside = [q for t, q in ratios if abs(t) <= 3]
    assert max(inside) < 0.4  # the void is dark
    # void several times wider than the 4 px needle
    dark = [t for t, q in ratios if q < 0.5]
    assert max(dark) - min(dark) >= 2.2 * 4.0
    # a faint bright rim just outside the void
    rim = [q for t, q in ratios if 7 <= abs(t) <= 10]
    assert max(rim) > 1.03


def test_void_ends_short_of_or_past_the_real_tip():
    def void_end(offset):
        seq = simulate_sequence(
            SimulationConfig(frames=1, artifact=True, void_tip_offset_mm=offset)
        )
        clean = simulate_sequence(SimulationConfig(frames=1, artifact=True, void_depth=0.0))
        s = np.arange(60.0, 110.0, 0.25)
        pts = seq.path.point(s)
        ratio = np.array(
            [
                seq.frames[0].pixels[round(r), round(c)]
                / max(clean.frames[0].pixels[round(r), round(c)], 1)
                for c, r in pts
            ]
        )
        return s[np.flatnonzero(ratio < 0.6).max()]  # last dark sample, px

    depth_px = 80.0
    assert void_end(0.0) == pytest.approx(depth_px, abs=2.5)
    assert void_end(-3.0) == pytest.approx(depth_px - 3.0 / 0.352, abs=2.5)
    assert void_end(3.0) == pytest.approx(depth_px + 3.0 / 0.352, abs=2.5)


def test_gaps_interrupt_the_shaft():
    cfg = SimulationConfig(frames=1, artifact=True, gaps=True, initial_depth_px=280)
    seq = simulate_sequence(cfg)
    clean = simulate_sequence(
        SimulationConfig(frames=1, artifact=True, void_depth=0.0, initial_depth_px=280)
    )
    s = np.arange(5.0, 275.0, 1.0)
    ratio = np.array(
        [
            seq.frames[0].pixels[round(r), round(c)]
            / max(clean.frames[0].pixels[round(r), round(c)], 1)
            for c, r in seq.path.point(s)
        ]
    )
    bright = ratio > 0.6
    assert 5 <= bright.sum() <= 0.4 * bright.size


def test_twelve_bit_output_with_rescale_round_trips_through_dicom(tmp_path):
    seq = simulate_sequence(SimulationConfig(frames=2, twelve_bit=True))
    assert seq.bits_stored == 12 and seq.rescale_slope != 1.0
    folder = seq.write(tmp_path / "seq")
    opened = TrackingSequence.open(folder)
    frames = list(opened.frames())
    assert len(frames) == 2
    np.testing.assert_allclose(frames[1].pixels, seq.frames[1].pixels, atol=seq.rescale_slope)
    import pydicom

    ds = pydicom.dcmread(opened.frame_files[0][1])
    assert ds.BitsStored == 12 and float(ds.RescaleSlope) == pytest.approx(0.173)
    assert ds.pixel_array.max() > 2000


def test_oblique_plane_keeps_truth_in_the_plane_and_kinematics_consistent():
    seq = simulate_sequence(SimulationConfig(frames=FEW, oblique_deg=25.0))
    g = seq.frames[0].geometry
    assert abs(g.normal[2]) < 0.99  # not axial any more
    for tf in seq.truth.frames:
        _, off = g.patient_to_pixel(tf.tip)
        assert abs(off[0]) < 1e-9
    _, off = g.patient_to_pixel(seq.kinematics.entry_point)
    assert abs(off[0]) < 1e-9
    straight = simulate_sequence(SimulationConfig(frames=FEW))
    np.testing.assert_allclose(seq.frames[-1].pixels, straight.frames[-1].pixels)


def test_kinematic_errors_move_entry_direction_radius_and_depth():
    exact = simulate_sequence(SimulationConfig(frames=FEW, curved=True))
    wrong = simulate_sequence(SimulationConfig(frames=FEW, curved=True, kinematic_errors=True))
    entry_err = np.linalg.norm(wrong.kinematics.entry_point - exact.kinematics.entry_point)
    assert 1.0 < entry_err < 2.5
    angle = np.degrees(
        np.arccos(np.clip(np.dot(wrong.kinematics.direction, exact.kinematics.direction), -1, 1))
    )
    assert 2.0 < angle < 4.5
    assert wrong.kinematics.curvature.radius_mm == pytest.approx(200 * 1.15) or (
        wrong.kinematics.curvature.radius_mm == pytest.approx(200 * 0.85)
    )
    depth_err = [
        w.insertion_depth_mm - e.insertion_depth_mm
        for w, e in zip(wrong.kinematics.frames, exact.kinematics.frames, strict=True)
    ]
    assert 0.5 < np.mean(depth_err) < 3.0
    # the real needle (truth, image) is the same
    for a, b in zip(wrong.truth.frames, exact.truth.frames, strict=True):
        np.testing.assert_allclose(a.tip, b.tip)


def test_distractors_darken_anatomy_but_not_the_whole_frame():
    plain = simulate_sequence(SimulationConfig(frames=1)).frames[0].pixels
    dark = simulate_sequence(SimulationConfig(frames=1, distractors=True)).frames[0].pixels
    darker = (plain - dark) > 20
    assert 0.002 < darker.mean() < 0.1


def test_invisible_frames_have_no_needle_and_are_marked_in_truth():
    cfg = SimulationConfig(frames=40, invisible_fraction=0.1, seed=3, artifact=True)
    seq = simulate_sequence(cfg)
    hidden = [tf.instance for tf in seq.truth.frames if not tf.visible]
    assert len(hidden) == 4 and set(hidden) == set(seq.invisible)
    assert min(hidden) > 5
    clean = simulate_sequence(SimulationConfig(frames=40, void_depth=0.0, artifact=True))
    for inst in hidden:
        frame = seq.frames[inst - 1]
        p = seq.path.point([60.0])[0]
        c, r = round(p[0]), round(p[1])
        if inst % 2 == 1:  # out of plane: the frame is the needle-free anatomy
            assert frame.pixels[r, c] == pytest.approx(clean.frames[inst - 1].pixels[r, c], abs=1)


def test_realistic_preset_turns_everything_on_and_writes_a_valid_sequence(tmp_path):
    cfg = SimulationConfig.realistic(frames=30, curved=True)
    assert cfg.artifact and cfg.gaps and cfg.twelve_bit and cfg.kinematic_errors
    assert cfg.distractors and cfg.noise_fraction > 0 and cfg.oblique_deg and cfg.void_tip_offset_mm
    assert cfg.invisible_fraction > 0
    seq = simulate_sequence(cfg)
    folder = seq.write(tmp_path / "real")
    opened = TrackingSequence.open(folder)
    assert len(opened) == 30 and opened.truth is not None
    assert any(not tf.visible for tf in opened.truth.frames)
    assert opened.kinematics.curvature is not None


def test_bad_configurations_are_input_errors():
    with pytest.raises(InputError, match="frames"):
        SimulationConfig(frames=0)
    with pytest.raises(InputError, match="compositing"):
        SimulationConfig(compositing="over")
    with pytest.raises(InputError, match="leaves"):
        simulate_sequence(SimulationConfig(frames=200, insertion_angle_deg=180.0))


def test_fallback_base_image_from_pydicom_itself():
    base = load_base_image(0.352, 300, 200, name="examples_overlay.dcm")
    assert base.pixels.shape == (200, 300) and base.pixels.max() > 100
    assert "pydicom" in base.source
    with pytest.raises(InputError, match="no base MR image"):
        base_image_path("no-such-file.dcm")
