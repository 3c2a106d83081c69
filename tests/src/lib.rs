//! Integration tests and the launch-less harness of HITL-TAMP.
