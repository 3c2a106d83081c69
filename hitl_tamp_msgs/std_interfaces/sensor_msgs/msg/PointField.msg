# sensor_msgs/msg/PointField as in ROS 2 Jazzy: one channel of the points in a PointCloud2.

# Datatype: int8.
uint8 INT8=1
# Datatype: uint8.
uint8 UINT8=2
# Datatype: int16.
uint8 INT16=3
# Datatype: uint16.
uint8 UINT16=4
# Datatype: int32.
uint8 INT32=5
# Datatype: uint32.
uint8 UINT32=6
# Datatype: float32.
uint8 FLOAT32=7
# Datatype: float64.
uint8 FLOAT64=8

# Channel name, e.g. "x", "y", "z", "rgb".
string name
# Byte offset of the channel from the start of a point.
uint32 offset
# Element type (one of the datatype constants above).
uint8 datatype
# Number of elements in the channel.
uint32 count
