# Each rollout on a robot, one after another, through the executor (learning on the robot,
# Khader et al. sec. V-C); the robot and limits groups say which robot. docs/executor.md.
name: robot
