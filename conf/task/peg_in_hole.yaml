# @package _global_
defaults:
  - /reward@task.reward: peg
# 7-DOF peg-in-hole of Khader et al., section V-B; the paper's settings.
K: 2
beta: 10.0
init: informative
# null: the paper's informative scheme computed for this arm (search.reaching_stiffness: critically
# damped free motion that reaches 1% of the start distance in the 2 s episode), about
# diag(110, 48, 74) N/m; the authors' YuMi gave them 200 I. RESULTS.md compares 100-400 I.
init_stiffness: null
init_rotation_stiffness: 20.0   # N m/rad; the authors used 4 (RESULTS.md: with 4 no seed succeeds here)
task:
  name: peg_in_hole
