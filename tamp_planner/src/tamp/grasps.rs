//! Grasp candidates from an object's shape (`hitl_core` primitives).
//!
//! A candidate is the object's pose in the `panda_hand_tcp` frame and the finger opening that
//! closes on it. For every box part thin enough to fit between the fingers along one of its
//! axes (the *closing* axis), the hand approaches along each other axis, from either side,
//! with its y axis along the closing axis (both signs), at five points along the remaining
//! axis; the TCP sits so that the finger pads (21 mm tall, the TCP 9 mm above their tips)
//! overlap the part without the fingertips passing its far face. Cylinders (and capsules) thin
//! enough are grasped across their diameter from along their axis, at 8 hand yaws, and from
//! the side (8 directions square to the axis, 5 points along it). Which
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

/// The hand's and the open fingers' collision spheres in the `panda_hand_tcp` frame (these
/// links are rigid relative to the TCP).
pub fn open_hand_spheres_in_tcp(
    panda: &hitl_core::panda::Panda,
    robot: &hitl_core::collision::RobotCollisionModel,
) -> Vec<hitl_core::geometry::Sphere> {
    hand_spheres_in_tcp(panda, robot, OPEN_FINGER_M)
}

/// The hand's and the fingers' collision spheres in the `panda_hand_tcp` frame with each
/// finger `finger_m` open (0 … [`OPEN_FINGER_M`]; e.g. a grasp's `finger_m`: the hand as it
/// holds the object).
pub fn hand_spheres_in_tcp(
    panda: &hitl_core::panda::Panda,
    robot: &hitl_core::collision::RobotCollisionModel,
    finger_m: f64,
) -> Vec<hitl_core::geometry::Sphere> {
    let model = robot.model();
    let Ok(q) = panda.configuration(&hitl_core::panda::READY, finger_m) else {
        return Vec::new();
    };
    let mut poses = vec![Pose::identity(); model.links().len()];
    if model.link_poses_into(&q, &mut poses).is_err() {
        return Vec::new();
    }
    let Some(tcp) = model.link_id(hitl_core::panda::TCP_LINK) else {
        return Vec::new();
    };
    let tcp_inv = poses[tcp].inverse();
    let mut out = Vec::new();
    for name in [
        hitl_core::panda::HAND_LINK,
        hitl_core::panda::FINGER_LINKS[0],
        hitl_core::panda::FINGER_LINKS[1],
    ] {
        let Some(l) = model.link_id(name) else {
            continue;
        };
        let rel = tcp_inv * poses[l];
        for sp in robot.link_spheres(l) {
            out.push(hitl_core::geometry::Sphere {
                center: rel * sp.center,
                radius_m: sp.radius_m,
            });
        }
    }
    out
}

/// Whether the open hand at grasp `tcp_t_obj` stays clear of the object's own shapes (the
/// part it closes on is between the fingers; a wall under a full layer, say, is not).
pub fn clear_of_object(
    shapes: &[(Pose, Shape)],
    hand_in_tcp: &[hitl_core::geometry::Sphere],
    tcp_t_obj: &Pose,
) -> bool {
    let obj_t_tcp = tcp_t_obj.inverse();
    hand_in_tcp.iter().all(|sp| {
        let c = obj_t_tcp * sp.center;
        shapes
            .iter()
            .all(|(pp, sh)| sh.signed_distance(&(pp.inverse() * c)) > sp.radius_m)
    })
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
                // Side grasps: across the diameter from any of 8 directions square to the
                // axis, at 5 points along it (a handle lying on the table, the Tool Hang
                // frame's grip).
                let depth = (radius_m - TCP_TO_TIP_M - TIP_CLEARANCE_M)
                    .min(-radius_m + MAX_DEPTH_M)
                    .min(0.0);
                let span = (ha - PAD_HALF_WIDTH_M).max(0.0);
                for k in 0..8 {
                    let angle = f64::from(k) * std::f64::consts::FRAC_PI_4;
                    let approach = Vector3::new(angle.cos(), angle.sin(), 0.0);
                    let across = Vector3::z().cross(&approach);
                    for along in [-1.0, -0.5, 0.0, 0.5, 1.0] {
                        if span == 0.0 && along != 0.0 {
                            continue;
                        }
                        let origin = approach * depth + Vector3::z() * (along * span);
                        for cs in [1.0, -1.0] {
                            let local = frame(approach, across * cs, origin);
                            out.push(GraspCandidate {
                                tcp_t_obj: (part_pose * local).inverse(),
                                finger_m: radius_m,
                                tilt_rad: 0.0,
                            });
                        }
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
    fn piece_2_is_grasped_only_by_its_knob_and_the_frame_by_its_grip_from_the_side() {
        let panda = hitl_core::panda::Panda::load().unwrap();
        let hand = open_hand_spheres_in_tcp(&panda, &panda.collision);
        assert!(hand.len() >= 4);
        let t = hitl_core::task::builtin("three_piece_assembly")
            .unwrap()
            .unwrap();
        let piece = t.object("piece_2").unwrap();
        let shapes = piece.shapes();
        let down: Vec<_> = grasp_candidates(piece)
            .into_iter()
            .filter(|g| g.approach_in_object().z < -0.99)
            .collect();
        let clear: Vec<_> = down
            .iter()
            .filter(|g| clear_of_object(&shapes, &hand, &g.tcp_t_obj))
            .collect();
        assert!(clear.len() < down.len() && !clear.is_empty());
        for g in clear {
            // On the knob (above the 0.04 top face), closing on its 0.034 width.
            assert!(g.tcp_t_obj.inverse().translation.z > 0.04, "{g:?}");
            assert!((g.finger_m - 0.017).abs() < 1e-9);
        }
        // The Tool Hang frame's grip (a cylinder round the arm, along the frame's x) has side
        // grasps: approach square to the arm, closing across the 0.0254 diameter.
        let t = hitl_core::task::builtin("tool_hang").unwrap().unwrap();
        let frame = t.object("frame").unwrap();
        let side = grasp_candidates(frame).into_iter().filter(|g| {
            (g.finger_m - 0.0127).abs() < 1e-9 && g.approach_in_object().x.abs() < 1e-9
        });
        assert_eq!(side.count(), 8 * 5 * 2);
    }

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
