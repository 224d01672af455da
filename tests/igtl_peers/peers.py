"""Build and run OpenIGTLink reference peers (the Debian examples and tests/igtl_peers/*.cxx).

Binaries are compiled once per test process into a temporary folder. Tests call
:func:`require_toolchain` (skips with a reason when g++ or the library is missing),
run a binary as a :class:`Program` and reserve ports with :func:`free_port`.
"""

from __future__ import annotations

import atexit
import shutil
import socket
import subprocess
import tempfile
import threading
from pathlib import Path

import pytest
from link_helpers import wait_until

EXAMPLES = Path("/usr/share/doc/openigtlink-examples/examples")
INCLUDE = Path("/usr/include/openigtlink")
HERE = Path(__file__).resolve().parent

_build_dir: Path | None = None
_built: dict[str, Path] = {}
_lock = threading.Lock()


def toolchain_problem() -> str | None:
    """Why reference peers cannot be built here, or None."""
    if shutil.which("g++") is None:
        return "g++ is not installed"
    if not (INCLUDE / "igtlMessageBase.h").exists():
        return f"OpenIGTLink headers not found in {INCLUDE} (apt install libopenigtlink-dev)"
    if not EXAMPLES.is_dir():
        return f"OpenIGTLink examples not found in {EXAMPLES} (apt install openigtlink-examples)"
    return None


def require_toolchain() -> None:
    problem = toolchain_problem()
    if problem:
        pytest.skip(f"OpenIGTLink reference peers unavailable: {problem}")


def _dir() -> Path:
    global _build_dir
    if _build_dir is None:
        _build_dir = Path(tempfile.mkdtemp(prefix="navapp-igtl-peers-"))
        atexit.register(shutil.rmtree, _build_dir, True)
    return _build_dir


def build(source: str | Path) -> Path:
    """Compile ``source`` (a path, or "Dir/Name.cxx" under the examples) once; returns the binary."""
    require_toolchain()
    src = Path(source)
    if not src.is_absolute():
        src = HERE / src if (HERE / src).exists() else EXAMPLES / src
    key = str(src)
    with _lock:
        if key in _built:
            return _built[key]
        out = _dir() / src.stem
        cmd = ["g++", f"-I{INCLUDE}", str(src), "-o", str(out), "-lOpenIGTLink"]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        if res.returncode != 0:
            pytest.fail(f"building {src.name} failed:\n{res.stderr[-2000:]}")
        _built[key] = out
        return out


def image_dir() -> Path:
    """Folder of the ImagerClient's test images (igtlTestImage1..5.raw, 256x256 uint8)."""
    return EXAMPLES / "Imager" / "img"


def free_port() -> int:
    """A loopback port that was free a moment ago (for peers that cannot take port 0)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Program:
    """A reference program as a subprocess; stdout and stderr collected line by line."""

    def __init__(self, args: list[str]) -> None:
        if shutil.which("stdbuf"):
            args = ["stdbuf", "-oL", "-eL", *args]
        self.proc = subprocess.Popen(
            args, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, bufsize=1
        )
        self.lines: list[str] = []
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            with self._lock:
                self.lines.append(line.rstrip("\n"))

    def output(self) -> list[str]:
        with self._lock:
            return list(self.lines)

    def wait_for_output(self, predicate, timeout: float = 10.0) -> bool:
        """Poll ``predicate(lines)`` until it is true or ``timeout`` s pass; its last value."""
        return wait_until(lambda: predicate(self.output()), timeout, step=0.02)

    def stop(self) -> None:
        """Kill the program if it still runs; joins the reader."""
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait(10)
        self._reader.join(5)
        self.proc.stdout.close()
