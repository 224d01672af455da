"""OpenIGTLink transport benchmark: navapp.igtl against pyigtl, measured in the same run.

1. Command -> acknowledgement round trip on loopback: the navigation side sends a
   STRING command, the robot side answers; the time until the answer is in the
   sender's hands (median of many). navapp: IgtlClient -> IgtlServer whose listener
   answers with a STATUS. pyigtl: OpenIGTLinkClient -> OpenIGTLinkServer (created on
   the main thread, as pyigtl requires) whose responder thread answers with a STRING
   (pyigtl cannot receive STATUS).
2. Image throughput: 576x584 uint16 IMAGE frames sent as fast as the sender can,
   counted when they reach the receiver's queue. The sender runs in its own process
   (a scanner is another machine); navapp is also measured with both ends in one
   process. pyigtl keeps only the newest message per device, so it is reported with
   how many frames arrived at all.
3. CPU used by an idle server after its client disconnected (pyigtl's spins).
4. CRC-64 speed of navapp's numpy implementation (MB/s) on a frame-sized body,
   beside crcmod's C extension (what pyigtl uses).

Usage: ``python benchmarks/bench_igtl.py [--quick]``; prints a markdown table and
writes ``benchmarks/results/igtl.json``.
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import resource
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _common import free_port, pyigtl_string_exchange, summarise, write_results  # noqa: E402

from navapp.geometry import PlaneGeometry  # noqa: E402
from navapp.igtl import (  # noqa: E402
    IgtlClient,
    IgtlServer,
    ImageMessage,
    StatusMessage,
    StringMessage,
)
from navapp.igtl.crc import BACKEND, crc64, crc64_numpy  # noqa: E402

ROWS, COLS = 584, 576


def frame_pixels() -> np.ndarray:
    return np.random.default_rng(0).integers(0, 4096, (ROWS, COLS), dtype=np.uint16)


def geometry() -> PlaneGeometry:
    return PlaneGeometry([-144.0, -146.0, 0.0], [1, 0, 0], [0, 1, 0], (0.5, 0.5), ROWS, COLS)


# ------------------------------------------------------------- round trip
def navapp_round_trip(n: int) -> dict:
    server = IgtlServer(port=0, name="robot", stale_after_s=None).start()

    def answer(message, peer):
        if isinstance(message, StringMessage) and message.device_name.startswith("CMD_"):
            server.send(StatusMessage("ACK_" + message.device_name[4:], 1, 0, message.text), peer)

    server.add_listener(answer)
    client = IgtlClient(port=server.port, stale_after_s=None)
    assert client.connect(5.0)
    samples = []
    try:
        for i in range(n + 20):
            qid = f"{i:012d}"
            t0 = time.perf_counter()
            client.send(StringMessage(f"CMD_{qid}", "TARGETING"))
            ack = client.wait_for(f"ACK_{qid}", 2.0)
            dt = time.perf_counter() - t0
            assert ack is not None and ack.ok, f"no acknowledgement for {qid}"
            if i >= 20:  # warm-up
                samples.append(dt)
            server.clear(f"CMD_{qid}")
    finally:
        client.close()
        server.stop()
    return summarise(samples)


def pyigtl_round_trip(n: int) -> dict:
    return pyigtl_string_exchange(n, "TARGETING", ("ACK",))


# ------------------------------------------------------------ image stream
def run_sender(kind: str, port: int, frames: int) -> None:
    """Subprocess role: an image source server sending ``frames`` frames to its first client."""
    px = frame_pixels()
    if kind == "navapp":
        server = IgtlServer(port=port, name="scanner", stale_after_s=None).start()
        print("ready", flush=True)
        while not server.clients:
            time.sleep(0.005)
        g = geometry()
        for i in range(frames):
            server.send(ImageMessage("IMAGE", px, g, timestamp=1000.0 + i))
        server.wait_for("DONE", 60.0)
        server.stop()
    else:
        import pyigtl

        server = pyigtl.OpenIGTLinkServer(port=port, local_server=True)
        print("ready", flush=True)
        while not server.is_connected():
            time.sleep(0.005)
        for i in range(frames):
            msg = pyigtl.ImageMessage(px[np.newaxis], device_name="IMAGE", timestamp=1000.0 + i)
            server.send_message(msg, wait=True)
        time.sleep(1.0)
        server.stop()
        os._exit(0)  # pyigtl leaves non-daemon state behind; the process is done


def count_images(client: IgtlClient, frames: int) -> tuple[int, float]:
    """IMAGE messages received (up to ``frames``, 5 s at most between two) and the
    seconds from the first to the last (nan with fewer than two)."""
    got, t_first, t_last = 0, None, None
    while got < frames:
        if client.wait_for("IMAGE", 5.0) is None:
            break
        t_last = time.perf_counter()
        t_first = t_first or t_last
        got += 1
    return got, (t_last - t_first) if got > 1 else float("nan")


def receive_navapp(port: int, frames: int) -> tuple[int, float]:
    client = IgtlClient(port=port, stale_after_s=None, max_queued=frames + 10)
    assert client.connect(10.0)
    try:
        got, dt = count_images(client, frames)
        client.send(StringMessage("DONE", "done"))
    finally:
        client.close()
    return got, dt


def receive_pyigtl(port: int, frames: int) -> tuple[int, float]:
    import pyigtl

    client = pyigtl.OpenIGTLinkClient(host="127.0.0.1", port=port)
    seen, t_first, t_last = set(), None, None
    try:
        while len(seen) < frames:
            m = client.wait_for_message("IMAGE", timeout=3.0)
            if m is None:
                break
            t_last = time.perf_counter()
            t_first = t_first or t_last
            seen.add(m.timestamp)
    finally:
        client.stop()
    return len(seen), (t_last - t_first) if len(seen) > 1 else float("nan")


def image_throughput_cross_process(kind: str, frames: int) -> dict:
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, __file__, "--sender", kind, "--port", str(port), "--frames", str(frames)],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    children_before = resource.getrusage(resource.RUSAGE_CHILDREN)
    try:
        assert proc.stdout.readline().strip() == "ready"
        cpu0 = time.process_time()
        if kind == "navapp":
            got, dt = receive_navapp(port, frames)
        else:
            got, dt = receive_pyigtl(port, frames)
        receiver_cpu = time.process_time() - cpu0
        proc.wait(60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    sender_cpu = (children.ru_utime + children.ru_stime) - (
        children_before.ru_utime + children_before.ru_stime
    )
    return {
        "frames_sent": frames,
        "frames_received": got,
        "seconds": dt,
        "fps": (got - 1) / dt if got > 1 else 0.0,
        # CPU seconds per frame sent (sender, whole process) and per frame received.
        "sender_cpu_ms_per_frame": 1e3 * sender_cpu / frames,
        "receiver_cpu_ms_per_frame": 1e3 * receiver_cpu / max(got, 1),
    }


def image_throughput_same_process(frames: int) -> dict:
    server = IgtlServer(port=0, name="scanner", stale_after_s=None).start()
    client = IgtlClient(port=server.port, stale_after_s=None, max_queued=frames + 10)
    assert client.connect(5.0)
    while not server.clients:
        time.sleep(0.005)
    px, g = frame_pixels(), geometry()

    def send():
        for i in range(frames):
            server.send(ImageMessage("IMAGE", px, g, timestamp=1000.0 + i))

    sender = threading.Thread(target=send)
    sender.start()
    try:
        got, dt = count_images(client, frames)
    finally:
        sender.join()
        client.close()
        server.stop()
    return {"frames_sent": frames, "frames_received": got, "seconds": dt, "fps": (got - 1) / dt}


def idle_cpu_after_disconnect(kind: str, seconds: float) -> float:
    """Process CPU seconds per second while a server sits idle after its client left."""
    if kind == "navapp":
        server = IgtlServer(port=0, stale_after_s=None).start()
        client = IgtlClient(port=server.port, stale_after_s=None, reconnect=False)
        assert client.connect(5.0)
        client.send(StringMessage("HELLO", "x"))
        assert server.wait_for("HELLO", 5.0) is not None
        client.close()
    else:
        import pyigtl

        port = free_port()
        server = pyigtl.OpenIGTLinkServer(port=port, local_server=True)
        client = pyigtl.OpenIGTLinkClient(host="127.0.0.1", port=port)
        deadline = time.monotonic() + 5.0
        while not client.is_connected() and time.monotonic() < deadline:
            time.sleep(0.01)
        client.send_message(pyigtl.StringMessage("x", device_name="HELLO"), wait=True)
        server.wait_for_message("HELLO", timeout=5.0)
        client.stop()
        if client.socket is not None:
            client.socket.close()
    time.sleep(0.3)
    cpu0, t0 = time.process_time(), time.perf_counter()
    time.sleep(seconds)
    load = (time.process_time() - cpu0) / (time.perf_counter() - t0)
    server.stop()
    return load


def crc_throughput(crc, body: bytes, repeats: int) -> dict:
    """Median ms and MB/s of ``crc(body)`` over ``repeats`` calls (callers warm it up)."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        crc(body)
        times.append(time.perf_counter() - t0)
    med = statistics.median(times)
    return {"bytes": len(body), "median_ms": med * 1e3, "mb_per_s": len(body) / med / 1e6}


