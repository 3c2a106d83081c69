//! What the scripted human knows about each task: where to grasp each movable object, and how
//! each `Attached(object, target)` goal is reached (the object's pose over and on its target).
//!
//! Everything is in the robot base frame, with z up (the base is level in every task). The
//! geometry comes from hitl_core's task files (TASKS.md's numbers); the per-task constants
//! below say where on those shapes a person would hold and put things.

use std::collections::BTreeMap;
use std::f64::consts::{FRAC_PI_2, PI, TAU};

use hitl_core::se3::Pose;
use hitl_core::task::TaskDef;
use nalgebra::{Translation3, UnitQuaternion, Vector3};

use super::OperatorError;

/// The hand's yaw relative to the arm's heading ([`hand_turn`]) is kept in this range: the
/// last joint (±2.9 rad, π/4 at the ready pose) leaves about −2.1 … +3.7 rad, less a margin.
const HAND_TURN_RANGE_RAD: (f64, f64) = (-1.9, 3.4);
/// Where the hand-turn angle wraps: beyond the last joint's reach on the negative side.
const HAND_TURN_CUT_RAD: f64 = -2.5;

/// The hand's yaw relative to the arm's heading (the direction of the TCP from the base axis,
/// which the first joint sets), in [−2.5, −2.5 + 2π): a continuous measure of how far the last
/// joint is turned, so that turning from one value to another never crosses the joint's limit.
pub(crate) fn hand_turn(tcp: &Pose) -> f64 {
    let heading = tcp.translation.y.atan2(tcp.translation.x);
    let mut u = wrap(yaw_of(tcp) - heading);
    if u < HAND_TURN_CUT_RAD {
        u += TAU;
    }
    u
}

/// A turn of the hand by at most this from where it is now is within the last joint's reach
/// wherever the hand is: TAMP's hand-offs keep 0.3 rad from every joint limit
/// (`HANDOFF_LIMIT_MARGIN_RAD`), and [`HAND_TURN_RANGE_RAD`] keeps 0.2-0.3 rad from the
/// joint's, rad.
const SMALL_TURN_RAD: f64 = 0.2;

/// The turn of the hand from [`hand_turn`] `u_now` to `u`, rad: `u − u_now`, except that a
/// small turn across the cut (the two a hair either side of it: 2π apart as numbers) is the
/// small turn it is. [`hand_turn`] estimates the last joint from the hand's yaw and the arm's
/// heading, which the other joints put up to about 0.6 rad off, so near the cut it cannot
/// tell the two ends of the last joint's travel apart; a small turn, though, is a small turn
/// either way.
pub(crate) fn turn_between(u_now: f64, u: f64) -> f64 {
    let short = wrap(u - u_now);
    if short.abs() <= SMALL_TURN_RAD {
        short
    } else {
        u - u_now
    }
}

/// Cost of turning the hand to `u` from `u_now` ([`hand_turn`] values): the turn, and a
/// penalty for a turn out of the comfortable range unless it is small. (Near the cut
/// [`hand_turn`] can put a hand at one end of the last joint's travel, 0.3 rad from its lower
/// limit, at the other: staying where it was handed over counted as out of range, and the
/// human turned a quarter turn the other way, into the joint's limit; with the hand a hair
/// across the cut from its goal, staying counted as a full turn. Three Piece Assembly Broad,
/// seeds 10401 and 10512, piece 2 handed over aligned with piece 1.)
fn turn_cost(u: f64, u_now: f64) -> f64 {
    let turn = turn_between(u_now, u).abs();
    let out = u < HAND_TURN_RANGE_RAD.0 || u > HAND_TURN_RANGE_RAD.1;
    turn + if out && turn > SMALL_TURN_RAD {
        10.0
    } else {
        0.0
    }
}

/// From the TCP back to the wrist (the flange) along the hand's axis, m.
const TCP_TO_WRIST_M: f64 = 0.21;
/// A level hand whose wrist would be nearer the robot's base axis than this (horizontally) is
/// cramped: the arm folds up and its joints run into their limits, m.
const MIN_WRIST_REACH_M: f64 = 0.32;
/// ... or farther than this, m (the Panda reaches 0.855 m from its shoulder).
const MAX_WRIST_REACH_M: f64 = 0.7;

/// A penalty for a level hand (pointing sideways or forwards, as when holding Tool Hang's
/// stood-up frame) at `tcp` (base frame) whose wrist comes too near the robot's base axis, or
/// beyond the arm's comfortable reach.
pub(crate) fn cramped_penalty(tcp: &Pose) -> f64 {
    let z = tcp.rotation * Vector3::z();
    let wrist = tcp.translation.vector - z * TCP_TO_WRIST_M;
    let reach = wrist.xy().norm();
    if z.z.abs() < 0.5 && !(MIN_WRIST_REACH_M..=MAX_WRIST_REACH_M).contains(&reach) {
        3.0
    } else {
        0.0
    }
}

