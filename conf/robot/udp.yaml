# A robot, or a bridge to one (libfranka, ros2_control, EGM, RTDE), speaking the robot protocol
# of docs/robot_protocol.md at `address`; the executor accepts states from that address only.
kind: udp
task: null               # the task the robot is set up for (required by the executor; training: the task trained)
address: 127.0.0.1:47002
bind: 127.0.0.1:47001    # the executor's own address: loopback unless the robot is on another host
gravity: robot           # robot: it compensates gravity itself; executor: the command adds it
first_state_timeout_s: 30.0    # arming waits this long for the first state
