# The state of one object of a task scene, as the simulator knows it or perception estimates it.
#
# Sent inside ObjectStateArray on `objects/ground_truth` (simulator) and `objects/estimated`
# (perception). The pose is expressed in the frame named by the array's header (the robot base
# frame in this system). Lengths are in metres, orientations are unit quaternions (x, y, z, w).

# Status: the object was seen in the current observation and the pose is current.
uint8 VISIBLE=0
# Status: the object is not seen now (e.g. hidden by the gripper); the pose is the last estimate.
uint8 OCCLUDED=1
# Status: the task expects this object but it has not been found; the pose is meaningless.
uint8 MISSING=2
# Status: a segmented cluster that matched no known object model; `name` is a generated id.
uint8 UNMATCHED=3

# Instance name in the task, as used in TAMP literals and plan arguments (e.g. "nut", "peg").
string<=64 name
# Model (kind) id from the task definition, e.g. "square_nut", "square_peg", "cube".
string<=64 kind
# Pose of the object's model frame in the header frame (position in m, orientation x y z w).
geometry_msgs/Pose pose
# One of VISIBLE, OCCLUDED, MISSING, UNMATCHED.
uint8 status 0
# Association confidence, dimensionless in [0, 1] (1 for ground truth).
float32 confidence 1.0
# ICP fitness, dimensionless in [0, 1]: the fraction of model points with a scene point within
# the correspondence distance (1 for ground truth).
float32 fitness 1.0
# RMS distance of the ICP inlier correspondences, in m (0 for ground truth).
float32 inlier_rmse_m 0.0
# Mean colour of the matched points as linear RGB, each channel in [0, 1] (the model's colour
# for ground truth).
float32[3] mean_rgb [0.0, 0.0, 0.0]
