# sensor_msgs/msg/PointCloud2 as in ROS 2 Jazzy: a point cloud as a packed binary blob.
#
# Carried by the project so that `data` (megabytes per cloud) serializes as one bulk copy.

# stamp: acquisition time; frame_id: frame of the point coordinates.
std_msgs/Header header
# Number of rows (1 for an unorganised cloud).
uint32 height
# Number of points per row (the number of points for an unorganised cloud).
uint32 width
# Layout of one point.
PointField[] fields
# Whether the point data is big-endian.
bool is_bigendian
# Size of one point, in bytes.
uint32 point_step
# Size of one row, in bytes.
uint32 row_step
# The points, height * row_step bytes.
uint8[] data
# True when no point is invalid (no NaN coordinates).
bool is_dense