/// Where to grasp an object.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct GraspSpec {
    /// The grasp point in the object frame.
    pub point_in_object: Vector3<f64>,
    /// The hand's x axis lies along the object's x axis, modulo this angle (π for a handle, π/2
    /// for a cube).
    pub yaw_symmetry_rad: f64,
    /// The TCP this far above the grasp point, m.
    pub tcp_above_m: f64,
    /// A fumbled grasp is off along this direction of the object frame (where it misses).
    pub fumble_direction_in_object: Vector3<f64>,
    /// Finger position (each finger) when closed on the object, m.
    pub finger_m: f64,
    /// Whether the human can pick the object up where it starts (top-down, the object upright
    /// or lying as the grasp expects).
    pub from_rest: bool,
    /// The object lies on its side where it starts (Tool Hang's frame, flat on the table): it
    /// is grasped top-down as it lies (the hand checked against the base frame's down, not
    /// the object's) and, once lifted, stood up in the hand (its z turned up) before it is
    /// carried to its target.
    pub stands_up: bool,
}

/// How an object goes onto its target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PlaceSpec {
    /// The object's yaw matches the target's modulo this angle.
    pub yaw_symmetry_rad: f64,
    /// The yaw that matches the target's (modulo `yaw_symmetry_rad`) is the hand's, not the
    /// object's: for an object round about its axis (Coffee's pod), whose own yaw means
    /// nothing and which the planner may have grasped at any turn about it. Matching the
    /// pod's yaw turned the hand by up to a quarter turn for nothing (a person would not), and
    /// a quarter of the recorded Coffee demos then knocked the lid shut with the hand's long
    /// side instead of pushing it: two strategies that a policy cannot tell apart.
    pub yaw_by_hand: bool,
    /// Object frame height above the target frame when placed, m.
    pub final_dz_m: f64,
    /// Above this height (object over target frame) the object clears the target, m.
    pub clear_dz_m: f64,
    /// Comfortable carrying height over the target, m.
    pub hover_dz_m: f64,
    /// Below this height the object may be let go, m.
    pub release_dz_m: f64,
    /// Over the target, the object is aligned to within this before going down, m.
    pub align_tolerance_m: f64,
    /// ... and the hand (as seen) moves slower than this: the arm lags the hand's command,
    /// and a fast arrival would carry the object past the alignment as it starts down, m/s.
    /// Infinite: no such wait.
    pub align_speed_m_per_s: f64,
    /// After two blocked tries the human feels around: try `n` ≥ 1 beyond the second aims
    /// `search_step_m · √n` off, at the golden angle `n · 137.5°` (a sunflower spiral that
    /// covers the disc evenly), m. About the clearance; 0 for none.
    pub search_step_m: f64,
    /// The point of the target frame that the heights above are measured from and that the
    /// object goes over (a site, e.g. the pod holder's axis), m.
    pub anchor_in_target: [f64; 3],
    /// After the object is in: TCP waypoints in the target frame that close a lid (pushed with
    /// the closed fingers, the hand's x axis along the target's); empty for none.
    pub lid_push_path_in_target: &'static [[f64; 3]],
    /// Along which axis and in which orientation the object goes in.
    pub axes: PlaceAxes,
}

/// The axes of a place: which point of the object goes to the anchor, along which direction,
/// in which orientation, and where the hand goes after letting go.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct PlaceAxes {
    /// The point of the object that goes to the anchor (object frame), m. Only a place with a
    /// fixed orientation (`object_axes_in_target`) may move it off the object's origin.
    pub point_in_object: [f64; 3],
    /// The direction the object goes in along (target frame, unit): the heights above are
    /// distances against it. `None`: straight down in the base frame, whatever the target's
    /// tilt (all but the tool hung on Tool Hang's frame).
    pub approach_in_target: Option<[f64; 3]>,
    /// The object's x and z axes in the target frame when placed, for a place whose object
    /// orientation is fixed relative to the target; `None`: the object keeps its tilt and
    /// only its yaw is matched (modulo `yaw_symmetry_rad`).
    pub object_axes_in_target: Option<[[f64; 3]; 2]>,
    /// The hand's retreat direction after letting go (target frame, unit); `None`: straight
    /// up in the base frame.
    pub retreat_in_target: Option<[f64; 3]>,
    /// Yaw of the placed object relative to the target when a hand-over state is built with
    /// this goal already achieved (`trial::pre_contact`), rad.
    pub placed_yaw_rad: f64,
}

impl PlaceAxes {
    /// An object put down from above at its own origin, keeping its tilt, the hand retreating
    /// up.
    pub const FROM_ABOVE: Self = Self {
        point_in_object: [0.0; 3],
        approach_in_target: None,
        object_axes_in_target: None,
        retreat_in_target: None,
        placed_yaw_rad: 0.0,
    };
}

/// The tool is hung leaning 45° in its plane (its foot towards the robot): hanging straight
/// down from the frame's arm (0.186 m over the table) its far end (0.2 m below the ring's
/// centre) would be in the table. At 45° a face of the ring's octagon is on top, as hanging
/// straight, which is the one way it passes over the hook (0.15 mm to spare above and below;
/// a corner on top would interfere by 1.2 mm). Released, it swings down until its foot rests
/// on the table.
const HANG_TILT_SIN: f64 = std::f64::consts::FRAC_1_SQRT_2;
const HANG_TILT_COS: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// The skills of one task.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct TaskSkills {
    grasps: BTreeMap<String, GraspSpec>,
    places: BTreeMap<(String, String), PlaceSpec>,
}

