# @package _global_
# 7-DOF peg-in-hole of Khader et al., section V-B; the paper's settings.
K: 2
beta: 10.0
init: informative
# null: the paper's informative scheme computed for this arm (search.reaching_stiffness: critically
# damped free motion that reaches 1% of the start distance in the 2 s episode), about
# diag(110, 48, 74) N/m; the authors' YuMi gave them 200 I. RESULTS.md compares 100-400 I.
init_stiffness: null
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
