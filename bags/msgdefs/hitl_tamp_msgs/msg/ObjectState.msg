uint8 VISIBLE=0
uint8 OCCLUDED=1
uint8 MISSING=2
uint8 UNMATCHED=3
string<=64 name
string<=64 kind
geometry_msgs/Pose pose
uint8 status
float32 confidence
float32 fitness
float32 inlier_rmse_m
float32[3] mean_rgb
================================================================================
MSG: geometry_msgs/Pose
geometry_msgs/Point position
geometry_msgs/Quaternion orientation
================================================================================
MSG: geometry_msgs/Point
float64 x
float64 y
float64 z
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w
