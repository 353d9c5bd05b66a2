# Reward weights of the block insertions (imogic_jax.tasks.block.BlockReward documents the choice;
# tests check that these equal its defaults).
distance_weight: 1.0
log_weight: 2.0
log_offset: 1.0e-5
force_weight: 1.0e-6
final_weight: 20.0