/// The tasks the scripted human has skills for, some only in part (Three Assembly: piece 1 only; Tool Hang: the frame's insertion from the hand only.)
pub const SUPPORTED_TASKS: [&str; 9] = [
    "square",
    "square_broad",
    "stack_three",
    "coffee",
    "coffee_broad",
    "three_piece_assembly",
    "three_piece_assembly_broad",
    "tool_hang",
    "tool_hang_broad",
];

/// A cube, grasped across two faces at its centre (TCP 5 mm above it).
fn cube(half_m: f64) -> GraspSpec {
    GraspSpec {
        finger_m: half_m,
        from_rest: true,
        stands_up: false,
        point_in_object: Vector3::zeros(),
        yaw_symmetry_rad: FRAC_PI_2,
        tcp_above_m: 0.005,
        fumble_direction_in_object: Vector3::x(),
    }
}

impl TaskSkills {
    /// The skills for `task`, or why there are none.
    pub fn for_task(task: &TaskDef) -> Result<Self, OperatorError> {
        let mut grasps = BTreeMap::new();
        let mut places = BTreeMap::new();
        let s = |a: &str| a.to_string();
        match task.name.as_str() {
            "square" | "square_broad" => {
                // The handle near its end (7 cm from the hole centre; the wrist would meet the
                // peg top nearer the hole), fingers closing across it.
                grasps.insert(
                    s("square_nut"),
                    GraspSpec {
                        point_in_object: Vector3::new(0.068, 0.0, 0.0),
                        yaw_symmetry_rad: PI,
                        tcp_above_m: 0.004,
                        fumble_direction_in_object: Vector3::x(),
                        finger_m: 0.01,
                        from_rest: true,
                        stands_up: false,
                    },
                );
                // Peg frame at its centre (0.1 below its top); the nut (0.02 thick, frame at the
                // hole centre) rests on the table 0.02 below the peg centre and clears the peg
                // top with its centre 0.11 above the peg centre.
                places.insert(
                    (s("square_nut"), s("square_peg")),
                    PlaceSpec {
                        yaw_symmetry_rad: FRAC_PI_2,
                        yaw_by_hand: false,
                        final_dz_m: -0.02,
                        clear_dz_m: 0.115,
                        hover_dz_m: 0.13,
                        release_dz_m: 0.0,
                        align_tolerance_m: 0.003,
                        align_speed_m_per_s: f64::INFINITY,
                        search_step_m: 0.004,
                        anchor_in_target: [0.0; 3],
                        lid_push_path_in_target: &[],
                        axes: PlaceAxes::FROM_ABOVE,
                    },
                );
            }
            "stack_three" => {
                grasps.insert(s("cube_a"), cube(0.02));
                grasps.insert(s("cube_c"), cube(0.02));
                grasps.insert(s("cube_b"), cube(0.025));
                // Cube frames at their centres: A (0.02) on B (0.025) 0.045 above; C on A 0.04.
                places.insert(
                    (s("cube_a"), s("cube_b")),
                    PlaceSpec {
                        yaw_symmetry_rad: FRAC_PI_2,
                        yaw_by_hand: false,
                        final_dz_m: 0.045,
                        clear_dz_m: 0.055,
                        hover_dz_m: 0.075,
                        release_dz_m: 0.065,
                        align_tolerance_m: 0.005,
                        align_speed_m_per_s: f64::INFINITY,
                        search_step_m: 0.0,
                        anchor_in_target: [0.0; 3],
                        lid_push_path_in_target: &[],
                        axes: PlaceAxes::FROM_ABOVE,
                    },
                );
                places.insert(
                    (s("cube_c"), s("cube_a")),
                    PlaceSpec {
                        yaw_symmetry_rad: FRAC_PI_2,
                        yaw_by_hand: false,
                        final_dz_m: 0.04,
                        clear_dz_m: 0.05,
                        hover_dz_m: 0.07,
                        release_dz_m: 0.06,
                        align_tolerance_m: 0.005,
                        align_speed_m_per_s: f64::INFINITY,
                        search_step_m: 0.0,
                        anchor_in_target: [0.0; 3],
                        lid_push_path_in_target: &[],
                        axes: PlaceAxes::FROM_ABOVE,
                    },
                );
            }
            "coffee" | "coffee_broad" => {
                // The pod (r 0.0243, half-height 0.0231) by its upper part: the pads' lower
                // edges 12 mm under its top, so that they stop on the holder's rim with the
                // pod 1.8 cm above its seat, already 3.4 cm inside the cup; then it is let go.
                // The hand's x axis along the pod's x (mod pi); the place turns the hand (not
                // the round pod) to the machine's x, so that the hand's long side runs across,
                // clear of the open lid, whatever turn about the pod the planner grasped it at.
                grasps.insert(
                    s("coffee_pod"),
                    GraspSpec {
                        point_in_object: Vector3::new(0.0, 0.0, 0.0201),
                        yaw_symmetry_rad: PI,
                        tcp_above_m: 0.0,
                        fumble_direction_in_object: Vector3::x(),
                        finger_m: 0.0243,
                        from_rest: true,
                        stands_up: false,
                    },
                );
                // Heights over the holder's axis site (machine frame (-0.045, 0, 0.12), the
                // cup's centre; its floor top is 0.024 below, its rim 0.028 above). Seated, the
                // pod's centre is 0.0009 below the site; it clears the rim 0.058 above.
                places.insert(
                    (s("coffee_pod"), s("coffee_machine")),
                    PlaceSpec {
                        yaw_symmetry_rad: PI,
                        yaw_by_hand: true,
                        final_dz_m: -0.001,
                        clear_dz_m: 0.058,
                        hover_dz_m: 0.075,
                        release_dz_m: 0.03,
                        // 0.7 mm radial clearance (1.7 mm with the contact tolerance).
                        align_tolerance_m: 0.0005,
                        align_speed_m_per_s: f64::INFINITY,
                        search_step_m: 0.0008,
                        anchor_in_target: [-0.045, 0.0, 0.12],
                        // The lid (hinge at (-0.01, 0, 0.158), open at 120 deg, leaning back over
                        // the column): over it, down behind it, push it forward past the point
                        // where its weight beats the hinge friction (about 55 deg), up and away.
                        lid_push_path_in_target: &[
                            [-0.045, 0.0, 0.30],
                            [0.065, 0.0, 0.30],
                            [0.065, 0.0, 0.20],
                            [-0.02, 0.0, 0.20],
                            [-0.065, 0.0, 0.18],
                            [-0.065, 0.0, 0.28],
                        ],
                        axes: PlaceAxes::FROM_ABOVE,
                    },
                );
            }
            "three_piece_assembly" | "three_piece_assembly_broad" => {
                // Each piece by its knob (a 0.034 cube on top: piece 1's centre 0.034 above the
                // piece's frame, piece 2's 0.057; piece 2 itself is 0.12 wide, beyond the
                // Panda's 0.08 stroke).
                grasps.insert(
                    s("piece_2"),
                    GraspSpec {
                        point_in_object: Vector3::new(0.0, 0.0, 0.057),
                        yaw_symmetry_rad: FRAC_PI_2,
                        tcp_above_m: 0.004,
                        fumble_direction_in_object: Vector3::x(),
                        finger_m: 0.017,
                        from_rest: true,
                        stands_up: false,
                    },
                );
                // Piece 2's ring (a 0.04 hole) over piece 1's knob (0.034, 3 mm clearance per
                // side), resting on piece 1's top: its frame 0.057 above piece 1's. Its bottom
                // (0.04 under its frame) clears the knob's top (0.051 over piece 1's frame)
                // with the frame 0.091 above; blocked on the knob, it stops there.
                places.insert(
                    (s("piece_2"), s("piece_1")),
                    PlaceSpec {
                        yaw_symmetry_rad: FRAC_PI_2,
                        yaw_by_hand: false,
                        final_dz_m: 0.057,
                        clear_dz_m: 0.097,
                        hover_dz_m: 0.11,
                        release_dz_m: 0.064,
                        align_tolerance_m: 0.0015,
                        align_speed_m_per_s: f64::INFINITY,
                        search_step_m: 0.002,
                        anchor_in_target: [0.0; 3],
                        lid_push_path_in_target: &[],
                        axes: PlaceAxes::FROM_ABOVE,
                    },
                );
                grasps.insert(
                    s("piece_1"),
                    GraspSpec {
                        point_in_object: Vector3::new(0.0, 0.0, 0.034),
                        yaw_symmetry_rad: FRAC_PI_2,
                        tcp_above_m: 0.004,
                        fumble_direction_in_object: Vector3::x(),
                        finger_m: 0.017,
                        from_rest: true,
                        stands_up: false,
                    },
                );
                // Into the base's 0.114 hole (6 mm clearance per side), standing on the table:
                // the piece's frame 0.032 above the base's; it clears the base's top 0.075 above.
                places.insert(
                    (s("piece_1"), s("base")),
                    PlaceSpec {
                        yaw_symmetry_rad: FRAC_PI_2,
                        yaw_by_hand: false,
                        final_dz_m: 0.032,
                        clear_dz_m: 0.075,
                        hover_dz_m: 0.09,
                        release_dz_m: 0.04,
                        align_tolerance_m: 0.002,
                        align_speed_m_per_s: f64::INFINITY,
                        search_step_m: 0.003,
                        anchor_in_target: [0.0; 3],
                        lid_push_path_in_target: &[],
                        axes: PlaceAxes::FROM_ABOVE,
                    },
                );
            }
            "tool_hang" | "tool_hang_broad" => {
                // The frame by its grip (a 0.0254 cylinder around the arm, centre 0.0375 from
                // the corner), the hand's x along the arm. Lying flat on the table (the L's
                // plane horizontal) it is grasped from above across the grip, the fingers
                // closing in the L's plane; lifted, it is stood up in the hand (rolled a
                // quarter turn about the arm, the rod down, the hand then horizontal, pointing
                // the way the rod pointed from, the fingers closing vertically).
                grasps.insert(
                    s("frame"),
                    GraspSpec {
                        point_in_object: Vector3::new(0.0375, 0.0, 0.0),
                        yaw_symmetry_rad: PI,
                        tcp_above_m: 0.004,
                        fumble_direction_in_object: Vector3::x(),
                        finger_m: 0.0127,
                        from_rest: true,
                        stands_up: true,
                    },
                );
                // The tool by its foam grip (0.025 wide, mid-handle), across it, the hand's x
                // along the handle: lying flat that is a top-down grasp; hung, the same grasp
                // has the hand horizontal.
                grasps.insert(
                    s("tool"),
                    GraspSpec {
                        point_in_object: Vector3::zeros(),
                        yaw_symmetry_rad: PI,
                        tcp_above_m: 0.004,
                        fumble_direction_in_object: Vector3::x(),
                        finger_m: 0.0125,
                        from_rest: true,
                        stands_up: false,
                    },
                );
                // The tool's ring (hole 1, 0.094 out along the handle) threaded onto the
                // frame's arm from beyond its end: the tool upright (its x up, the ring on
                // top), its plane across the arm (its z along the arm, the hand outside the
                // end), the ring centred 6 mm over the arm's axis, where the arm with the hook
                // at its end is centred (0.0195 tall against the ring's 0.0198 across its
                // faces: it passes with 0.15 mm above and below), then in to
                // 0.0765 from the corner (between the grip and the hook) and let go: it drops
                // onto the arm and hangs. The ring clears the hook's end with its centre
                // 0.0183 beyond the anchor, and is past the hook 0.0037 beyond it.
                places.insert(
                    (s("tool"), s("frame")),
                    PlaceSpec {
                        yaw_symmetry_rad: TAU,
                        yaw_by_hand: false,
                        final_dz_m: 0.0,
                        clear_dz_m: 0.022,
                        hover_dz_m: 0.03,
                        release_dz_m: 0.002,
                        align_tolerance_m: 0.0005,
                        align_speed_m_per_s: f64::INFINITY,
                        search_step_m: 0.0005,
                        anchor_in_target: [0.0765, 0.0, 0.006],
                        lid_push_path_in_target: &[],
                        axes: PlaceAxes {
                            point_in_object: [0.094, 0.0, 0.0],
                            approach_in_target: Some([-1.0, 0.0, 0.0]),
                            object_axes_in_target: Some([
                                [0.0, -HANG_TILT_SIN, HANG_TILT_COS],
                                [1.0, 0.0, 0.0],
                            ]),
                            retreat_in_target: Some([1.0, 0.0, 0.0]),
                            placed_yaw_rad: 0.0,
                        },
                    },
                );
                // The rod (0.0075 square, tip 0.17625 under the corner) into the column's
                // 0.012 bore (top at the `mount` site, 0.16 deep): fully in, the corner is
                // 0.01625 over the mount; the tip clears the column top with the corner
                // 0.18125 over it.
                places.insert(
                    (s("frame"), s("stand")),
                    PlaceSpec {
                        yaw_symmetry_rad: FRAC_PI_2,
                        yaw_by_hand: false,
                        final_dz_m: 0.01625,
                        clear_dz_m: 0.18125,
                        hover_dz_m: 0.19,
                        release_dz_m: 0.022,
                        align_tolerance_m: 0.001,
                        align_speed_m_per_s: 0.01,
                        search_step_m: 0.0015,
                        anchor_in_target: [0.0, 0.045, 0.17],
                        lid_push_path_in_target: &[],
                        // Inserted with the arm pointing along the stand's +y (clear of the
                        // base plate): the hand that hangs the tool then reaches the arm's end
                        // from the side.
                        axes: PlaceAxes {
                            placed_yaw_rad: FRAC_PI_2,
                            ..PlaceAxes::FROM_ABOVE
                        },
                    },
                );
            }
            other => {
                return Err(OperatorError::UnsupportedTask {
                    task: other.to_string(),
                    supported: SUPPORTED_TASKS.join(", "),
                })
            }
        }
        if !task
            .attachments()
            .iter()
            .any(|(o, t)| places.contains_key(&(o.clone(), t.clone())))
        {
            return Err(OperatorError::UnsupportedTask {
                task: task.name.clone(),
                supported: SUPPORTED_TASKS.join(", "),
            });
        }
        Ok(Self { grasps, places })
    }

