//! Small SE(3) helpers on nalgebra: poses from URDF-style `xyz` + `rpy`, quaternions in the
//! ROS message order (x, y, z, w), and pose distances split into position and angle.
//!
//! Conventions: a pose `T_a_b` maps coordinates in frame `b` to frame `a` (`p_a = T_a_b * p_b`).
//! Roll-pitch-yaw follows URDF: `R = Rz(yaw) * Ry(pitch) * Rx(roll)` (fixed-axis X, then Y, then
//! Z), which is nalgebra's `UnitQuaternion::from_euler_angles`.

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion, Vector3, Vector6};

/// A rigid transform in SE(3) (metres, unit quaternion rotation).
pub type Pose = Isometry3<f64>;

/// Errors from the SE(3) conversions.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum Se3Error {
    /// A quaternion with a non-finite component or a norm too small to normalise.
    #[error(
        "invalid quaternion (x, y, z, w) = {xyzw:?}: it must be finite with a norm above 1e-9"
    )]
    InvalidQuaternion {
        /// The rejected components, in (x, y, z, w) order.
        xyzw: [f64; 4],
    },
    /// A non-finite translation or angle.
    #[error("non-finite value in {what}: {values:?}")]
    NonFinite {
        /// Which input was rejected (`"xyz"`, `"rpy"`).
        what: &'static str,
        /// The rejected values.
        values: [f64; 3],
    },
}

/// The pose `Trans(xyz) * RPY(rpy)` (URDF `<origin xyz rpy>` semantics).
pub fn pose_from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Pose {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

/// Like [`pose_from_xyz_rpy`] but rejects non-finite input.
pub fn try_pose_from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Result<Pose, Se3Error> {
    if xyz.iter().any(|v| !v.is_finite()) {
        return Err(Se3Error::NonFinite {
            what: "xyz",
            values: xyz,
        });
    }
    if rpy.iter().any(|v| !v.is_finite()) {
        return Err(Se3Error::NonFinite {
            what: "rpy",
            values: rpy,
        });
    }
    Ok(pose_from_xyz_rpy(xyz, rpy))
}

/// Roll, pitch, yaw (radians) of a rotation, inverse of the rotation in [`pose_from_xyz_rpy`].
pub fn rpy_from_rotation(rotation: &UnitQuaternion<f64>) -> [f64; 3] {
    let (r, p, y) = rotation.euler_angles();
    [r, p, y]
}

/// A unit quaternion from (x, y, z, w) components, normalised; rejects non-finite or zero input.
pub fn quat_from_xyzw(xyzw: [f64; 4]) -> Result<UnitQuaternion<f64>, Se3Error> {
    let q = Quaternion::new(xyzw[3], xyzw[0], xyzw[1], xyzw[2]);
    let norm = q.norm();
    if !norm.is_finite() || norm < 1e-9 {
        return Err(Se3Error::InvalidQuaternion { xyzw });
    }
    Ok(UnitQuaternion::from_quaternion(q))
}

/// The (x, y, z, w) components of a unit quaternion (ROS message order).
pub fn quat_to_xyzw(q: &UnitQuaternion<f64>) -> [f64; 4] {
    [q.i, q.j, q.k, q.w]
}

/// A pose from a position and an (x, y, z, w) quaternion, as in `geometry_msgs/Pose`.
pub fn pose_from_xyz_quat_xyzw(xyz: [f64; 3], xyzw: [f64; 4]) -> Result<Pose, Se3Error> {
    if xyz.iter().any(|v| !v.is_finite()) {
        return Err(Se3Error::NonFinite {
            what: "xyz",
            values: xyz,
        });
    }
    Ok(Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        quat_from_xyzw(xyzw)?,
    ))
}

/// The position and (x, y, z, w) quaternion of a pose, as in `geometry_msgs/Pose`.
pub fn pose_to_xyz_quat_xyzw(pose: &Pose) -> ([f64; 3], [f64; 4]) {
    let t = pose.translation.vector;
    ([t.x, t.y, t.z], quat_to_xyzw(&pose.rotation))
}

