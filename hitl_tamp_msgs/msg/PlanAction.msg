# One action of a TAMP plan, as the planner returns it and the gate executes it.

# Gripper after the trajectory: leave it as it is.
int8 GRIPPER_UNCHANGED=0
# Gripper after the trajectory: open it (command -1).
int8 GRIPPER_OPEN=1
# Gripper after the trajectory: close it (command +1).
int8 GRIPPER_CLOSE=2

# Action name as in the PDDL domain, e.g. "move", "pick", "place", "attach".
string<=64 name
# Ground arguments in the action's parameter order (objects, and ids of sampled poses, grasps
# and configurations).
string<=64[] args
# True for a human action (e.g. attach): it is not executed by TAMP but handed to the operator
# (or the policy); `trajectory` is then empty and `effects` say when it is done.
bool is_human
# For a motion action: joint positions (rad), velocities (rad/s) and accelerations (rad/s^2)
# sampled at the control rate, with time_from_start; empty (no points) for other actions.
trajectory_msgs/JointTrajectory trajectory
# What to do with the gripper once the trajectory has been executed (GRIPPER_* constants).
int8 gripper_after 0
# The literals the action makes true (or false, when negated); for a human action these are
# watched in the observed state to detect its completion.
Literal[] effects
# Whether the executor must ask for a new plan after this action (always true after a human
# action, whose outcome TAMP planned only optimistically).
bool replan_after false