    /// Whether the human can pick `object` and put it on `target` (a whole goal, as
    /// `full_teleop` needs).
    pub fn can_pick_and_place(&self, object: &str, target: &str) -> bool {
        self.grasp(object).is_some_and(|g| g.from_rest) && self.place(object, target).is_some()
    }

    /// The grasp of `object`.
    pub fn grasp(&self, object: &str) -> Option<&GraspSpec> {
        self.grasps.get(object)
    }

    /// How `object` goes onto `target`.
    pub fn place(&self, object: &str, target: &str) -> Option<&PlaceSpec> {
        self.places.get(&(object.to_string(), target.to_string()))
    }
}

/// `a` wrapped into (−π, π].
pub(crate) fn wrap(a: f64) -> f64 {
    let r = a.rem_euclid(TAU);
    if r > PI {
        r - TAU
    } else {
        r
    }
}

/// Yaw of a frame's x axis about base z.
pub(crate) fn yaw_of(pose: &Pose) -> f64 {
    let x = pose.rotation * Vector3::x();
    x.y.atan2(x.x)
}

/// A TCP pose pointing straight down at `p` with the hand's x axis at `yaw`.
pub(crate) fn top_down(p: Vector3<f64>, yaw: f64) -> Pose {
    Pose::from_parts(
        Translation3::from(p),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI),
    )
}

