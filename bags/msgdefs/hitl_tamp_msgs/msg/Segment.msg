uint8 TAMP=0
uint8 HUMAN=1
uint8 POLICY=2
uint8 START=0
uint8 END=1
std_msgs/Header header
string<=64 episode_id
uint32 segment_index
uint8 kind
uint8 event
string<=64 action
string<=64[] action_args
bool success
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
