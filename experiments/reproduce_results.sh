#!/usr/bin/env bash
# Re-runs every experiment in RESULTS.md twice, with the defaults (the certified sampler and the
# passivity layer: stability=hold passivity=tank) and with the paper's sampler and controller
# (stability=continuous passivity=off), then the report and the sampled-and-held check of every
# learned policy. About two hours on a 2-core CPU.
# Usage: bash experiments/reproduce_results.sh [runs-directory]
set -euo pipefail
cd "$(dirname "$0")/.."
RUNS=${1:-runs}
PY=.venv/bin/python
PATH_AROUND='[[0.45,-0.42],[0.3,-0.42],[0.1,-0.42],[-0.15,-0.4],[-0.17,-0.2],[-0.15,-0.03],[-0.08,0.0],[-0.03,0.0]]'

experiments() {  # $1: the mode's directory; the rest: its overrides
  local out=$RUNS/$1; shift
  train() { $PY -m experiments.train --multirun video=false "$@"; }
  # The paper's block tasks: 5 seeds in one program each, 50 iterations, uninformative init.
  train "$@" task=block_task1 num_seeds=5 hydra.sweep.dir="$out/block_task1"
  train "$@" task=block_task2 num_seeds=5 hydra.sweep.dir="$out/block_task2"
  train "$@" task=block_task3 K=8,16 num_seeds=5 hydra.sweep.dir="$out/block_task3"
  # Beyond the paper, Task 3: the 8 attractors' initial mean on waypoints of a collision-free
  # path around the walls (goal frame), with a tighter attractor spread, 150 iterations.
  train "$@" task=block_task3 K=8 num_seeds=5 iterations=150 "init_attractors=$PATH_AROUND" \
    algo.attractor_variance=0.01 hydra.sweep.dir="$out/block_task3_path150"
  # Peg-in-hole: K=2, beta=10, informative init (base stiffness by the paper's scheme for this
  # arm); robustness to the initial base stiffness (with the certified sampler 400 I is refused:
  # its critical damping exceeds what the 100 Hz hold allows, kappa = 1.03).
  train "$@" task=peg_in_hole num_seeds=5 hydra.sweep.dir="$out/peg_in_hole_reaching"
  train "$@" task=peg_in_hole num_seeds=5 init_stiffness=100,200 hydra.sweep.dir="$out/peg_in_hole"
  # K x beta sweep on Task 2 (3 seeds each).
  train "$@" task=block_task2 K=1,4,16 beta=0.3,1,3,10 num_seeds=3 figures=false hydra.sweep.dir="$out/sweep_task2"
}

experiments hold
experiments paper stability=continuous passivity=off

$PY -m experiments.report "$RUNS/hold" "$RUNS/paper" --out results
$PY -m experiments.hold_stability "$RUNS/hold" "$RUNS/paper" --json results/hold_stability.json \
  > results/hold_stability.md

# The figures RESULTS.md shows: those of the runs with the defaults (hold / tank), first seed.
figure() { cp "$RUNS/hold/$1/figures/$2.png" "results/figures/$3.png"; }
mkdir -p results/figures
figure block_task1/0_K1_beta1.0_seed0 learning_curve block_task1_learning_curve
for name in learning_curve potential impedance lyapunov random_starts; do
  figure block_task2/0_K8_beta1.0_seed0 $name block_task2_$name
done
figure block_task3_path150/0_K8_beta1.0_seed0 potential block_task3_waypoints_potential
for name in learning_curve dof_growth exploration_std exploration_extent random_starts impedance lyapunov; do
  figure peg_in_hole_reaching/0_K2_beta10.0_seed0 $name peg_$name
done
