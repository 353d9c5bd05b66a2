#!/usr/bin/env bash
# imogic_jax against the VICES baseline (Brax PPO), the paper's comparison (section V): 5 seeds of
# each method per task, 50 iterations, then the report (success against rollouts, rollouts to 80%,
# exploration in the first 10 iterations) in results/vices/. About 15 minutes on a 2-core CPU for
# the two block tasks. VICES on the peg runs on MJX, 25-60 s an iteration and seed on a 2-core
# CPU; RESULTS.md's peg comparison ran 25 VICES iterations (750 rollouts), about an hour:
#   TASKS=peg_in_hole VICES_ITERATIONS=25 OUT=results/vices_peg bash experiments/compare_vices.sh
# Usage: [TASKS=...] [VICES_ITERATIONS=50] [OUT=results/vices] bash experiments/compare_vices.sh [runs-directory]
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${1:-runs/vices_comparison}
TASKS=${TASKS:-"block_task1 block_task2"}
VICES_ITERATIONS=${VICES_ITERATIONS:-50}
OUT=${OUT:-results/vices}
PY=.venv/bin/python
started=$(date +%s)
for task in $TASKS; do
  $PY -m experiments.train task="$task" num_seeds=5 video=false hydra.run.dir="$RUNS/imogic/$task"
  $PY -m experiments.train algo=vices task="$task" num_seeds=5 iterations="$VICES_ITERATIONS" video=false \
    hydra.run.dir="$RUNS/vices/$task"
done
$PY -m experiments.report "$RUNS" --out "$OUT"
echo "compare_vices: $(( $(date +%s) - started )) s"
