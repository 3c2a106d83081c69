# All objects of a scene at one instant (`objects/ground_truth`, `objects/estimated`).

# stamp: time of the observation the states describe; frame_id: the frame of every pose below.
std_msgs/Header header
# One entry per object (task objects first, then UNMATCHED clusters).
ObjectState[] objects
