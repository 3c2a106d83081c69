std_msgs/Header header
string<=64 active_robot
string<=64[] queue
hitl_tamp_msgs/RobotStatus[] robots
float64 operator_busy_s
float64 operator_idle_s
float64 operator_busy_fraction
uint32 demos_completed
string[] dropped_robots
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: hitl_tamp_msgs/RobotStatus
uint8 IDLE=0
uint8 PLANNING=1
uint8 TAMP=2
uint8 WAITING_FOR_OPERATOR=3
uint8 HUMAN=4
uint8 POLICY=5
uint8 LOST=6
string<=64 robot
uint8 phase
string<=64 needed_action
float64 waiting_s
uint32 demos_completed
uint32 episodes_completed