def crcmod_speed(repeats: int) -> dict | None:
    """The same CRC with crcmod's C extension (what pyigtl uses), for scale."""
    try:
        import crcmod
    except ImportError:
        return None
    fn = crcmod.mkCrcFun(0x142F0E1EBA9EA3693, rev=False, initCrc=0, xorOut=0)
    body = frame_pixels().tobytes()
    assert fn(body) == crc64(body)
    return crc_throughput(fn, body, repeats)


def capacity(trial: dict) -> float:
    """Frame rate the slower side could sustain with a core of its own (CPU-bound)."""
    worst = max(trial["sender_cpu_ms_per_frame"], trial["receiver_cpu_ms_per_frame"])
    return 1000.0 / worst if worst > 0 else float("inf")


def median_trial(trials: list[dict]) -> dict:
    """The trial with the median frame rate (all trials are kept in the JSON)."""
    ordered = sorted(trials, key=lambda t: t["fps"])
    return {**ordered[len(ordered) // 2], "trials": len(trials)}


def crc_speed(repeats: int) -> dict:
    """Speed of navapp's own numpy CRC (the fallback when crcmod's C extension is absent)."""
    body = frame_pixels().tobytes()
    crc64_numpy(body)
    return crc_throughput(crc64_numpy, body, repeats)


# -------------------------------------------------------------------- main
def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--trials", type=int, default=3, help="image throughput trials (median)")
    ap.add_argument("--sender", choices=["navapp", "pyigtl"], help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, help=argparse.SUPPRESS)
    ap.add_argument("--frames", type=int, default=400, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    if args.sender:
        run_sender(args.sender, args.port, args.frames)
        return 0

    n_rt = 100 if args.quick else 500
    n_rt_py = 30 if args.quick else 100
    frames = 150 if args.quick else 400

    results: dict = {
        "machine": {
            "python": platform.python_version(),
            "cpus": os.cpu_count(),
            "platform": platform.platform(),
            "load_average_at_start": os.getloadavg(),
        },
        "targets": {"round_trip_median_ms": 2.0, "image_fps": 200.0},
    }
    print("measuring round trips ...", file=sys.stderr, flush=True)
    results["round_trip"] = {
        "navapp": navapp_round_trip(n_rt),
        "pyigtl": pyigtl_round_trip(n_rt_py),
    }
    print("measuring image throughput ...", file=sys.stderr, flush=True)
    trials: dict[str, list[dict]] = {"navapp": [], "pyigtl": [], "same": []}
    for _ in range(args.trials):  # interleaved, so that machine load hits both alike
        trials["navapp"].append(image_throughput_cross_process("navapp", frames))
        trials["pyigtl"].append(image_throughput_cross_process("pyigtl", frames))
        trials["same"].append(image_throughput_same_process(frames))
    results["image_cross_process"] = {
        "navapp": median_trial(trials["navapp"]),
        "pyigtl": median_trial(trials["pyigtl"]),
    }
    results["image_same_process"] = {"navapp": median_trial(trials["same"])}
    results["image_trials"] = trials
    results["idle_cpu_after_disconnect"] = {
        "navapp": idle_cpu_after_disconnect("navapp", 1.0),
        "pyigtl": idle_cpu_after_disconnect("pyigtl", 1.0),
    }
    results["crc64"] = crc_speed(20 if args.quick else 50)
    results["crc64_crcmod_c_extension"] = crcmod_speed(20 if args.quick else 50)
    results["machine"]["load_average_at_end"] = os.getloadavg()

    rt, ic = results["round_trip"], results["image_cross_process"]
    same = results["image_same_process"]["navapp"]
    rt_ratio = rt["pyigtl"]["median_ms"] / rt["navapp"]["median_ms"]
    fps_ratio = ic["navapp"]["fps"] / ic["pyigtl"]["fps"] if ic["pyigtl"]["fps"] else float("inf")
    results["ratios"] = {
        "round_trip_pyigtl_over_navapp": rt_ratio,
        "fps_navapp_over_pyigtl": fps_ratio,
    }

    idle = results["idle_cpu_after_disconnect"]
    cm = results["crc64_crcmod_c_extension"]
    crcm = f"{cm['median_ms']:.2f} ms, {cm['mb_per_s']:.0f} MB/s" if cm else "-"
    lines = [
        "| measurement | navapp.igtl | pyigtl | ratio | target |",
        "|---|---|---|---|---|",
        f"| command -> ack round trip, median (p95) | {rt['navapp']['median_ms']:.3f} ms "
        f"({rt['navapp']['p95_ms']:.3f}) | {rt['pyigtl']['median_ms']:.2f} ms "
        f"({rt['pyigtl']['p95_ms']:.2f}) | {rt_ratio:.0f}x faster | <= 2 ms |",
        f"| 576x584 uint16 frames/s, sender in another process (median of {args.trials}) "
        f"| {ic['navapp']['fps']:.0f} "
        f"({ic['navapp']['frames_received']}/{ic['navapp']['frames_sent']} frames) | "
        f"{ic['pyigtl']['fps']:.0f} ({ic['pyigtl']['frames_received']}/"
        f"{ic['pyigtl']['frames_sent']} frames) | {fps_ratio:.1f}x | >= 200 |",
        f"| CPU per frame: sender / receiver (ms) | {ic['navapp']['sender_cpu_ms_per_frame']:.1f} / "
        f"{ic['navapp']['receiver_cpu_ms_per_frame']:.1f} (CRC checked) | "
        f"{ic['pyigtl']['sender_cpu_ms_per_frame']:.1f} / "
        f"{ic['pyigtl']['receiver_cpu_ms_per_frame']:.1f} (no CRC check) | - | - |",
        f"| frames/s one core per side could carry (1000 / max CPU ms per frame) | "
        f"{capacity(ic['navapp']):.0f} | {capacity(ic['pyigtl']):.0f} | - | >= 200 |",
        f"| 576x584 uint16 frames/s, both ends in one process | {same['fps']:.0f} "
        f"({same['frames_received']}/{same['frames_sent']}) | - | - | - |",
        f"| CPU of an idle server after its client left | "
        f"{100 * idle['navapp']:.0f} % of a core | {100 * idle['pyigtl']:.0f} % of a core | - | 0 |",
        f"| CRC-64 of one frame (672,768 bytes) | {results['crc64']['median_ms']:.2f} ms, "
        f"{results['crc64']['mb_per_s']:.0f} MB/s (navapp numpy lanes; links use {BACKEND}) "
        f"| {crcm} (crcmod C extension) | - | - |",
    ]
    load = results["machine"]["load_average_at_start"][0]
    lines.append(f"\n(load average {load:.1f} on {os.cpu_count()} CPUs when it started)")
    table = "\n".join(lines)
    print(table)
    results["table_markdown"] = table
    write_results(ROOT / "benchmarks" / "results" / "igtl.json", results, file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
