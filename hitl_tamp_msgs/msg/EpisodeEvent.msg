# Start or end of one TAMP-gated episode (`episode`, from the gate to the recorder and tools).
#
# The recorder opens a bag on START and closes it on END, writing task, seed, mode, outcome and
# operator into the bag's custom_data.

# Event: the episode starts (the scene has been reset).
uint8 START=0
# Event: the episode ended; `outcome` and `message` say how.
uint8 END=1

# stamp: when the event happened (the robot's clock).
std_msgs/Header header
# START or END.
uint8 event
# Id of the episode, unique per robot, e.g. "robot_0/0003" (as in Segment.episode_id).
string<=64 episode_id
# Robot name (its namespace without the leading slash), e.g. "robot_0".
string<=64 robot
# Task id, e.g. "square".
string<=64 task
# Seed of the scene reset.
uint32 seed
# Mode, as in RunEpisode's goal: HUMAN=0, POLICY=1, FULL_TELEOP=2.
uint8 mode
# Who performs the human actions, e.g. "scripted", "phone", "policy:<name>".
string<=64 operator
# For END: the outcome, as in RunEpisode's result constants (SUCCESS=0, TAMP_FAILURE=1, ...);
# 0 and meaningless for START.
uint8 outcome
# For END: human-readable detail of the outcome.
string message
