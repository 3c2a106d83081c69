# State of the fleet queue of one operator (`/fleet/status`, at 2 Hz or more).

# stamp: when the status was computed.
std_msgs/Header header
# The robot the operator controls now ("" when the operator is idle).
string<=64 active_robot
# Robots waiting for the operator, first in line first.
string<=64[] queue
# Every robot the queue knows about.
RobotStatus[] robots
# Time the operator has spent controlling robots since the queue started, in s.
float64 operator_busy_s
# Time the operator has spent with no robot to serve since the queue started, in s.
float64 operator_idle_s
# operator_busy_s / (operator_busy_s + operator_idle_s), dimensionless in [0, 1].
float64 operator_busy_fraction
# Demonstrations completed by this operator, all robots together.
uint32 demos_completed
# Robots dropped from the queue (node gone, goal cancelled), with the reason, e.g.
# "robot_2: no heartbeat for 1.0 s". Kept for the whole run.
string[] dropped_robots
