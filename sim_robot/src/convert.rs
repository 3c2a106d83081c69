//! Conversions between hitl_core's nalgebra `f64` types and rapier's glam `f32` types.
//!
//! The simulator keeps robot kinematics, controllers and everything it reports in `f64`
//! (nalgebra, as hitl_core does). rapier3d 0.36 works in `f32` with glam math, so poses and
//! vectors are converted here, at the boundary, and nowhere else.

use hitl_core::se3::Pose;
use nalgebra::{Quaternion, Translation3, UnitQuaternion, Vector3};
use rapier3d::math::{Pose as RPose, Rotation as RRot, Vector as RVec};

/// A nalgebra pose as a rapier pose.
pub fn to_rapier(pose: &Pose) -> RPose {
    let t = pose.translation.vector;
    let q = pose.rotation.quaternion();
    RPose::from_parts(
        RVec::new(t.x as f32, t.y as f32, t.z as f32),
        RRot::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32).normalize(),
    )
}

/// A rapier pose as a nalgebra pose.
pub fn from_rapier(pose: &RPose) -> Pose {
    let t = pose.translation;
    let q = pose.rotation;
    Pose::from_parts(
        Translation3::new(f64::from(t.x), f64::from(t.y), f64::from(t.z)),
        UnitQuaternion::from_quaternion(Quaternion::new(
            f64::from(q.w),
            f64::from(q.x),
            f64::from(q.y),
            f64::from(q.z),
        )),
    )
}

/// A nalgebra vector as a rapier vector.
pub fn vec_to_rapier(v: &Vector3<f64>) -> RVec {
    RVec::new(v.x as f32, v.y as f32, v.z as f32)
}

/// A rapier vector as a nalgebra vector.
pub fn vec_from_rapier(v: RVec) -> Vector3<f64> {
    Vector3::new(f64::from(v.x), f64::from(v.y), f64::from(v.z))
}

#[cfg(test)]
mod tests {
    use super::*;
    use hitl_core::se3::pose_from_xyz_rpy;

    #[test]
    fn round_trip_keeps_the_pose_to_f32_precision() {
        let p = pose_from_xyz_rpy([0.3, -0.2, 0.9], [0.4, -1.1, 2.5]);
        let back = from_rapier(&to_rapier(&p));
        let d = hitl_core::se3::pose_distance(&p, &back);
        assert!(d.position_m < 1e-6 && d.angle_rad < 1e-6, "{d:?}");
        // And the rapier pose maps points as the nalgebra one does.
        let x = nalgebra::Point3::new(0.1, 0.2, -0.3);
        let a = p * x;
        let b = to_rapier(&p).transform_point(RVec::new(0.1, 0.2, -0.3));
        assert!((vec_from_rapier(b) - a.coords).norm() < 1e-6);
    }
}
