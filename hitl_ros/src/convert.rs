//! Message ↔ core-type conversions, done once for every node.
//!
//! Nodes receive messages at their edge and hand `hitl_core` types to their libraries; these
//! functions are that edge. Every conversion *from* a message validates what a remote peer could
//! get wrong (non-finite numbers, a quaternion that is not a rotation, a JointState whose arrays
//! disagree, a joint the robot needs but the message lacks, duplicate object names) and says what
//! is wrong in a message a user can act on; conversions *to* messages cannot fail.
//!
//! Conventions: SI units, radians, quaternions (x, y, z, w) as in ROS messages. A quaternion is
//! accepted when its norm is within [`QUATERNION_NORM_TOLERANCE`] of 1 and is then normalised:
//! publishers round, but a quaternion of norm 0.5 is a bug upstream, not a rotation.
//!
//! These are plain functions over the serde message structs: no DDS is needed to use or test them.

use std::collections::BTreeMap;

use hitl_core::se3::{self, Pose};
use hitl_tamp_msgs::msg::{ObjectState, ObjectStateArray};
use ros2_interfaces_jazzy_serde::{
    builtin_interfaces::msg::Time,
    geometry_msgs::msg::{Point, Pose as PoseMsg, Quaternion, Twist, Vector3},
    sensor_msgs::msg::JointState,
    std_msgs::msg::Header,
};

/// How far from 1 a received quaternion's norm may be before it is rejected.
pub const QUATERNION_NORM_TOLERANCE: f64 = 1e-3;

/// Why a received message could not be converted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConvertError {
    /// A field holds NaN or ±infinity.
    #[error("{field} is not finite: {value}")]
    NonFinite {
        /// The field, e.g. `pose.position.x`.
        field: String,
        /// The offending value.
        value: f64,
    },
    /// A quaternion whose norm is too far from 1 to be a rotation.
    #[error(
        "{field} is not a unit quaternion: (x, y, z, w) = {xyzw:?} has norm {norm}, more than \
         {QUATERNION_NORM_TOLERANCE} from 1"
    )]
    NotUnitQuaternion {
        /// The field, e.g. `objects[2].pose.orientation`.
        field: String,
        /// The received components.
        xyzw: [f64; 4],
        /// Their norm.
        norm: f64,
    },
    /// JointState arrays of different lengths (`position` must match `name`; `velocity` and
    /// `effort` must match or be empty, as sensor_msgs/JointState says).
    #[error("JointState: `{array}` has {len} entries but `name` has {names}")]
    JointStateLength {
        /// The array that disagrees.
        array: &'static str,
        /// Its length.
        len: usize,
        /// The length of `name`.
        names: usize,
    },
    /// A joint the caller needs is not in the JointState.
    #[error("JointState has no joint `{joint}` (it has: {available})")]
    MissingJoint {
        /// The joint asked for.
        joint: String,
        /// The joints the message has, comma-separated.
        available: String,
    },
    /// The same joint or object name twice in one message.
    #[error("{what} `{name}` appears more than once")]
    Duplicate {
        /// `joint` or `object`.
        what: &'static str,
        /// The repeated name.
        name: String,
    },
    /// The caller's names and values differ in length (a programming error at the call site).
    #[error("{values} values for {names} joint names")]
    LengthMismatch {
        /// Number of names.
        names: usize,
        /// Number of values.
        values: usize,
    },
}

fn finite(field: impl FnOnce() -> String, value: f64) -> Result<f64, ConvertError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(ConvertError::NonFinite {
            field: field(),
            value,
        })
    }
}

fn vector3(field: &str, x: f64, y: f64, z: f64) -> Result<[f64; 3], ConvertError> {
    Ok([
        finite(|| format!("{field}.x"), x)?,
        finite(|| format!("{field}.y"), y)?,
        finite(|| format!("{field}.z"), z)?,
    ])
}

