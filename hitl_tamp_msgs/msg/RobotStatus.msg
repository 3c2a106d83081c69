# The fleet queue's view of one robot (an entry of FleetStatus).

# Phase: no episode running.
uint8 IDLE=0
# Phase: waiting for a plan from the planner.
uint8 PLANNING=1
# Phase: executing planned (non-human) actions.
uint8 TAMP=2
# Phase: queued, waiting for the operator.
uint8 WAITING_FOR_OPERATOR=3
# Phase: the operator controls this robot.
uint8 HUMAN=4
# Phase: a learned policy performs the human action.
uint8 POLICY=5
# Phase: the robot stopped answering and was dropped.
uint8 LOST=6

# Robot name (its namespace without the leading slash), e.g. "robot_0".
string<=64 robot
# One of the phase constants above.
uint8 phase
# The human action it is waiting for or doing, e.g. "attach" ("" otherwise).
string<=64 needed_action
# Time it has spent in the queue for the current request, in s (0 when not queued).
float64 waiting_s
# Demonstrations (completed human segments) collected on this robot.
uint32 demos_completed
# Episodes this robot has finished (any outcome).
uint32 episodes_completed
