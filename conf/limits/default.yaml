# The executor's safety limits (imogic_jax.executor.safety.Limits); every one is checked at every tick.
stale_periods: 2.0       # a state older than this many periods: command HOLD
state_timeout_s: 0.1     # a state older than this: stop
# The next four: null takes the task's (Task.safety_limits, sized for the simulated tasks); set a
# real robot's own.
speed: null              # m/s, the largest |sd[:3]|
angular_speed: null      # rad/s, the largest |sd[3:]| (6-D tasks)
torque: null             # N m (N for a slide) per joint; larger torques are clipped
wrench: null             # the largest |u|; a larger wrench is scaled down
clip_ticks: 10           # clipping for more ticks in a row than this: stop
tank_deficit: 0.1        # a tank below -max(tank_deficit V_0, tank_floor): stop
tank_floor: 1.0e-3       # J, the least deficit that stops (a start at rest near the goal has V_0 ~ 0)
workspace_margin: 0.05   # m (rad) added on every side of the task's workspace box; leaving it: stop
contact_force: 1.0       # N; a measured force above it counts as contact (for the report, not a stop)