/// A `geometry_msgs/Pose` as a core [`Pose`]; `field` names the pose in errors.
pub fn pose_from_msg(msg: &PoseMsg, field: &str) -> Result<Pose, ConvertError> {
    let p = &msg.position;
    let xyz = vector3(&format!("{field}.position"), p.x, p.y, p.z)?;
    let o = &msg.orientation;
    let xyzw = [o.x, o.y, o.z, o.w];
    for (value, axis) in xyzw.iter().zip(["x", "y", "z", "w"]) {
        finite(|| format!("{field}.orientation.{axis}"), *value)?;
    }
    let norm = xyzw.iter().map(|c| c * c).sum::<f64>().sqrt();
    if (norm - 1.0).abs() > QUATERNION_NORM_TOLERANCE {
        return Err(ConvertError::NotUnitQuaternion {
            field: format!("{field}.orientation"),
            xyzw,
            norm,
        });
    }
    // Finite with a norm near 1: se3 cannot reject it.
    se3::pose_from_xyz_quat_xyzw(xyz, xyzw).map_err(|_| ConvertError::NotUnitQuaternion {
        field: format!("{field}.orientation"),
        xyzw,
        norm,
    })
}

/// A core [`Pose`] as a `geometry_msgs/Pose`.
pub fn pose_to_msg(pose: &Pose) -> PoseMsg {
    let (xyz, xyzw) = se3::pose_to_xyz_quat_xyzw(pose);
    PoseMsg {
        position: Point {
            x: xyz[0],
            y: xyz[1],
            z: xyz[2],
        },
        orientation: Quaternion {
            x: xyzw[0],
            y: xyzw[1],
            z: xyzw[2],
            w: xyzw[3],
        },
    }
}

/// An end-effector twist, linear (m/s) then angular (rad/s), in the message's frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TwistCmd {
    /// Linear velocity, m/s.
    pub linear_m_per_s: [f64; 3],
    /// Angular velocity, rad/s.
    pub angular_rad_per_s: [f64; 3],
}

/// A `geometry_msgs/Twist` as a [`TwistCmd`], rejecting non-finite components.
pub fn twist_from_msg(msg: &Twist) -> Result<TwistCmd, ConvertError> {
    let l = &msg.linear;
    let a = &msg.angular;
    Ok(TwistCmd {
        linear_m_per_s: vector3("twist.linear", l.x, l.y, l.z)?,
        angular_rad_per_s: vector3("twist.angular", a.x, a.y, a.z)?,
    })
}

/// A [`TwistCmd`] as a `geometry_msgs/Twist`.
pub fn twist_to_msg(twist: &TwistCmd) -> Twist {
    let [lx, ly, lz] = twist.linear_m_per_s;
    let [ax, ay, az] = twist.angular_rad_per_s;
    Twist {
        linear: Vector3 {
            x: lx,
            y: ly,
            z: lz,
        },
        angular: Vector3 {
            x: ax,
            y: ay,
            z: az,
        },
    }
}

fn check_joint_state(msg: &JointState) -> Result<(), ConvertError> {
    let names = msg.name.len();
    if msg.position.len() != names {
        return Err(ConvertError::JointStateLength {
            array: "position",
            len: msg.position.len(),
            names,
        });
    }
    for (array, len) in [
        ("velocity", msg.velocity.len()),
        ("effort", msg.effort.len()),
    ] {
        if len != 0 && len != names {
            return Err(ConvertError::JointStateLength { array, len, names });
        }
    }
    for (i, name) in msg.name.iter().enumerate() {
        if msg.name[..i].contains(name) {
            return Err(ConvertError::Duplicate {
                what: "joint",
                name: name.clone(),
            });
        }
    }
    Ok(())
}

/// The positions of `joints`, in that order, from a JointState that may list its joints in any
/// order and may carry more joints than asked for (e.g. the fingers).
pub fn joint_positions_from_msg<S: AsRef<str>>(
    msg: &JointState,
    joints: &[S],
) -> Result<Vec<f64>, ConvertError> {
    check_joint_state(msg)?;
    joints
        .iter()
        .map(|joint| {
            let joint = joint.as_ref();
            let i = msg.name.iter().position(|n| n == joint).ok_or_else(|| {
                ConvertError::MissingJoint {
                    joint: joint.to_owned(),
                    available: msg.name.join(", "),
                }
            })?;
            finite(
                || format!("JointState position of `{joint}`"),
                msg.position[i],
            )
        })
        .collect()
}

