#!/usr/bin/env bash
# The main job: set up, run the paper's step experiment for pid, h2 and hinf through the simulated node graph,
# analyse the three bags, and write the Table II comparison and the Fig. 11 plots.
#   bags/paper_<law>/           rosbag2 directories (metadata.yaml + .mcap)
#   reports/analysis.json       micro-platform analyze --json of the three bags
#   reports/table2.json         micro-platform table2 --json (offline simulation, paper beside ours)
#   reports/plots/*.png         step responses per axis (Fig. 11 style), voltages underneath
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
scripts/setup.sh
MP=.venv/bin/micro-platform
mkdir -p reports/plots
for law in pid h2 hinf; do
  rm -rf "bags/paper_${law}"
  "$MP" run --controller "$law" --experiment steps --out "bags/paper_${law}"
done
"$MP" analyze bags/paper_pid bags/paper_h2 bags/paper_hinf --plots reports/plots --json > reports/analysis.json
"$MP" analyze bags/paper_pid bags/paper_h2 bags/paper_hinf
"$MP" table2 --plots reports/plots --json > reports/table2.json
"$MP" table2
echo "main: bags in bags/, report in reports/ (analysis.json, table2.json, plots/)"
