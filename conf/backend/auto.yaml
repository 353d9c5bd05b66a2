# Rollout engine: native mujoco.batch on CPU, MJX on an accelerator.
name: auto
