uint8 START=0
uint8 END=1
std_msgs/Header header
uint8 event
string<=64 episode_id
string<=64 robot
string<=64 task
uint32 seed
uint8 mode
string<=64 operator
uint8 outcome
string message
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
