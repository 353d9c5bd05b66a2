# imogic_jax training: `python -m experiments.train [key=value ...]`.
# The task group sets the paper's per-task defaults of the top-level keys (K, beta, init, ...);
# anything given on the command line wins.
defaults:
  - _self_
  - task: block_task1
  - algo: imogic
  - backend: auto
  - robot: sim          # backend=robot only: the robot (sim or udp) and the safety limits
  - limits: default

K: 1                    # number of spring-damper components of i-MOGIC
beta: 1.0               # learning rate of eq. (7b)
num_samples: 15         # N_s, rollouts per iteration (paper: 15)
num_elites: 3           # N_e (paper: 3)
iterations: 50
seed: 0
num_seeds: 1            # independent searches in one compiled program (seeds seed .. seed+N-1)
init: uninformative     # or informative (paper, section V-B)
init_stiffness: 10.0    # mean base stiffness at initialisation (N/m, translation)
init_damping: null      # null: critically damped for the task's inertia at the start
init_rotation_stiffness: 4.0   # N m/rad, 6-D tasks
init_attractors: null   # or K points [[x, y], ...] in the goal frame: the attractors' initial mean
sharding: auto          # the rollouts over this process's devices: auto (when several), always (also one), never
stability: hold         # hold: every sampled set passes eq. (6) and the hold certificate; continuous: eq. (6) (the paper)
hold_margin: 2.0        # the certificate's upper damping bound holds at this multiple of the control period
passivity: tank         # tank: the passivity layer gates the held wrench; off: the paper's controller
tank_capacity: 5.0e-4   # the tank's start and largest level, as a fraction of V_0
checkpoints_to_keep: 3
checkpoint_every: 10    # iterations between checkpoints (the last one, and one at Ctrl-C, always); resume re-runs the rest
deploy: mean            # policy stored for deployment: distribution mean, or best_elite
num_random_starts: 5    # final policy evaluated from this many random initial states
video: true
figures: true
resume: false           # true: continue the run in hydra.run.dir; or the path of a run directory
stop_successes: null    # the paper's stopping condition on the robot: stop after an iteration with this many successes (10)
stop_plateau_iterations: 3   # ... once the mean return varied by at most stop_plateau_tolerance over this many changes (this + 1 iterations)
stop_plateau_tolerance: 0.05
distributed:            # one run over several processes (jax.distributed), the searches split among them
  coordinator: null     # host:port of process 0; auto: from the environment (SLURM, ...); null: one process
  num_processes: null   # with host:port: the number of processes (num_seeds a multiple of it)
  process_id: null      # with host:port: this process, 0 .. num_processes - 1 (0 writes the run's files)
  timeout_s: 60         # waiting for the coordinator and the other processes

hydra:
  job:
    chdir: false
  run:
    dir: outputs/${task.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${task.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_K${K}_beta${beta}_seed${seed}
