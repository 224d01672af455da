"""UI benchmark: how fast the navigation window follows the user, on OSMesa (no GPU).

The window (Qt offscreen platform, one ``vtkOSOpenGLRenderWindow`` per view as in
the tests) shows the demo phantom at 1400 x 900 (each view about 470 x 400). Measured:

- slice move: the Main tab's slider path (session -> scene -> the four Qt-hosted
  views rendered);
- plan edit: a new target (session -> markers, path, Navigation tab -> four views);
- whole-window grab (widgets + the four views composited), as the screenshot tests do.

Peer, measured in the same run on the same volume, view size and slice points:
navapp's own scene rendered without Qt (``Scene.render_to_array`` of the four views,
one OSMesa window per view), i.e. what the window costs on top of the scene.

Usage: ``python benchmarks/bench_ui.py [--quick]``; prints a markdown table and
writes ``benchmarks/results/ui.json``.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
os.environ.setdefault("NAVAPP_CACHE_DIR", str(Path(tempfile.gettempdir()) / "navapp-bench-cache"))

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _common import summarise, write_results  # noqa: E402

from navapp.geometry import lps_to_ras  # noqa: E402
from navapp.imaging import load_demo_volume  # noqa: E402
from navapp.scene import VIEW_NAMES, Scene  # noqa: E402


def offsets(n: int) -> np.ndarray:
    t = np.arange(n)
    return np.column_stack([6 * np.sin(t * 0.7), 5 * np.cos(t * 0.5), 8 * np.sin(t * 0.3)])


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer iterations")
    args = parser.parse_args(argv)
    n = 10 if args.quick else 40

    from navapp.ui.app import application
    from navapp.ui.main_window import MainWindow

    app = application()
    volume = load_demo_volume()
    window = MainWindow(recent_path=Path(tempfile.gettempdir()) / "navapp-bench-recent.json")
    window.resize(1400, 900)
    window.show()
    app.processEvents()
    window.session.set_volume(volume, "demo phantom")
    app.processEvents()
    centre = lps_to_ras(volume.center_lps)
    sizes = {name: pane.render_window.GetSize() for name, pane in window.panes.items()}

    def render_all_now() -> None:
        for pane in window.panes.values():
            pane.render_now()

    points = centre + offsets(n + 3)
    for p in points[:3]:  # warm-up
        window.set_slice_point_ras(p)
        render_all_now()
    slice_move = []
    for p in points[3:]:
        t0 = time.perf_counter()
        window.main_tab.slice_axes["axial"].spin.setValue(float(p[2]))
        window.set_slice_point_ras(p)
        render_all_now()
        slice_move.append(time.perf_counter() - t0)
    window.session.set_entry(volume.center_lps + np.array([-6.0, 0.0, -40.0]))
    plan_edit = []
    for p in points[3:]:
        t0 = time.perf_counter()
        window.set_target_ras(p)
        render_all_now()
        plan_edit.append(time.perf_counter() - t0)
    grabs = []
    for _ in range(max(3, n // 4)):
        t0 = time.perf_counter()
        image = window.grab_image()
        grabs.append(time.perf_counter() - t0)
    assert image.width() == 1400
    window.close()

    # Peer: the scene alone, same volume, view sizes and points, rendered offscreen.
    peer = []
    with Scene(view_size=sizes["axial"]) as scene:
        scene.set_volume(volume)
        for p in points[:3]:
            scene.set_slice_point(p)
            for name in VIEW_NAMES:
                scene.render_to_array(name, sizes[name])
        for p in points[3:]:
            t0 = time.perf_counter()
            scene.set_slice_point(p)
            for name in VIEW_NAMES:
                scene.render_to_array(name, sizes[name])
            peer.append(time.perf_counter() - t0)

    results = {
        "slice_move": summarise(slice_move),
        "plan_edit": summarise(plan_edit),
        "window_grab": summarise(grabs),
        "peer_scene_offscreen_four_views": summarise(peer),
        "view_size": sizes["axial"],
        "machine": {
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "load": os.getloadavg(),
        },
    }
    peer_ms = results["peer_scene_offscreen_four_views"]["median_ms"]
    print(
        f"Window 1400x900, views {sizes['axial'][0]}x{sizes['axial'][1]}, demo phantom, OSMesa, n={n}\n"
    )
    print("| measurement | median ms | p95 ms | ratio to peer |")
    print("|---|---:|---:|---:|")
    for key, label in (
        ("slice_move", "slice move: slider -> session -> 4 Qt views rendered"),
        ("plan_edit", "plan edit: new target -> markers, path, tab -> 4 views"),
        ("window_grab", "whole-window grab (widgets + 4 views)"),
        ("peer_scene_offscreen_four_views", "peer: scene alone, 4 views offscreen (no Qt)"),
    ):
        r = results[key]
        print(
            f"| {label} | {r['median_ms']:.1f} | {r['p95_ms']:.1f} | {r['median_ms'] / peer_ms:.2f} |"
        )
    write_results(ROOT / "benchmarks" / "results" / "ui.json", results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