/// The candidates `base + k · symmetry` (k = 0 … 2π / symmetry − 1), wrapped.
fn candidates(base: f64, symmetry: f64) -> impl Iterator<Item = f64> {
    let n = (TAU / symmetry).round().max(1.0) as usize;
    (0..n).map(move |k| wrap(base + k as f64 * symmetry))
}

impl GraspSpec {
    /// The TCP in the object frame for this grasp, the hand turned by `turn_rad` about the
    /// object's z among the symmetric ways: the hand's z against the object's z, its x along
    /// the object's x (turned), the TCP `tcp_above_m` over the grasp point.
    pub fn object_to_tcp(&self, turn_rad: f64) -> Pose {
        Pose::from_parts(
            Translation3::from(self.point_in_object + Vector3::new(0.0, 0.0, self.tcp_above_m)),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn_rad)
                * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), PI),
        )
    }

    /// The TCP pose grasping an object at `object` (base frame), offset by `aim` (base frame)
    /// and `aim_yaw`. Among the symmetric hand yaws the one that turns the hand least from
    /// `tcp_now` (within the last joint's range) is taken; `variant` > 0 asks for another way
    /// (after a failed grasp): on odd variants the grasp point moves 6 mm along the fumble
    /// direction (towards the end of the nut's handle).
    pub fn tcp(
        &self,
        object: &Pose,
        tcp_now: &Pose,
        aim: Vector3<f64>,
        aim_yaw: f64,
        variant: u32,
    ) -> Pose {
        const SHIFTS_M: [f64; 2] = [0.0, 0.006];
        let shift = SHIFTS_M[variant as usize % SHIFTS_M.len()];
        let point = self.point_in_object + self.fumble_direction_in_object * shift;
        let p = object * nalgebra::Point3::from(point);
        let at = p.coords + Vector3::new(0.0, 0.0, self.tcp_above_m) + aim;
        let u_now = hand_turn(tcp_now);
        let cost = |yaw: f64| {
            let u = hand_turn(&top_down(at, yaw));
            turn_cost(u, u_now)
        };
        let yaw = candidates(yaw_of(object), self.yaw_symmetry_rad)
            .min_by(|a, b| cost(*a).total_cmp(&cost(*b)))
            .unwrap_or_else(|| yaw_of(tcp_now));
        top_down(at, yaw + aim_yaw)
    }
}

