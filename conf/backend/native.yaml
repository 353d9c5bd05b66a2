# Native MuJoCo, each rollout one compiled program (the physics through a C++ kernel built on first
# use, on MuJoCo's thread pool): the fastest engine on a CPU.
name: native
