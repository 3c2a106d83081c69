//! Simulated Franka Panda with the HITL-TAMP task scenes, behaving like a ros2_control robot
//! with a camera (issue 3). This library has no ROS dependency; the `sim_robot` node (feature
//! `node`, on by default) puts the ROS interface of DESIGN.md over it.
//!
//! - [`world`]: the rapier3d scene (table, fixtures, dynamic objects, the kinematic arm), the
//!   stop-on-contact rule and the grasp rule;
//! - [`controllers`]: joint position, OSC and gripper controllers and the controller manager;
//! - [`sim`]: the [`Simulator`] (reset, deterministic stepping, sensors, task status);
//! - [`render`]: ray-cast point clouds and RGB images;
//! - [`noise`]: the paper's pose-noise levels and seeded Gaussian samples;
//! - [`convert`]: nalgebra ↔ rapier (glam) conversions;
//! - [`operator`]: the scripted operator, a synthetic human (sans I/O; the `scripted_operator`
//!   node puts ROS around it);
//! - `ros` (feature `node`): conversions to and from the node's ROS messages.

pub mod controllers;
pub mod convert;
pub mod noise;
pub mod operator;
pub mod render;
#[cfg(feature = "node")]
pub mod ros;
pub mod sim;
pub mod world;

pub use controllers::{CommandError, ControllerName, Strictness, SwitchError};
pub use noise::NoiseLevel;
pub use sim::{SimConfig, Simulator};

/// Errors of the simulator library.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The embedded Panda description did not load.
    #[error(transparent)]
    Panda(#[from] hitl_core::panda::PandaError),
    /// A kinematics call failed.
    #[error(transparent)]
    Kinematics(#[from] hitl_core::model::KinematicsError),
    /// The robot model lacks something the simulator needs.
    #[error("robot model: {0}")]
    Model(String),
    /// A task definition problem (loading, sampling, evaluating).
    #[error(transparent)]
    Task(#[from] hitl_core::task::TaskError),
    /// No shipped task has this name.
    #[error("unknown task {0:?}")]
    UnknownTask(String),
    /// The initial poses lack an object of the task.
    #[error("no initial pose for object {0:?}")]
    MissingPose(String),
    /// A bad configuration value.
    #[error("configuration: {0}")]
    Config(String),
}
