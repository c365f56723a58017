#!/usr/bin/env bash
# One-time (idempotent) setup: system packages, .venv with pinned dependencies, the project's packages.
# Usage: scripts/setup.sh            (safe to re-run; re-installs the project's packages each time)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"

# 1. System packages: a C/C++ toolchain and CMake build the rosidl interface package inside .venv.
need_apt=()
command -v cmake >/dev/null 2>&1 || need_apt+=(cmake)
command -v g++ >/dev/null 2>&1 || need_apt+=(g++)
command -v make >/dev/null 2>&1 || need_apt+=(make)
if [ ${#need_apt[@]} -gt 0 ]; then
  if command -v apt-get >/dev/null 2>&1; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need_apt[@]}"
  else
    echo "setup: please install ${need_apt[*]} with your system's package manager" >&2
    exit 1
  fi
fi

# 2. Python 3.10-3.13 (the ROS 2 Jazzy wheels exist for these).
PY="${PYTHON:-}"
if [ -z "$PY" ]; then
  for cand in python3.12 python3.11 python3.13 python3.10 python3; do
    if command -v "$cand" >/dev/null 2>&1 && "$cand" -c 'import sys; sys.exit(0 if (3,10) <= sys.version_info[:2] <= (3,13) else 1)' 2>/dev/null \
       && "$cand" -c 'import venv, ensurepip' 2>/dev/null; then PY="$cand"; break; fi
  done
fi
[ -n "$PY" ] || { echo "setup: need Python 3.10-3.13 with venv" >&2; exit 1; }

# 3. The virtual environment with pinned dependencies.
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
stamp=".venv/.requirements.sha"
want="$(sha256sum requirements.txt | cut -d' ' -f1)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  .venv/bin/python -m pip install -q --upgrade pip 'setuptools<80' wheel
  .venv/bin/python -m pip install -q --only-binary=slycot -r requirements.txt
  echo "$want" > "$stamp"
fi

# 4. Optional extra steps contributed by packages (e.g. the rosidl interface build), in order.
for hook in scripts/setup.d/*.sh; do
  [ -e "$hook" ] && bash "$hook"
done

# 5. The project's ROS packages, installed (not editable) so share/ (launch, config, ament index) exists.
.venv/bin/python -m pip install -q --no-deps --no-build-isolation --force-reinstall \
  ./src/micro_platform_control ./src/micro_platform_sim ./src/micro_platform_hw \
  ./src/micro_platform_bringup >/dev/null
echo "setup: ready (.venv/bin/micro-platform)"
