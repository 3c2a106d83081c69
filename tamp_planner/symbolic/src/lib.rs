//! Symbolic half of the TAMP planner (PDDL + PDDLStream, search, adaptive stream algorithm).
