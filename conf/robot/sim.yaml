# The simulated robot: the task's MJCF in native MuJoCo in its own process, paced to real time
# (python -m imogic_jax.executor.sim_robot), started and stopped by the executor.
kind: sim
task: null               # the task the robot is set up for; null: the checkpoint's
address: ""              # the simulated robot's address is its own (it binds a free loopback port)
bind: 127.0.0.1:0        # the executor's address
gravity: robot           # robot: the simulated robot compensates gravity (sim.gravcomp); executor: the command adds it
first_state_timeout_s: 30.0    # arming waits this long for the first state
sim:                     # imogic_jax.executor.sim_robot.SimConfig
  idle_timeout_s: 30.0   # it ends by itself after this long without a command
  command_timeout_s: 0.05  # without a command for this long it holds by itself
  start: nominal         # nominal: the task's start; or comma-separated joint positions
  contacts: true
  gravcomp: true         # false: gravity left to the executor (gravity=executor)
  cpu: -1                # pin it to this CPU (-1: any)
  seed: 0                # of the fault injection's random numbers
  drop: 0.0              # probability of dropping a state packet
  latency_ms: 0.0        # added one-way delay of the states
  jitter_ms: 0.0         # uniform +- jitter on that delay
  nan_at_s: -1.0         # from this time on (s; -1: never) ...
  nan_packets: 0         # ... this many states carry NaN
  stall_at_s: -1.0       # at this time the process freezes ...
  stall_ms: 0.0          # ... for this long (neither steps nor sends)
  disconnect_at_s: -1.0  # it stops sending and exits at this time
  push_at_s: -1.0        # an external force on the tool from this time ...
  push_force: 0.0        # ... of this many N along +x of the world ...
  push_ms: 0.0           # ... for this long