impl PlaceSpec {
    /// The anchor (the point the object goes over) of a target at `target`.
    pub fn anchor(&self, target: &Pose) -> Pose {
        let [x, y, z] = self.anchor_in_target;
        target * Pose::translation(x, y, z)
    }

    /// The direction against the approach (up, for a place from above), base frame, for a
    /// target (or its anchor) at `target`.
    pub fn back(&self, target: &Pose) -> Vector3<f64> {
        self.axes
            .approach_in_target
            .map_or(Vector3::z(), |a| -(target.rotation * Vector3::from(a)))
    }

    /// The hand's retreat direction after letting go, base frame.
    pub fn retreat(&self, target: &Pose) -> Vector3<f64> {
        self.axes
            .retreat_in_target
            .map_or(Vector3::z(), |r| target.rotation * Vector3::from(r))
    }

    /// The object's placing point (base frame) for an object at `object`.
    pub fn point(&self, object: &Pose) -> Vector3<f64> {
        (object * nalgebra::Point3::from(Vector3::from(self.axes.point_in_object))).coords
    }

    /// How far the object's point is out from the anchor `anchor`, against the approach (its
    /// height over the anchor for a place from above), m.
    pub fn height(&self, object: &Pose, anchor: &Pose) -> f64 {
        (self.point(object) - anchor.translation.vector).dot(&self.back(anchor))
    }

