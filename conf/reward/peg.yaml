# Reward weights of the peg-in-hole: the authors' (imogic_jax.tasks.peg.PegReward; tests check
# that these equal its defaults).
distance_weight: 1.0
log_weight: 2.0
log_offset: 1.0e-5
force_weight: 0.01
velocity_weight: 0.1
final_weight: 20.0
