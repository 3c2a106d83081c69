# Start or end of one segment of an episode (`segment`, from the gate to the recorder).
#
# An episode is a sequence of segments: TAMP segments (planned motion), HUMAN segments
# (teleoperation of a human action) and POLICY segments (a learned policy doing it).

# Kind: planned execution by TAMP.
uint8 TAMP=0
# Kind: a human action under teleoperation.
uint8 HUMAN=1
# Kind: a human action performed by a learned policy.
uint8 POLICY=2

# Event: the segment starts.
uint8 START=0
# Event: the segment ends.
uint8 END=1

# stamp: when the event happened (the robot's clock).
std_msgs/Header header
# Id of the episode, unique per robot, e.g. "robot_0/0003".
string<=64 episode_id
# Index of the segment in the episode, from 0, in order of start.
uint32 segment_index
# TAMP, HUMAN or POLICY.
uint8 kind
# START or END.
uint8 event
# The action the segment executes: for HUMAN and POLICY the human action; for TAMP the first
# action of the segment.
string<=64 action
# That action's ground arguments.
string<=64[] action_args
# For END: whether the segment achieved its purpose (for HUMAN/POLICY: the action's effects
# hold). Always false for START.
bool success false
