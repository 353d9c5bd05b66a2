#!/usr/bin/env bash
# Re-runs every experiment in RESULTS.md (about 40 minutes on a 2-core CPU), then the report.
# Usage: bash experiments/reproduce_results.sh [runs-directory]
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${1:-runs}
train() { .venv/bin/python -m experiments.train --multirun video=false "$@"; }

# The paper's block tasks: 5 seeds in one program each, 50 iterations, uninformative init.
train task=block_task1 num_seeds=5 hydra.sweep.dir="$RUNS/block_task1"
train task=block_task2 num_seeds=5 hydra.sweep.dir="$RUNS/block_task2"
train task=block_task3 K=8,16 num_seeds=5 hydra.sweep.dir="$RUNS/block_task3"
# Beyond the paper, Task 3: the 8 attractors' initial mean on waypoints of a collision-free path
# around the walls (goal frame), with a tighter attractor spread; 50 and 150 iterations.
PATH_AROUND='[[0.45,-0.42],[0.3,-0.42],[0.1,-0.42],[-0.15,-0.4],[-0.17,-0.2],[-0.15,-0.03],[-0.08,0.0],[-0.03,0.0]]'
train task=block_task3 K=8 num_seeds=5 "init_attractors=$PATH_AROUND" algo.attractor_variance=0.01,0.001 \
  hydra.sweep.dir="$RUNS/block_task3_path"
train task=block_task3 K=8 num_seeds=5 iterations=150 "init_attractors=$PATH_AROUND" algo.attractor_variance=0.01 \
  hydra.sweep.dir="$RUNS/block_task3_path150"
# Peg-in-hole: K=2, beta=10, informative init (base stiffness by the paper's scheme for this arm);
# robustness to the initial base stiffness; the authors' rotational stiffness of 4 N m/rad.
train task=peg_in_hole num_seeds=5 hydra.sweep.dir="$RUNS/peg_in_hole_reaching"
train task=peg_in_hole num_seeds=5 init_stiffness=100,150,200,300,400 hydra.sweep.dir="$RUNS/peg_in_hole"
train task=peg_in_hole num_seeds=5 init_stiffness=200 init_rotation_stiffness=4 hydra.sweep.dir="$RUNS/peg_in_hole_rotation4"
# K x beta sweep on Task 2 (3 seeds each).
train task=block_task2 K=1,2,4,8,16 beta=0.3,1,3,10 num_seeds=3 figures=false hydra.sweep.dir="$RUNS/sweep_task2"

.venv/bin/python -m experiments.report "$RUNS" --out results