/// How far apart two poses are: translation distance and rotation angle, kept separate because
/// they have different units.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseDistance {
    /// Euclidean distance between the origins, metres.
    pub position_m: f64,
    /// Angle of the relative rotation, radians in `[0, π]`.
    pub angle_rad: f64,
}

impl PoseDistance {
    /// Whether both parts are within the given tolerances (inclusive).
    pub fn within(&self, position_tolerance_m: f64, angle_tolerance_rad: f64) -> bool {
        self.position_m <= position_tolerance_m && self.angle_rad <= angle_tolerance_rad
    }
}

/// Distance between two poses (symmetric).
pub fn pose_distance(a: &Pose, b: &Pose) -> PoseDistance {
    PoseDistance {
        position_m: (a.translation.vector - b.translation.vector).norm(),
        angle_rad: a.rotation.angle_to(&b.rotation),
    }
}

/// The 6-vector error from `current` to `target`, both expressed in the same (base) frame:
/// `[p_target − p_current; ω]`, where `ω` is the rotation vector (axis × angle, base frame) of
/// `R_target · R_currentᵀ`. This is the error a geometric Jacobian (linear rows first) maps to.
pub fn pose_error(current: &Pose, target: &Pose) -> Vector6<f64> {
    let dp: Vector3<f64> = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    Vector6::new(dp.x, dp.y, dp.z, dr.x, dr.y, dr.z)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn rpy_matches_urdf_fixed_axis_convention() {
        // URDF: R = Rz(y) Ry(p) Rx(r).
        let (r, p, y) = (0.3, -0.4, 1.2);
        let pose = pose_from_xyz_rpy([1.0, 2.0, 3.0], [r, p, y]);
        let expect = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), y)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), p)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), r);
        assert!(pose.rotation.angle_to(&expect) < 1e-12);
        let back = rpy_from_rotation(&pose.rotation);
        for (a, b) in back.iter().zip([r, p, y]) {
            assert!((a - b).abs() < 1e-12);
        }
        assert_eq!(pose.translation.vector, Vector3::new(1.0, 2.0, 3.0));
    }

    #[test]
    fn quaternion_xyzw_round_trip_and_normalisation() {
        let q = quat_from_xyzw([0.0, 0.0, 2.0, 2.0]).unwrap();
        let xyzw = quat_to_xyzw(&q);
        let s = 0.5f64.sqrt();
        assert!((xyzw[2] - s).abs() < 1e-12 && (xyzw[3] - s).abs() < 1e-12);
        assert!((q.angle() - FRAC_PI_2).abs() < 1e-12);
        assert!(quat_from_xyzw([0.0; 4]).is_err());
        assert!(quat_from_xyzw([f64::NAN, 0.0, 0.0, 1.0]).is_err());
        let p = pose_from_xyz_quat_xyzw([0.1, 0.2, 0.3], xyzw).unwrap();
        let (t, r) = pose_to_xyz_quat_xyzw(&p);
        assert_eq!(t, [0.1, 0.2, 0.3]);
        assert!(quat_from_xyzw(r).unwrap().angle_to(&q) < 1e-12);
        assert!(try_pose_from_xyz_rpy([f64::INFINITY, 0.0, 0.0], [0.0; 3]).is_err());
    }

    #[test]
    fn distance_and_error_agree() {
        let a = pose_from_xyz_rpy([0.0, 0.0, 0.0], [0.0, 0.0, 0.0]);
        let b = pose_from_xyz_rpy([0.3, 0.4, 0.0], [0.0, 0.0, 0.5]);
        let d = pose_distance(&a, &b);
        assert!((d.position_m - 0.5).abs() < 1e-12);
        assert!((d.angle_rad - 0.5).abs() < 1e-12);
        assert!(d.within(0.5, 0.5) && !d.within(0.49, 0.5));
        let e = pose_error(&a, &b);
        assert!((e - Vector6::new(0.3, 0.4, 0.0, 0.0, 0.0, 0.5)).norm() < 1e-12);
    }
}
