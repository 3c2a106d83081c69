//! HITL-TAMP ROS 2 interfaces.
//!
//! The types are generated at build time (by `hitl_idl_codegen`, from `build.rs`) from the
//! package's own `msg/`, `srv/` and `action/` files, the single source of truth that the
//! `rosidl_generate_interfaces` build of the same folder also uses. See the package README for
//! the interfaces and the generator.
//!
//! - [`msg`]: `ObjectState`, `ObjectStateArray`, `Literal`, `TaskState`, `PlanAction`,
//!   `Segment`, `RobotStatus`, `FleetStatus`.
//! - [`srv`]: `PlanTamp{Request,Response}`, `ResetScene…`, `EnqueueRobot…`, `ReleaseRobot…`,
//!   each with a marker type (`srv::PlanTamp`) implementing [`RosService`].
//! - [`action`]: `RunEpisode{Goal,Result,Feedback}` plus the wrapper messages
//!   (`RunEpisodeSendGoalRequest`, …), and the marker `action::RunEpisode` implementing
//!   [`RosAction`].
//! - [`std_ext`]: standard interfaces this project carries itself because
//!   `ros2-interfaces-jazzy-serde` lacks them or has them out of date:
//!   `controller_manager_msgs/srv/SwitchController` (Jazzy's, with the response `message`) and
//!   `sensor_msgs/msg/{PointCloud2, PointField, Image}` (whose `data` serializes in bulk).
//!
//! Nested standard types are those of [`ros2_interfaces_jazzy_serde`] (re-exported).
//!
//! With the default feature `ros2-client`, every type implements `ros2_client::Message`, and
//! [`RosMessage::message_type_name`], [`RosService::service_type_name`] and
//! [`RosAction::action_type_name`] give the names ros2-client wants. Without it
//! (`default-features = false`) the crate depends on neither ros2-client nor rustdds.

pub mod runtime;

pub use ros2_interfaces_jazzy_serde;
pub use runtime::{
    BoundKind, BoundsError, InterfaceType, RosAction, RosMessage, RosService, RosTypeName,
    Validate, WString,
};

include!(concat!(env!("OUT_DIR"), "/hitl_tamp_msgs.rs"));

/// Standard ROS 2 Jazzy interfaces generated from `std_interfaces/` (see the crate docs).
pub mod std_ext {
    include!(concat!(env!("OUT_DIR"), "/std_ext.rs"));
}

/// Types generated from `tests/grammar_fixture/` (every grammar construct), for unit tests.
#[cfg(test)]
// A fixture: the tests exercise the grammar constructs, not every generated type.
#[allow(dead_code)]
mod grammar_fixture {
    include!(concat!(env!("OUT_DIR"), "/grammar_fixture.rs"));
}

#[cfg(test)]
mod tests;
