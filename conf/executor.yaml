# imogic_jax executor: `python -m imogic_jax.executor checkpoint=PATH [robot=sim|udp] [key=value ...]`.
# Runs one deterministic policy of a training checkpoint on a robot at a fixed rate, behind the
# passivity layer, with the limits of the `limits` group; docs/executor.md.
defaults:
  - _self_
  - robot: sim
  - limits: default

checkpoint: ???          # a run directory of the training CLI, or its checkpoints/
K: null                  # the K this deployment expects; null: any
policy: deploy           # deploy (the run's stored policy), mean, best_elite, or an index into the last population
duration_s: 5.0
rate_hz: 100.0           # the hold certificate is re-verified at 1 / rate_hz
passivity: tank          # tank: the passivity layer gates the held wrench; off: it only records
tank_capacity: null      # Z_0 as a fraction of V_0; null: the training run's
goal: null               # the policy's goal in the task's goal frame (D numbers), for rehearsals; null: the origin
stop_on_success: false
realtime_priority: null  # SCHED_FIFO priority 1..99 (needs CAP_SYS_NICE); null: the default scheduler
cpu: null                # pin the loop to this CPU; null: any
progress_s: 1.0          # a progress line every this many seconds; 0: none

hydra:
  job:
    chdir: false
  run:
    dir: outputs/executor/${now:%Y-%m-%d_%H-%M-%S}
