//! Learned policies deployed inside the TAMP-gated loop.
//!
//! Not implemented yet: policy models, training and the `policy_runner` node will live here.
