# @package _global_
defaults:
  - /reward@task.reward: block
# 2-D block insertion, Task 1 of Khader et al. (0.5 mm clearance, 1 s); the paper's settings.
K: 1
beta: 1.0
init: uninformative
init_stiffness: 10.0     # N/m, the authors' block script
task:
  name: block_task1
