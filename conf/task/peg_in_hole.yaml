# @package _global_
# 7-DOF peg-in-hole of Khader et al., section V-B; the paper's settings.
K: 2
beta: 10.0
init: informative
init_stiffness: 200.0           # N/m, translation (paper: 200 I)
init_rotation_stiffness: 20.0   # N m/rad; the authors used 4 (RESULTS.md: with 4 no seed succeeds here)
# Reward weights: the authors' (imogic_jax.tasks.peg.PegReward).
task:
  name: peg_in_hole
  reward:
    quadratic: 1.0
    log: 2.0
    log_offset: 1.0e-5
    velocity: 0.1
    force: 0.01
    final_multiplier: 20.0
