int8 GRIPPER_UNCHANGED=0
int8 GRIPPER_OPEN=1
int8 GRIPPER_CLOSE=2
string<=64 name
string<=64[] args
bool is_human
trajectory_msgs/JointTrajectory trajectory
int8 gripper_after
hitl_tamp_msgs/Literal[] effects
bool replan_after
================================================================================
MSG: trajectory_msgs/JointTrajectory
std_msgs/Header header
string[] joint_names
trajectory_msgs/JointTrajectoryPoint[] points
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: trajectory_msgs/JointTrajectoryPoint
float64[] positions
float64[] velocities
float64[] accelerations
float64[] effort
builtin_interfaces/Duration time_from_start
================================================================================
MSG: builtin_interfaces/Duration
int32 sec
uint32 nanosec
================================================================================
MSG: hitl_tamp_msgs/Literal
string<=64 predicate
string<=64[<=8] args
bool negated
