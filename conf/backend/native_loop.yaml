# Native MuJoCo on mujoco.batch.Batch with a jitted call per control step: the native engine's
# physics without its C++ kernel (for machines without a C++ compiler, and the runs of RESULTS.md).
name: native_loop
