# @package _global_
# 2-D block insertion, Task 3 of Khader et al. (2 mm clearance, 2 s); the paper's Task 2 settings
# (the paper did not solve Task 3, even with K = 16).
K: 8
beta: 1.0
init: uninformative
init_stiffness: 10.0     # N/m, the authors' block script
# Reward weights (imogic_jax.tasks.block.BlockReward documents the choice).
task:
  name: block_task3
  reward:
    distance_weight: 1.0
    log_weight: 2.0
    log_offset: 1.0e-5
    force_weight: 1.0e-6
    final_weight: 20.0
