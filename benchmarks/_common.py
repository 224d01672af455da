"""Helpers shared by the benchmarks (bench_igtl, bench_robot, bench_scene, bench_ui, and
the seed sweeps' worker pool).

Imported as ``_common`` by scripts run from ``benchmarks/`` (their folder is on
``sys.path``). Timings are in milliseconds in the summaries.
"""

from __future__ import annotations

import json
import socket
import statistics
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


class _InProcess:
    """``Pool``'s ``imap`` in this process (one worker)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    @staticmethod
    def imap(function, items):
        return map(function, items)


def run_jobs(function, jobs: list, workers: int, every: int = 10) -> list:
    """``function`` over ``jobs`` in ``workers`` processes (in this one for 1), results
    in job order; prints ``i/n sequences`` on standard error every ``every`` jobs."""
    from multiprocessing import Pool

    rows = []
    with Pool(workers) if workers > 1 else _InProcess() as pool:
        for i, row in enumerate(pool.imap(function, jobs), 1):
            rows.append(row)
            if i % every == 0 or i == len(jobs):
                print(f"{i}/{len(jobs)} sequences", file=sys.stderr, flush=True)
    return rows


def summarise(samples_s: list[float]) -> dict:
    """n, median, 95th percentile and minimum (ms) of samples given in seconds."""
    ms = sorted(s * 1e3 for s in samples_s)
    return {
        "n": len(ms),
        "median_ms": statistics.median(ms),
        "p95_ms": ms[int(0.95 * (len(ms) - 1))],
        "min_ms": ms[0],
    }


def write_results(path: Path, data: dict, file=None) -> None:
    """Write ``data`` to ``path`` as indented JSON (folder created) and print where.

    The path is printed relative to the repository when it lies inside it, on
    ``file`` (standard output by default).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2) + "\n")
    where = path.resolve()
    shown = where.relative_to(ROOT) if where.is_relative_to(ROOT) else path
    print(f"\nwrote {shown}", file=file or sys.stdout)


def free_port() -> int:
    """A loopback port that was free a moment ago (pyigtl cannot listen on port 0)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def pyigtl_string_exchange(n: int, command: str, answers: tuple[str, ...]) -> dict:
    """pyigtl peer: STRING ``CMD`` answered by one STRING per name in ``answers``.

    The server (created on the main thread, as pyigtl requires) answers on a
    responder thread, echoing the command text under each answer name in turn;
    a sample is the time from sending ``"<command> <i>"`` until the last answer
    with that text is in the client's hands. Five warm-up exchanges are not counted.
    """
    import pyigtl

    port = free_port()
    server = pyigtl.OpenIGTLinkServer(port=port, local_server=True)
    stop = threading.Event()

    def responder():
        while not stop.is_set():
            msg = server.wait_for_message("CMD", timeout=0.2)
            if msg is None:
                continue
            for name in answers:
                server.send_message(pyigtl.StringMessage(msg.string, device_name=name), wait=False)

    thread = threading.Thread(target=responder, daemon=True)
    thread.start()
    client = pyigtl.OpenIGTLinkClient(host="127.0.0.1", port=port)
    deadline = time.monotonic() + 5.0
    while not client.is_connected() and time.monotonic() < deadline:
        time.sleep(0.01)
    samples = []
    try:
        for i in range(n + 5):
            text = f"{command} {i}"
            t0 = time.perf_counter()
            client.send_message(pyigtl.StringMessage(text, device_name="CMD"), wait=False)
            while True:
                last = client.wait_for_message(answers[-1], timeout=2.0)
                if last is None or last.string == text:
                    break
            dt = time.perf_counter() - t0
            assert last is not None, f"pyigtl: no {answers[-1]} answer"
            if i >= 5:
                samples.append(dt)
    finally:
        stop.set()
        thread.join(2.0)
        server.stop()  # before the client: pyigtl's server spins after its client leaves
        client.stop()
    return summarise(samples)
