#!/usr/bin/env bash
# navapp's one entry point for people and CI.
#   ./dev.sh demo [ARGS]   set up, then run the demo (app, demo data, simulated robot and scanner)
#   ./dev.sh test [ARGS]   set up, then run the whole test suite (ARGS go to pytest)
#   ./dev.sh bench         set up, then run the benchmarks in benchmarks/
# Set-up: Debian system libraries through apt-get when run as root (otherwise a
# message naming them), and a local virtual environment in .venv with the project
# installed in editable mode. Re-running is cheap: each step is skipped when done.
set -euo pipefail
cd "$(dirname "$0")"

SYSTEM_PACKAGES=(
  python3-venv g++ libosmesa6 libopenigtlink-dev openigtlink-examples xvfb xauth
  libegl1 libgl1 libglx0 libglvnd0 libglx-mesa0 libgl1-mesa-dri libfontconfig1 libfreetype6
  libglib2.0-0 libx11-6 libx11-xcb1 libxcb1 libxcb-cursor0 libxcb-glx0 libxcb-icccm4
  libxcb-image0 libxcb-keysyms1 libxcb-randr0 libxcb-render0 libxcb-render-util0
  libxcb-shape0 libxcb-shm0 libxcb-sync1 libxcb-util1 libxcb-xfixes0 libxcb-xkb1
  libxkbcommon0 libxkbcommon-x11-0 libxcursor1 libdbus-1-3
)
VENV=.venv
PYTHON=${PYTHON:-python3}

missing_system_packages() {
  command -v dpkg-query >/dev/null 2>&1 || return 0
  local p
  for p in "${SYSTEM_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || echo "$p"
  done
}

install_system_packages() {
  local missing
  missing=$(missing_system_packages | tr '\n' ' ')
  [ -z "${missing// /}" ] && return 0
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "navapp: installing system packages: $missing" >&2
    DEBIAN_FRONTEND=noninteractive apt-get update -q >/dev/null
    # shellcheck disable=SC2086
    DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $missing >/dev/null
  else
    echo "navapp: these system packages are missing; install them as root with" >&2
    echo "  apt-get install $missing" >&2
    echo "navapp: continuing; the parts that need them (offscreen rendering, Xvfb," >&2
    echo "  OpenIGTLink reference peer) will fail or be reported as unavailable." >&2
  fi
}

setup_venv() {
  local stamp="$VENV/.navapp-installed" want
  want=$(sha256sum pyproject.toml | cut -d' ' -f1)
  if [ ! -x "$VENV/bin/python" ]; then
    "$PYTHON" -m venv "$VENV"
  fi
  if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
    echo "navapp: installing Python packages into $VENV (first run takes a minute)" >&2
    "$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null
    "$VENV/bin/python" -m pip install -q -e ".[test,bench]"
    echo "$want" > "$stamp"
  fi
}

cmd=${1:-}
[ $# -gt 0 ] && shift
case "$cmd" in
  demo)
    install_system_packages
    setup_venv
    exec "$VENV/bin/navapp" --demo "$@"
    ;;
  test)
    install_system_packages
    setup_venv
    export QT_QPA_PLATFORM=${QT_QPA_PLATFORM:-offscreen}
    exec "$VENV/bin/python" -m pytest "$@"
    ;;
  bench)
    install_system_packages
    setup_venv
    exec "$VENV/bin/python" benchmarks/run_all.py "$@"
    ;;
  *)
    echo "usage: ./dev.sh demo | test [PYTEST ARGS] | bench" >&2
    exit 64
    ;;
esac
