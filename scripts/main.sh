#!/usr/bin/env bash
# The main job: set up, run the paper's step experiment for pid, h2 and hinf (and our fast and robust laws)
# through the simulated node graph (lockstep, 10 kHz: the rate at which the paper's PID is stable; it is not at
# 1 kHz), analyse the bags, and write the Table II comparison and the Fig. 11 plots.
#   bags/paper_<law>/           rosbag2 directories (metadata.yaml + .mcap)
#   reports/analysis.json       micro-platform analyze --json of the bags
#   reports/table2.json         micro-platform table2 --json (offline simulation, paper beside ours)
#   reports/graph_runs/*.png    step responses of the recorded runs per axis (Fig. 11 style), voltages underneath
#   reports/offline/*.png       weights (Fig. 8), controller Bode plots (Fig. 9), offline step responses (Fig. 11)
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
scripts/setup.sh
MP=.venv/bin/micro-platform
mkdir -p reports
LAWS="pid h2 hinf fast robust"
BAGS=""
for law in $LAWS; do
  rm -rf "bags/paper_${law}" "bags/.paper_${law}.logs"
  "$MP" run --controller "$law" --experiment steps --rate-hz 10000 --out "bags/paper_${law}"
  BAGS="$BAGS bags/paper_${law}"
done
# shellcheck disable=SC2086
"$MP" analyze $BAGS --plots reports/graph_runs --json > reports/analysis.json
# shellcheck disable=SC2086
"$MP" analyze $BAGS
"$MP" table2 --plots reports/offline --json > reports/table2.json
"$MP" table2
echo "main: bags in bags/; reports/analysis.json + reports/graph_runs/*.png (the recorded runs), reports/table2.json + reports/offline/*.png (offline synthesis and simulation)"
