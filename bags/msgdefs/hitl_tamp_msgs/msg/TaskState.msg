std_msgs/Header header
string<=64 task
uint32 seed
hitl_tamp_msgs/Literal[] holding
bool success
uint64 step
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: hitl_tamp_msgs/Literal
string<=64 predicate
string<=64[<=8] args
bool negated
