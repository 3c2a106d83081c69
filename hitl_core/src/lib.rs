//! The HITL-TAMP world model shared by every package (no ROS dependency).
//!
//! - [`se3`]: SE(3) helpers on nalgebra (URDF `xyz`/`rpy`, quaternions as (x, y, z, w), pose
//!   distances).
//! - [`model`]: a robot's kinematic tree from URDF (`urdf-rs`), validated, with forward
//!   kinematics of every link.
//! - [`chain`]: a serial chain between two links: tool pose and geometric Jacobian.
//! - [`ik`]: numerical inverse kinematics (damped least squares, joint limits, seeded random
//!   restarts).
//! - [`srdf`]: planning groups, named states and disabled collision pairs from an SRDF.
//! - [`geometry`]: spheres, capsules, boxes and cylinders with exact signed distances.
//! - [`collision`]: the robot as spheres in a world of fixtures, movable objects and a held
//!   object; boolean and distance queries (see that module for why it does not use parry3d).
//! - [`panda`]: the Franka Emika Panda description shipped with the crate.
//! - [`task`]: the paper's tasks as data (one TOML file per task in `tasks/`), validated on
//!   load: objects as compounds of primitives with sites and hinged links, initial regions
//!   (seeded sampling), goal literals (`Attached`, `GoodAttach`) and their success checks.

pub mod chain;
pub mod collision;
pub mod geometry;
pub mod ik;
pub mod model;
pub mod panda;
pub mod se3;
pub mod srdf;
pub mod task;

pub use chain::KinematicChain;
pub use collision::{CollisionWorld, RobotCollisionModel};
pub use ik::{IkParams, IkSolver};
pub use model::RobotModel;
