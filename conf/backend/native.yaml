# Native MuJoCo (mujoco.batch.Batch on a C thread pool): the fastest on a CPU at N_s = 15.
name: native
