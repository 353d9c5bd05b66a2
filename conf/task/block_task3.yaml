# @package _global_
defaults:
  - /reward@task.reward: block
# 2-D block insertion, Task 3 of Khader et al. (2 mm clearance, 2 s); the paper's Task 2 settings
# (the paper did not solve Task 3, even with K = 16).
K: 8
beta: 1.0
init: uninformative
init_stiffness: 10.0     # N/m, the authors' block script
task:
  name: block_task3