/// A JointState with `names` and `positions` (and `velocities` unless empty), stamped `stamp`.
pub fn joint_state_to_msg<S: AsRef<str>>(
    stamp: Time,
    names: &[S],
    positions: &[f64],
    velocities: &[f64],
) -> Result<JointState, ConvertError> {
    if positions.len() != names.len() {
        return Err(ConvertError::LengthMismatch {
            names: names.len(),
            values: positions.len(),
        });
    }
    if !velocities.is_empty() && velocities.len() != names.len() {
        return Err(ConvertError::LengthMismatch {
            names: names.len(),
            values: velocities.len(),
        });
    }
    Ok(JointState {
        header: Header {
            stamp,
            frame_id: String::new(),
        },
        name: names.iter().map(|n| n.as_ref().to_owned()).collect(),
        position: positions.to_vec(),
        velocity: velocities.to_vec(),
        effort: Vec::new(),
    })
}

/// The poses of the objects an ObjectStateArray reports as seen (`VISIBLE` or `OCCLUDED`), by
/// name. `MISSING` and `UNMATCHED` objects carry no usable pose and are left out, so a caller
/// cannot mistake a placeholder for a measurement.
pub fn object_poses_from_msg(
    msg: &ObjectStateArray,
) -> Result<BTreeMap<String, Pose>, ConvertError> {
    let mut poses = BTreeMap::new();
    for (i, object) in msg.objects.iter().enumerate() {
        if object.status != ObjectState::VISIBLE && object.status != ObjectState::OCCLUDED {
            continue;
        }
        let pose = pose_from_msg(&object.pose, &format!("objects[{i}].pose"))?;
        if poses.insert(object.name.clone(), pose).is_some() {
            return Err(ConvertError::Duplicate {
                what: "object",
                name: object.name.clone(),
            });
        }
    }
    Ok(poses)
}

/// A visible object at `pose`, with full confidence (ground truth, or a caller that fills the
/// perception fields afterwards).
pub fn object_state_to_msg(name: &str, kind: &str, pose: &Pose) -> ObjectState {
    ObjectState {
        name: name.to_owned(),
        kind: kind.to_owned(),
        pose: pose_to_msg(pose),
        status: ObjectState::VISIBLE,
        ..ObjectState::default()
    }
}

