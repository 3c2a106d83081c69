# What holds in the scene with respect to the task's goal (`task_state`, from the simulator).

# stamp: simulation time of the state.
std_msgs/Header header
# Task id, e.g. "square", "coffee", "tool_hang".
string<=64 task
# Seed of the reset that started the current episode.
uint32 seed
# The goal literals that hold now (e.g. Attached(nut, peg)); literals not listed do not hold.
Literal[] holding
# Whether every success condition of the task holds.
bool success
# Control steps since the last reset (one step per control period, 20 Hz by default).
uint64 step
