# sensor_msgs/msg/Image as in ROS 2 Jazzy: an uncompressed image.
#
# Carried by the project so that `data` serializes as one bulk copy.

# stamp: acquisition time; frame_id: the camera's optical frame.
std_msgs/Header header
# Image height, in pixels (rows).
uint32 height
# Image width, in pixels (columns).
uint32 width
# Pixel encoding, e.g. "rgb8", "mono8", "32FC1".
string encoding
# Whether multi-byte pixel data is big-endian (0 or 1).
uint8 is_bigendian
# Size of one row, in bytes.
uint32 step
# The pixels, step * height bytes.
uint8[] data