/// A `builtin_interfaces/Time` from nanoseconds since the epoch (of whatever clock gave them):
/// seconds floored, so the nanoseconds are always in `0..1e9`, saturating at `i32::MAX` s.
pub fn time_from_nanos(nanos: i64) -> Time {
    Time {
        sec: i32::try_from(nanos.div_euclid(1_000_000_000)).unwrap_or(i32::MAX),
        nanosec: u32::try_from(nanos.rem_euclid(1_000_000_000)).unwrap_or(0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, UnitQuaternion, Vector3 as V3};

    fn sample_pose() -> Pose {
        Isometry3::from_parts(
            V3::new(0.23, -0.1, 0.85).into(),
            UnitQuaternion::from_euler_angles(0.1, -0.4, 2.5),
        )
    }

    #[test]
    fn pose_round_trips_through_the_message() {
        let pose = sample_pose();
        let back = pose_from_msg(&pose_to_msg(&pose), "pose").unwrap();
        let d = se3::pose_distance(&pose, &back);
        assert!(d.position_m < 1e-12 && d.angle_rad < 1e-9, "{d:?}");
    }

    #[test]
    fn slightly_denormalised_quaternion_is_normalised() {
        let mut msg = pose_to_msg(&sample_pose());
        msg.orientation.w *= 1.0005;
        let pose = pose_from_msg(&msg, "pose").unwrap();
        assert!((pose.rotation.quaternion().norm() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn non_unit_and_non_finite_poses_are_rejected_with_the_field_named() {
        let mut msg = pose_to_msg(&sample_pose());
        msg.orientation = Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 0.5,
        };
        let err = pose_from_msg(&msg, "objects[1].pose").unwrap_err();
        assert!(
            matches!(err, ConvertError::NotUnitQuaternion { ref field, .. } if field == "objects[1].pose.orientation")
        );
        assert!(err.to_string().contains("norm 0.5"), "{err}");

        let mut msg = pose_to_msg(&sample_pose());
        msg.position.y = f64::NAN;
        let err = pose_from_msg(&msg, "ee").unwrap_err();
        assert!(
            matches!(err, ConvertError::NonFinite { ref field, .. } if field == "ee.position.y")
        );
    }

    #[test]
    fn twist_rejects_nan_and_round_trips() {
        let cmd = TwistCmd {
            linear_m_per_s: [0.1, -0.2, 0.05],
            angular_rad_per_s: [0.0, 0.3, -1.0],
        };
        assert_eq!(twist_from_msg(&twist_to_msg(&cmd)).unwrap(), cmd);
        let mut msg = twist_to_msg(&cmd);
        msg.angular.z = f64::INFINITY;
        let err = twist_from_msg(&msg).unwrap_err();
        assert!(
            matches!(err, ConvertError::NonFinite { ref field, .. } if field == "twist.angular.z")
        );
    }

    fn joint_state(names: &[&str], positions: &[f64]) -> JointState {
        joint_state_to_msg(Time::default(), names, positions, &[]).unwrap()
    }

    #[test]
    fn joint_positions_are_picked_by_name_in_the_caller_order() {
        let msg = joint_state(&["finger", "j2", "j1"], &[0.04, -0.5, 0.25]);
        assert_eq!(
            joint_positions_from_msg(&msg, &["j1", "j2"]).unwrap(),
            vec![0.25, -0.5]
        );
    }

    #[test]
    fn bad_joint_states_are_rejected_with_an_actionable_message() {
        let msg = joint_state(&["j1", "j2"], &[0.0, 1.0]);
        let err = joint_positions_from_msg(&msg, &["j1", "j3"]).unwrap_err();
        assert_eq!(
            err.to_string(),
            "JointState has no joint `j3` (it has: j1, j2)"
        );

        let mut short = msg.clone();
        short.position.pop();
        assert!(matches!(
            joint_positions_from_msg(&short, &["j1"]).unwrap_err(),
            ConvertError::JointStateLength {
                array: "position",
                len: 1,
                names: 2
            }
        ));

        let mut bad_velocity = msg.clone();
        bad_velocity.velocity = vec![0.0];
        assert!(matches!(
            joint_positions_from_msg(&bad_velocity, &["j1"]).unwrap_err(),
            ConvertError::JointStateLength {
                array: "velocity",
                ..
            }
        ));

        let dup = joint_state(&["j1", "j1"], &[0.0, 1.0]);
        assert!(matches!(
            joint_positions_from_msg(&dup, &["j1"]).unwrap_err(),
            ConvertError::Duplicate { what: "joint", .. }
        ));

        let nan = joint_state(&["j1"], &[f64::NAN]);
        assert!(matches!(
            joint_positions_from_msg(&nan, &["j1"]).unwrap_err(),
            ConvertError::NonFinite { .. }
        ));

        assert!(matches!(
            joint_state_to_msg(Time::default(), &["a", "b"], &[1.0], &[]).unwrap_err(),
            ConvertError::LengthMismatch {
                names: 2,
                values: 1
            }
        ));
    }

    #[test]
    fn object_array_keeps_seen_objects_and_drops_placeholders() {
        let pose = sample_pose();
        let mut missing = object_state_to_msg("peg", "peg", &Pose::identity());
        missing.status = ObjectState::MISSING;
        let msg = ObjectStateArray {
            objects: vec![object_state_to_msg("nut", "square_nut", &pose), missing],
            ..ObjectStateArray::default()
        };
        let poses = object_poses_from_msg(&msg).unwrap();
        assert_eq!(poses.keys().collect::<Vec<_>>(), vec!["nut"]);
        assert!(se3::pose_distance(&poses["nut"], &pose).position_m < 1e-12);

        let dup = ObjectStateArray {
            objects: vec![
                object_state_to_msg("nut", "square_nut", &pose),
                object_state_to_msg("nut", "square_nut", &pose),
            ],
            ..ObjectStateArray::default()
        };
        assert!(matches!(
            object_poses_from_msg(&dup).unwrap_err(),
            ConvertError::Duplicate { what: "object", .. }
        ));
    }

    #[test]
    fn times_from_nanos_floor_the_seconds_and_saturate() {
        let t = time_from_nanos(1_500_000_000);
        assert_eq!((t.sec, t.nanosec), (1, 500_000_000));
        let t = time_from_nanos(-1);
        assert_eq!((t.sec, t.nanosec), (-1, 999_999_999));
        let t = time_from_nanos(i64::MAX);
        assert_eq!(t.sec, i32::MAX);
    }
}
