# @package _global_
defaults:
  - /reward@task.reward: block
# 2-D block insertion, Task 2 of Khader et al. (2 mm clearance, 2 s); the paper's settings.
K: 8
beta: 1.0
init: uninformative
init_stiffness: 10.0     # N/m, the authors' block script
task:
  name: block_task2
