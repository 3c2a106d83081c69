//! Grasp candidates from an object's shape (`hitl_core` primitives).
//!
//! A candidate is the object's pose in the `panda_hand_tcp` frame and the finger opening that
//! closes on it. For every box part thin enough to fit between the fingers along one of its
//! axes (the *closing* axis), the hand approaches along each other axis, from either side,
//! with its y axis along the closing axis (both signs), at five points along the remaining
//! axis; the TCP sits so that the finger pads (21 mm tall, the TCP 9 mm above their tips)
//! overlap the part without the fingertips passing its far face. Cylinders (and capsules) thin
//! enough are grasped across their diameter from along their axis, at 8 hand yaws. Which
//! candidates point down at the object's current pose is decided by the samplers.

use hitl_core::geometry::Shape;
use hitl_core::se3::Pose;
use hitl_core::task::ObjectDef;
use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

/// Each finger's travel, metres (fully open).
pub const OPEN_FINGER_M: f64 = 0.04;
/// Largest half-width grasped, metres (leaves 5 mm per side with the fingers open).
pub const MAX_GRASP_HALF_WIDTH_M: f64 = 0.035;
/// Distance from the TCP to the finger tips along the approach, metres (pad bottom at hand z
/// 0.1124 m, TCP at 0.1034 m).
pub const TCP_TO_TIP_M: f64 = 0.009;
/// Half the finger pad's width along the hand x axis, metres (sim_robot's 19 mm pads).
pub const PAD_HALF_WIDTH_M: f64 = 0.0095;
/// Gap kept between the finger tips and the part's far face, metres.
pub const TIP_CLEARANCE_M: f64 = 0.004;
/// How far past the near face the TCP may go, metres.
pub const MAX_DEPTH_M: f64 = 0.02;
/// Tilts of box grasps about the closing axis, rad (0 first; tilted grasps reach objects whose
/// straight approach puts the hand into a neighbour, e.g. a nut handle pointing at the peg).
pub const TILTS_RAD: [f64; 3] = [0.0, 0.4, -0.4];
/// A box part is elongated (and gets tilted grasps) when its largest half extent is at least
/// this many times its smallest.
pub const ELONGATED_RATIO: f64 = 1.5;

/// A grasp of an object.
#[derive(Debug, Clone, PartialEq)]
pub struct GraspCandidate {
    /// The object's pose in the TCP frame.
    pub tcp_t_obj: Pose,
    /// Finger opening per finger when closed on the object, metres.
    pub finger_m: f64,
    /// Tilt about the closing axis from the part's axis, rad (samplers try untilted first).
    pub tilt_rad: f64,
}

impl GraspCandidate {
    /// The approach direction (the TCP's z axis) in the object frame.
    pub fn approach_in_object(&self) -> Vector3<f64> {
        self.tcp_t_obj.inverse().rotation * Vector3::z()
    }
}

fn frame(approach: Vector3<f64>, closing: Vector3<f64>, origin: Vector3<f64>) -> Pose {
    let z = approach.normalize();
    let y = closing.normalize();
    let x = y.cross(&z);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Pose::from_parts(
        Translation3::from(origin),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

/// Every grasp candidate of `object` (root link parts and tube/grid boxes), in a fixed order.
pub fn grasp_candidates(object: &ObjectDef) -> Vec<GraspCandidate> {
    let mut out = Vec::new();
    for (part_pose, shape) in object.shapes() {
        match shape {
            Shape::Cuboid { half_extents_m: h } => {
                for c in 0..3 {
                    if h[c] > MAX_GRASP_HALF_WIDTH_M {
                        continue;
                    }
                    for a in (0..3).filter(|&a| a != c) {
                        let l = 3 - a - c;
                        let depth = (h[a] - TCP_TO_TIP_M - TIP_CLEARANCE_M)
                            .min(-h[a] + MAX_DEPTH_M)
                            .min(0.0);
                        let span = (h[l] - PAD_HALF_WIDTH_M).max(0.0);
                        for s in [1.0, -1.0] {
                            let approach = Vector3::ith(a, s);
                            for along in [-1.0, -0.5, 0.0, 0.5, 1.0] {
                                if span == 0.0 && along != 0.0 {
                                    continue;
                                }
                                // Tilts only on elongated parts (handles, walls; not cubes).
                                let tilts = if h.max() >= ELONGATED_RATIO * h.min() {
                                    &TILTS_RAD[..]
                                } else {
                                    &TILTS_RAD[..1]
                                };
                                for &tilt in tilts {
                                    // Tilted about the closing axis, backed off so the pads'
                                    // lower corners stay as high as untilted.
                                    let back = PAD_HALF_WIDTH_M * tilt.abs().sin();
                                    let origin =
                                        approach * (depth - back) + Vector3::ith(l, along * span);
                                    for cs in [1.0, -1.0] {
                                        let closing = Vector3::ith(c, cs);
                                        let r = UnitQuaternion::from_axis_angle(
                                            &nalgebra::Unit::new_normalize(closing),
                                            tilt,
                                        );
                                        let local = frame(r * approach, closing, origin);
                                        out.push(GraspCandidate {
                                            tcp_t_obj: (part_pose * local).inverse(),
                                            finger_m: h[c],
                                            tilt_rad: tilt,
                                        });
                                    }
                                }
                            }
                        }
                    }
                }
            }
            Shape::Cylinder {
                radius_m,
                half_length_m,
            }
            | Shape::Capsule {
                radius_m,
                half_length_m,
            } => {
                if radius_m > MAX_GRASP_HALF_WIDTH_M {
                    continue;
                }
                let ha = half_length_m;
                let depth = (ha - TCP_TO_TIP_M - TIP_CLEARANCE_M)
                    .min(-ha + MAX_DEPTH_M)
                    .min(0.0);
                for s in [1.0, -1.0] {
                    let approach = Vector3::z() * s;
                    for k in 0..8 {
                        let yaw = f64::from(k) * std::f64::consts::FRAC_PI_4;
                        let closing = Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
                        let local = frame(approach, closing, approach * depth);
                        out.push(GraspCandidate {
                            tcp_t_obj: (part_pose * local).inverse(),
                            finger_m: radius_m,
                            tilt_rad: 0.0,
                        });
                    }
                }
            }
            Shape::Sphere { .. } => {}
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn square_nut_handle_grasps_are_top_down_across_the_handle() {
        let t = hitl_core::task::builtin("square").unwrap().unwrap();
        let nut = t.object("square_nut").unwrap();
        let c = grasp_candidates(nut);
        let handle: Vec<_> = c
            .iter()
            .filter(|g| {
                let p = g.tcp_t_obj.inverse().translation.vector;
                p.x > 0.06 && g.approach_in_object().z < -0.9
            })
            .collect();
        assert!(!handle.is_empty());
        for g in handle {
            let obj_t_tcp = g.tcp_t_obj.inverse();
            // Fingers close along the nut's y (the handle's 2 cm width).
            let y = obj_t_tcp.rotation * Vector3::y();
            assert!(y.y.abs() > 0.999, "closing axis {y:?}");
            assert!((g.finger_m - 0.01).abs() < 1e-12);
            // Untilted, the TCP 3 mm above the handle's centre: tips 4 mm above its bottom face.
            if g.approach_in_object().z < -0.999_999 {
                assert!((obj_t_tcp.translation.z - 0.003).abs() < 1e-9);
            }
        }
    }
}
