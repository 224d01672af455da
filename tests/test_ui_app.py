"""The application entry points and the demo: in a window (pytest-qt) and headless (a real
``navapp --demo`` process with no display, which must write PNGs and exit by itself)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from navapp.scene import require_osmesa

try:
    require_osmesa()
except Exception as exc:  # pragma: no cover - machines without libOSMesa
    pytest.skip(f"offscreen rendering unavailable: {exc}", allow_module_level=True)

from navapp.imaging import PhantomSpec
from navapp.ui.app import Demo, demo_plan_lps

REPO = Path(__file__).resolve().parents[1]


def headless_env(tmp_path) -> dict:
    env = {
        k: v
        for k, v in os.environ.items()
        if k not in ("DISPLAY", "WAYLAND_DISPLAY", "QT_QPA_PLATFORM")
    }
    env["NAVAPP_CACHE_DIR"] = str(tmp_path / "cache")
    env["PYTHONPATH"] = str(REPO)
    return env


def test_open_demo_volume_through_the_file_menu_then_a_dicom_folder(window, qtbot, monkeypatch):
    window.action_open_demo.trigger()
    assert window.progress.isVisible() and window.cancel_button.isVisible()
    qtbot.waitUntil(lambda: window.session.volume is not None, timeout=30000)
    volume = window.session.volume
    spec = PhantomSpec()
    assert volume.shape == spec.shape
    assert volume.metadata.modality == "MR"
    assert not window.progress.isVisible()
    # The phantom's inclusion centre is the patient origin: the voxel there is bright tissue.
    value = volume.value_at_lps(spec.inclusion_center)
    assert value is not None and value > spec.gel
    # The same series through File > Open DICOM folder (folder chosen in the dialog).
    folder = Path(volume.metadata.source)
    assert folder.is_dir()
    window.action_unload.trigger()
    assert window.session.volume is None
    monkeypatch.setattr(window, "ask_directory", lambda title: str(folder))
    window.action_open_dicom.trigger()
    qtbot.waitUntil(lambda: window.session.volume is not None, timeout=30000)
    assert window.recent_files() == [str(folder)]
    assert [a.text() for a in window.recent_menu.actions()] == [str(folder)]
    # A folder that is not there is a message naming it.
    monkeypatch.setattr(window, "ask_directory", lambda title: str(folder / "nope"))
    window.action_open_dicom.trigger()
    qtbot.waitUntil(lambda: window.last_error is not None, timeout=10000)
    assert "nope" in window.last_error


def test_cancel_stops_a_load(window, qtbot):
    task = window.load_demo_volume()
    window.cancel_button.click()
    qtbot.waitUntil(lambda: not task.isRunning(), timeout=30000)
    qtbot.waitUntil(lambda: "cancelled" in window.statusBar().currentMessage(), timeout=5000)
    assert window.session.volume is None


@pytest.mark.slow
def test_demo_in_the_window_runs_the_whole_workflow(window, qtbot):
    notes = []
    demo = Demo(window, notes.extend)
    demo.start()
    qtbot.waitUntil(lambda: demo.finished, timeout=60000)
    text = "\n".join(notes)
    assert "robot verdict: target reachable" in text, text
    assert "scanner: streaming" in text, text
    s = window.session
    target, entry = demo_plan_lps(s.volume)
    np.testing.assert_allclose(s.target_lps, target)
    np.testing.assert_allclose(s.entry_lps, entry)
    assert s.robot_phase == "TARGETING"
    assert s.robot_verdict.reachable
    assert window.links.scanner.frames_received >= 2
    assert window.scene.frame.visible
    # Nothing moved the robot: MOVE_TO_TARGET was never sent.
    robot = window.links.simulators.robot
    assert not any(getattr(m, "text", "") == "MOVE_TO_TARGET" for m in robot.received())
    image = window.grab_image()
    assert image.width() == window.width() and not image.isNull()


@pytest.mark.slow
def test_headless_demo_writes_pngs_and_exits(tmp_path):
    out = tmp_path / "shots"
    proc = subprocess.run(
        [sys.executable, "-m", "navapp", "gui", "--demo", "--out", str(out)],
        env=headless_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=120,
        cwd=tmp_path,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "no display found" in proc.stderr
    assert "target reachable" in proc.stdout
    written = sorted(p.name for p in out.glob("*.png"))
    assert written == [
        "view_3d.png",
        "view_axial.png",
        "view_coronal.png",
        "view_sagittal.png",
        "window.png",
    ]
    for name in written:
        assert str(out / name) in proc.stdout
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_bare_navapp_without_display_says_so(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "navapp"],
        env=headless_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2
    assert "no display found" in proc.stderr and "--demo" in proc.stderr


def test_gui_command_is_registered():
    from navapp.cli import build_parser

    args = build_parser().parse_args(["gui", "--demo", "--out", "x"])
    assert args.demo is True and args.out == Path("x")
    args = build_parser().parse_args(["--demo"])
    assert args.demo is True and getattr(args, "func", None) is None


def test_headless_screenshot_of_a_nifti_opened_from_the_command_line(tmp_path):
    import nibabel

    from navapp.scene import read_png

    nifti = Path(nibabel.__file__).parent / "tests" / "data" / "anatomical.nii"
    shot = tmp_path / "nifti.png"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "navapp",
            "gui",
            str(nifti),
            "--size",
            "1000",
            "700",
            "--screenshot",
            str(shot),
        ],
        env=headless_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    image = read_png(shot)
    assert image.shape == (700, 1000, 3)
    assert image[40:300, 10:300].std() > 10  # the axial view shows the brain, not black


def test_headless_screenshot_of_a_missing_file_fails_with_the_reason(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "navapp",
            "gui",
            str(tmp_path / "nope.nrrd"),
            "--screenshot",
            str(tmp_path / "x.png"),
        ],
        env=headless_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "nope.nrrd" in proc.stderr


def test_display_detection(monkeypatch):
    from navapp.ui.app import display_available

    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setenv("QT_QPA_PLATFORM", "offscreen")
    monkeypatch.setenv("DISPLAY", ":0")
    assert not display_available()
    monkeypatch.delenv("QT_QPA_PLATFORM")
    monkeypatch.delenv("DISPLAY")
    assert not display_available()
    monkeypatch.setenv("DISPLAY", ":987654")  # no such X server socket
    assert not display_available()
    monkeypatch.setenv("DISPLAY", "remotehost:0")
    assert display_available()
