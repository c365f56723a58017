#!/usr/bin/env bash
# Runs the quality gates and the whole test suite (setup included). Extra arguments go to pytest, e.g.
#   scripts/test.sh -m "not graph and not slow"     # the fast tier (under a minute)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
scripts/setup.sh
.venv/bin/ruff check src tests bench          # ruff.toml: pycodestyle + pyflakes, line length 99 (ROS 2)
.venv/bin/ruff format --check src tests bench # the same layout everywhere (ruff format; quotes kept)
.venv/bin/mypy                                 # mypy.ini: core, nodes, CLI, simulator, bring-up
# --durations: the 25 slowest tests in every run's summary (the suite is kept well under 15 minutes)
exec .venv/bin/python -m pytest tests src/micro_platform_control/test src/micro_platform_sim/test \
  src/micro_platform_hw/test src/micro_platform_bringup/test --durations=25 "$@"
