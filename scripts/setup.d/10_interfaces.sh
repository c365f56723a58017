#!/usr/bin/env bash
# Build the rosidl package src/micro_platform_interfaces (kinematics service types) into .venv.
#
# Only needed for the pip-only environment: on a real ROS 2 Jazzy install, colcon builds the package like any
# other and nothing here is used. Idempotent: it does nothing when the installed build matches the sources.
#
# Why a hook: the ROS wheels on PyPI export CMake targets (e.g. geometry_msgs::..._rosidl_generator_py) whose
# include paths point at the wheel builder's interpreter (/opt/python/cpXY-cpXY/include/pythonX.Y and its numpy
# headers). CMake refuses targets with non-existent include paths, so this script rewrites those two paths, in
# the venv's own exported *.cmake files only, to this venv's Python headers and numpy headers. Then it configures,
# builds and installs the package with CMake into the venv prefix: libraries in .venv/lib (already on the ROS
# wheels' LD_LIBRARY_PATH), the Python module in site-packages, share/ and the ament index in .venv/share.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
VENV="${VENV:-$ROOT/.venv}"
PY="$VENV/bin/python"
PKG_SRC="$ROOT/src/micro_platform_interfaces"
BUILD="$VENV/.build/micro_platform_interfaces"
STAMP="$VENV/.build/micro_platform_interfaces.sha"

[ -d "$PKG_SRC" ] || exit 0
for tool in cmake make g++; do
  command -v "$tool" >/dev/null 2>&1 || { echo "10_interfaces: $tool is missing (scripts/setup.sh installs it)" >&2; exit 1; }
done
for share in ament_cmake rosidl_default_generators python_cmake_module geometry_msgs; do
  if [ ! -d "$VENV/share/$share" ]; then
    # the nodes run without the services; say so loudly rather than failing the whole setup
    echo "10_interfaces: WARNING: $VENV/share/$share is missing (the ros-jazzy-ament-cmake / rosidl generator" \
         "wheels of requirements.txt are not installed): kinematics services stay off" >&2
    exit 0
  fi
done

want="$( (cd "$PKG_SRC" && find . -type f -not -path './build/*' | LC_ALL=C sort | xargs sha256sum) | sha256sum | cut -d' ' -f1)"
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$want" ] \
   && "$PY" -c 'import micro_platform_interfaces.srv' >/dev/null 2>&1; then
  exit 0
fi

# 1. Point the wheels' exported include paths at this venv's interpreter and numpy (no-op once done).
py_inc="$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["include"])')"
np_inc="$("$PY" -c 'import numpy; print(numpy.get_include())')"
[ -f "$py_inc/Python.h" ] || { echo "10_interfaces: Python headers not found at $py_inc" >&2; exit 1; }
# (grep finds nothing once done; '|| true' keeps that from ending the script under pipefail)
{ grep -rlE '/opt/python/cp[0-9]+-cp[0-9]+' "$VENV"/share/*/cmake/ 2>/dev/null || true; } | while read -r f; do
  sed -i -E \
    -e "s#/opt/python/cp[0-9]+-cp[0-9]+/lib/python[0-9.]+/site-packages/numpy/_core/include#${np_inc}#g" \
    -e "s#/opt/python/cp[0-9]+-cp[0-9]+/include/python[0-9.]+#${py_inc}#g" "$f"
done

# 2. Configure, build and install into the venv prefix.
export AMENT_PREFIX_PATH="$VENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$VENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
export PATH="$VENV/bin:$PATH"
rm -rf "$BUILD"
mkdir -p "$BUILD"
log="$BUILD/build.log"
if ! { cmake -S "$PKG_SRC" -B "$BUILD" -DCMAKE_INSTALL_PREFIX="$VENV" -DBUILD_TESTING=OFF \
         -DPython3_EXECUTABLE="$PY" -DCMAKE_BUILD_TYPE=Release \
       && cmake --build "$BUILD" -j "$(nproc 2>/dev/null || echo 2)" \
       && cmake --install "$BUILD"; } >"$log" 2>&1; then
  tail -40 "$log" >&2
  echo "10_interfaces: building micro_platform_interfaces failed (full log: $log)" >&2
  exit 1
fi
"$PY" -c 'import micro_platform_interfaces.srv' || { echo "10_interfaces: built, but the module does not import" >&2; exit 1; }
echo "$want" > "$STAMP"
echo "10_interfaces: micro_platform_interfaces built into $VENV"