    /// The fixed placed orientation of the object relative to the target, if any.
    pub fn object_rotation_in_target(&self) -> Option<UnitQuaternion<f64>> {
        let [x, z] = self.axes.object_axes_in_target?;
        let (x, z) = (Vector3::from(x), Vector3::from(z));
        let y = z.cross(&x);
        Some(UnitQuaternion::from_rotation_matrix(
            &nalgebra::Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[
                x, y, z,
            ])),
        ))
    }

    /// The object's goal pose over `target` at height `dz_m`, for an object now at `object`
    /// held at `object_to_tcp` (`object⁻¹ · tcp`): the yaw is the symmetric choice that keeps
    /// the hand short of the target (nearer the robot), within the wrist's travel, turning the
    /// least; `aim` (base frame) and `aim_yaw` are the human's aim errors.
    pub fn object_goal(
        &self,
        object: &Pose,
        object_to_tcp: &Pose,
        target: &Pose,
        dz_m: f64,
        aim: Vector3<f64>,
        aim_yaw: f64,
    ) -> Pose {
        let cramped = |goal: &Pose| cramped_penalty(&(goal * object_to_tcp));
        self.object_goal_with(object, object_to_tcp, target, dz_m, aim, aim_yaw, &cramped)
    }

    /// [`Self::object_goal`] with `extra` instead of its cramped-hand cost
    /// ([`cramped_penalty`]) added to the cost of each symmetric yaw, given the object's goal
    /// pose at that yaw (what the yaw means for a later step: where Tool Hang's frame points
    /// its arm decides how the tool is hung on it; in `attach` the hand-off's turn is TAMP's,
    /// so the operator adds no cramped cost there).
    #[allow(clippy::too_many_arguments)] // object_goal's arguments and the extra cost.
    pub fn object_goal_with(
        &self,
        object: &Pose,
        object_to_tcp: &Pose,
        target: &Pose,
        dz_m: f64,
        aim: Vector3<f64>,
        aim_yaw: f64,
        extra: &dyn Fn(&Pose) -> f64,
    ) -> Pose {
        let p = target.translation.vector + self.back(target) * dz_m + aim;
        if let Some(r) = self.object_rotation_in_target() {
            // A fixed orientation: the object's point at `p`.
            let rot =
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), aim_yaw) * target.rotation * r;
            let point = rot * Vector3::from(self.axes.point_in_object);
            return Pose::from_parts(Translation3::from(p - point), rot);
        }
        let yaw_now = yaw_of(object);
        let at = |yaw: f64| {
            let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), wrap(yaw - yaw_now))
                * object.rotation;
            Pose::from_parts(Translation3::from(p), rot)
        };
        let u_now = hand_turn(&(object * object_to_tcp));
        let cost = |yaw: f64| {
            let goal = at(yaw);
            let tcp = goal * object_to_tcp;
            let u = hand_turn(&tcp);
            let beyond = tcp.translation.x - goal.translation.x > 0.03;
            turn_cost(u, u_now) + if beyond { 3.0 } else { 0.0 } + extra(&goal)
        };
        // The object yaw that puts the hand's x along the target's: the hand's yaw is the
        // object's plus the grasp's turn about the (upright) object.
        let base = if self.yaw_by_hand {
            yaw_of(target) - wrap(yaw_of(&(object * object_to_tcp)) - yaw_now)
        } else {
            yaw_of(target)
        };
        let yaw = candidates(base, self.yaw_symmetry_rad)
            .min_by(|a, b| cost(*a).total_cmp(&cost(*b)))
            .unwrap_or(yaw_now);
        at(yaw + aim_yaw)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_helpers_agree() {
        for yaw in [-3.0, -1.0, 0.0, 0.5, 2.9] {
            let p = top_down(Vector3::new(0.1, 0.2, 0.3), yaw);
            assert!((yaw_of(&p) - yaw).abs() < 1e-12);
            // Pointing down.
            assert!((p.rotation * Vector3::z() + Vector3::z()).norm() < 1e-12);
        }
        assert!((wrap(3.0 * PI) - PI).abs() < 1e-12);
        assert!((wrap(-0.5) + 0.5).abs() < 1e-12);
    }

    #[test]
    fn a_small_turn_is_small_across_the_cut_and_never_out_of_range() {
        // Two hands 0.01 rad apart either side of the cut (heading 0).
        let at = Vector3::new(0.5, 0.0, 0.2);
        let (a, b) = (
            hand_turn(&top_down(at, HAND_TURN_CUT_RAD - 0.005)),
            hand_turn(&top_down(at, HAND_TURN_CUT_RAD + 0.005)),
        );
        assert!((a - b).abs() > 6.0, "{a} {b}: the estimate is 2 pi apart");
        assert!((turn_between(a, b) - 0.01).abs() < 1e-9);
        assert!((turn_between(b, a) + 0.01).abs() < 1e-9);
        // A large turn keeps its way round (the one that stays in the joint's travel).
        assert!((turn_between(-1.0, 3.0) - 4.0).abs() < 1e-12);
        // Staying out of the comfortable range costs the (small) turn only; a large turn out
        // of it is penalized.
        assert!(turn_cost(-2.3, -2.31) < 0.02);
        assert!(turn_cost(-2.3, -0.7) > 10.0);
        assert!(turn_cost(-0.7, -2.3) < 2.0);
    }

    #[test]
    fn a_level_hand_with_its_wrist_against_the_robot_or_out_of_reach_is_cramped() {
        let pointing = |at: [f64; 3], dir: Vector3<f64>| {
            Pose::from_parts(
                Translation3::new(at[0], at[1], at[2]),
                UnitQuaternion::rotation_between(&Vector3::z(), &dir).unwrap(),
            )
        };
        // Pointing forward at 0.4 m: the wrist 0.19 m from the base axis.
        assert!(cramped_penalty(&pointing([0.4, 0.0, 0.2], Vector3::x())) > 0.0);
        // Pointing sideways there: the wrist 0.45 m out.
        assert_eq!(
            cramped_penalty(&pointing([0.4, 0.0, 0.2], Vector3::y())),
            0.0
        );
        // Pointing back at the robot from 0.6 m: the wrist 0.81 m out.
        assert!(cramped_penalty(&pointing([0.6, 0.0, 0.2], -Vector3::x())) > 0.0);
        // A hand pointing down is never.
        assert_eq!(
            cramped_penalty(&top_down(Vector3::new(0.1, 0.0, 0.2), 0.0)),
            0.0
        );
    }

    #[test]
    fn the_nut_goes_on_with_the_handle_towards_the_robot() {
        let task = hitl_core::task::builtin("square").unwrap().unwrap();
        let skills = TaskSkills::for_task(&task).unwrap();
        let place = skills.place("square_nut", "square_peg").unwrap();
        let grasp = skills.grasp("square_nut").unwrap();
        let peg = Pose::translation(0.79, 0.1, 0.03);
        for nut_yaw in [0.0, 1.0, 2.5, -2.0] {
            let nut = Pose::from_parts(
                Translation3::new(0.5, 0.2, 0.01),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), nut_yaw),
            );
            let tcp = grasp.tcp(
                &nut,
                &top_down(Vector3::new(0.5, 0.0, 0.3), 0.0),
                Vector3::zeros(),
                0.0,
                0,
            );
            let rel = nut.inverse() * tcp;
            let goal = place.object_goal(&nut, &rel, &peg, 0.13, Vector3::zeros(), 0.0);
            let tcp_goal = goal * rel;
            assert!(
                tcp_goal.translation.x < goal.translation.x + 0.03,
                "yaw {nut_yaw}: hand beyond the peg"
            );
            assert!((goal.translation.z - 0.16).abs() < 1e-12);
        }
    }

    #[test]
    fn the_round_pod_is_turned_by_the_hand_not_by_its_own_yaw() {
        let task = hitl_core::task::builtin("coffee").unwrap().unwrap();
        let skills = TaskSkills::for_task(&task).unwrap();
        let place = *skills.place("coffee_pod", "coffee_machine").unwrap();
        let machine_yaw = -FRAC_PI_2 / 3.0;
        let machine = Pose::from_parts(
            Translation3::new(0.56, -0.1, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), machine_yaw),
        );
        // Off the machine's x mod pi by this much, for the turn the hand needs.
        let off = |yaw: f64| {
            let d = wrap(yaw - machine_yaw).rem_euclid(PI);
            d.min(PI - d)
        };
        // The planner's hand-off: the hand already along the machine (mod pi), the pod held
        // at any turn about its axis.
        for (hand_yaw, pod_turn) in [(machine_yaw, 1.2), (machine_yaw + PI, -1.5), (0.3, 0.4)] {
            let tcp = top_down(Vector3::new(0.5, -0.05, 0.33), hand_yaw);
            let pod = Pose::from_parts(
                Translation3::new(0.5, -0.05, 0.30),
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), hand_yaw + pod_turn),
            );
            let rel = pod.inverse() * tcp;
            let goal = place.object_goal(&pod, &rel, &machine, 0.075, Vector3::zeros(), 0.0);
            let hand = yaw_of(&(goal * rel));
            assert!(off(hand) < 1e-9, "hand {hand} pod turn {pod_turn}");
            // The pod's own yaw is left where the grasp puts it.
            assert!(off(yaw_of(&goal) - pod_turn) < 1e-9);
            // Matching the pod's yaw instead would have turned the hand.
            let by_pod = PlaceSpec {
                yaw_by_hand: false,
                ..place
            };
            let goal = by_pod.object_goal(&pod, &rel, &machine, 0.075, Vector3::zeros(), 0.0);
            assert!(off(yaw_of(&(goal * rel))) > 0.3, "pod turn {pod_turn}");
        }
    }

    #[test]
    fn partly_supported_tasks_say_which_goals() {
        let task = hitl_core::task::builtin("tool_hang").unwrap().unwrap();
        let skills = TaskSkills::for_task(&task).unwrap();
        assert!(skills.place("frame", "stand").is_some());
        assert!(skills.place("tool", "frame").is_some());
        assert!(skills.can_pick_and_place("tool", "frame"));
        // The frame lies flat: it is picked up as it lies and stood up in the hand.
        assert!(skills.can_pick_and_place("frame", "stand"));
        assert!(skills.grasp("frame").unwrap().stands_up);
        let mut other = task.clone();
        other.name = "no_such_task".into();
        let err = TaskSkills::for_task(&other).unwrap_err();
        assert!(err.to_string().contains("no_such_task"), "{err}");
    }
}
