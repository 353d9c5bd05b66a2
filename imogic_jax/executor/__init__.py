"""The real-robot executor: one certified i-MOGIC policy at a fixed rate against a robot over UDP.

    python -m imogic_jax.executor checkpoint=RUN_DIR robot=sim       # docs/executor.md

The layers, from the wire up:

- `protocol`: the robot protocol's messages (docs/robot_protocol.md); `transport`: a UDP
  endpoint that drops and counts what is malformed, foreign or stale; `link`: the newest state
  of a robot and the simulated robot as a child process; `sim_robot`: that simulated robot.
- `controller`: the control law at one tick in float64 NumPy (the task's kinematics through
  MuJoCo, the policy, the passivity layer, the torques); `safety`: the limits and the checks
  that stop; `timing`: absolute deadlines and the real-time settings; `log`: the per-tick
  Parquet log, the report and its figure.
- `loop`: the fixed-rate loop; `arming`: what refuses a deployment before the first command;
  `session`: one deployment, start to stop; `config`: its validated configuration.
- `robot_rollouts`: learning on the robot, a rollout engine for `backend=robot` training.
"""
