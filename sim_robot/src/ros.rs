//! Conversions between the simulator's types and the ROS messages of the `sim_robot` node
//! (feature `node`). Pure functions: the node binary does the DDS side. Poses, joint states and
//! object states go through `hitl_ros::convert` (the conversions every node shares); what is
//! here is specific to this node (its messages' layouts, task literals, clouds, images).

use hitl_core::se3::Pose;
use hitl_ros::convert::{joint_state_to_msg, object_state_to_msg, pose_to_msg};
use hitl_tamp_msgs::msg;
use hitl_tamp_msgs::ros2_interfaces_jazzy_serde::{
    builtin_interfaces::msg::Time, geometry_msgs::msg as geometry_msgs,
    sensor_msgs::msg as sensor_msgs, std_msgs::msg::Header,
};
use hitl_tamp_msgs::std_ext::sensor_msgs::msg::{Image, PointCloud2, PointField};

use crate::render::{PointCloud, RgbImage};
use crate::sim::{JointState, ObjectReport, TaskStatus, JOINT_NAMES};

/// A ROS time from seconds (negative times clamp to 0).
pub fn time_from_s(t_s: f64) -> Time {
    let t = t_s.max(0.0);
    let sec = t.floor();
    let mut nanosec = ((t - sec) * 1e9).round() as u32;
    let mut sec = sec as i64;
    if nanosec >= 1_000_000_000 {
        nanosec -= 1_000_000_000;
        sec += 1;
    }
    Time {
        sec: i32::try_from(sec).unwrap_or(i32::MAX),
        nanosec,
    }
}

/// Seconds of a ROS time.
pub fn time_to_s(t: &Time) -> f64 {
    f64::from(t.sec) + f64::from(t.nanosec) * 1e-9
}

/// A header.
pub fn header(stamp: Time, frame_id: &str) -> Header {
    Header {
        stamp,
        frame_id: frame_id.to_string(),
    }
}

/// `joint_states`: [`JOINT_NAMES`] first (the robot's 7 arm and 2 finger joints, in that
/// order), then the scene's articulated fixtures' joints (the Coffee machine's `lid_hinge`),
/// positions and velocities, no efforts. Consumers look joints up by name.
pub fn joint_state_msg(js: &JointState, header: Header) -> sensor_msgs::JointState {
    let mut names: Vec<&str> = JOINT_NAMES.to_vec();
    let mut position = js.position.to_vec();
    let mut velocity = js.velocity.to_vec();
    for j in &js.fixture_joints {
        names.push(&j.name);
        position.push(j.position_rad);
        velocity.push(j.velocity_rad_per_s);
    }
    let mut m = joint_state_to_msg(header.stamp, &names, &position, &velocity)
        .expect("as many names as positions and velocities");
    m.header.frame_id = header.frame_id;
    m
}

/// `ee_pose`.
pub fn pose_stamped_msg(pose: &Pose, header: Header) -> geometry_msgs::PoseStamped {
    geometry_msgs::PoseStamped {
        header,
        pose: pose_to_msg(pose),
    }
}

/// `objects/ground_truth`: every object VISIBLE with confidence and fitness 1, kind = the task
/// object name (task files have no separate model ids), mean colour = the object's colour.
pub fn objects_msg(objects: &[ObjectReport], header: Header) -> msg::ObjectStateArray {
    msg::ObjectStateArray {
        header,
        objects: objects
            .iter()
            .map(|o| msg::ObjectState {
                mean_rgb: [o.rgba[0] as f32, o.rgba[1] as f32, o.rgba[2] as f32],
                ..object_state_to_msg(&o.name, &o.name, &o.pose_in_base)
            })
            .collect(),
    }
}

/// Parses a goal literal as task files write it, `Pred(a, b)` or `not Pred(a)`.
pub fn parse_literal(text: &str) -> msg::Literal {
    let t = text.trim();
    let (negated, t) = match t.strip_prefix("not ") {
        Some(rest) => (true, rest.trim()),
        None => (false, t),
    };
    let (predicate, args) = match (t.find('('), t.strip_suffix(')')) {
        (Some(open), Some(inner)) => (
            inner[..open].trim().to_string(),
            inner[open + 1..]
                .split(',')
                .map(|a| a.trim().to_string())
                .filter(|a| !a.is_empty())
                .collect(),
        ),
        _ => (t.to_string(), Vec::new()),
    };
    msg::Literal {
        predicate,
        args,
        negated,
    }
}

/// `task_state`.
pub fn task_state_msg(status: &TaskStatus, header: Header) -> msg::TaskState {
    msg::TaskState {
        header,
        task: status.task.clone(),
        seed: u32::try_from(status.seed).unwrap_or(u32::MAX),
        holding: status.holding().into_iter().map(parse_literal).collect(),
        success: status.report.success,
        step: status.step,
    }
}

/// Bytes per point of [`cloud_msg`]: x, y, z and rgb as float32.
pub const POINT_STEP: u32 = 16;

/// `camera/front/points`: organized (height × width), little-endian, fields x, y, z (float32,
/// m) and rgb (float32 holding 0x00RRGGBB, the PCL convention); pixels without a return are
/// NaN, so `is_dense` is false.
pub fn cloud_msg(cloud: &PointCloud, header: Header) -> PointCloud2 {
    let field = |name: &str, offset: u32| PointField {
        name: name.to_string(),
        offset,
        datatype: PointField::FLOAT32,
        count: 1,
    };
    let mut data = Vec::with_capacity(cloud.points.len() * POINT_STEP as usize);
    for (p, c) in cloud.points.iter().zip(&cloud.colors) {
        for v in p {
            data.extend_from_slice(&v.to_le_bytes());
        }
        let rgb = (u32::from(c[0]) << 16) | (u32::from(c[1]) << 8) | u32::from(c[2]);
        data.extend_from_slice(&rgb.to_le_bytes());
    }
    PointCloud2 {
        header,
        height: cloud.height,
        width: cloud.width,
        fields: vec![
            field("x", 0),
            field("y", 4),
            field("z", 8),
            field("rgb", 12),
        ],
        is_bigendian: false,
        point_step: POINT_STEP,
        row_step: POINT_STEP * cloud.width,
        data,
        is_dense: false,
    }
}

/// `camera/*/image_raw`: rgb8.
pub fn image_msg(image: &RgbImage, header: Header) -> Image {
    Image {
        header,
        height: image.height,
        width: image.width,
        encoding: "rgb8".to_string(),
        is_bigendian: 0,
        step: image.width * 3,
        data: image.data.clone(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn times_round_trip_and_carry() {
        let t = time_from_s(12.345_678_9);
        assert_eq!((t.sec, t.nanosec), (12, 345_678_900));
        assert!((time_to_s(&t) - 12.345_678_9).abs() < 1e-9);
        let t = time_from_s(0.999_999_999_9);
        assert_eq!((t.sec, t.nanosec), (1, 0));
        assert_eq!(time_from_s(-3.0).sec, 0);
    }

    #[test]
    fn joint_states_and_objects_carry_names_frames_and_colours() {
        let js = JointState {
            position: [0.1; 9],
            velocity: [0.0; 9],
            fixture_joints: vec![crate::sim::FixtureJoint {
                name: "lid_hinge".into(),
                position_rad: 1.2,
                velocity_rad_per_s: -0.5,
            }],
        };
        let m = joint_state_msg(&js, header(time_from_s(2.0), "x"));
        assert_eq!(m.name[8], "panda_finger_joint2");
        // The fixture's joint after the robot's.
        assert_eq!(
            (m.name[9].as_str(), m.position[9], m.velocity[9]),
            ("lid_hinge", 1.2, -0.5)
        );
        assert_eq!(
            (m.name.len(), m.position.len(), m.velocity.len()),
            (10, 10, 10)
        );
        assert_eq!((m.header.stamp.sec, m.header.frame_id.as_str()), (2, "x"));
        let o = ObjectReport {
            name: "cube_a".into(),
            role: hitl_core::task::ObjectRole::Movable,
            pose_in_base: Pose::translation(0.1, 0.2, 0.3),
            rgba: [0.9, 0.1, 0.1, 1.0],
        };
        let m = objects_msg(&[o], header(time_from_s(0.0), "panda_link0"));
        let s = &m.objects[0];
        assert_eq!(
            (s.name.as_str(), s.status),
            ("cube_a", msg::ObjectState::VISIBLE)
        );
        assert_eq!((s.confidence, s.mean_rgb[0]), (1.0, 0.9));
        assert_eq!(s.pose.position.z, 0.3);
    }

    #[test]
    fn literals_parse_as_written_in_task_files() {
        let l = parse_literal("Attached(square_nut, square_peg)");
        assert_eq!(l.predicate, "Attached");
        assert_eq!(l.args, vec!["square_nut", "square_peg"]);
        assert!(!l.negated);
        let l = parse_literal(" not Open(lid) ");
        assert!(l.negated && l.predicate == "Open" && l.args == vec!["lid"]);
        let l = parse_literal("HandEmpty");
        assert!(l.args.is_empty() && l.predicate == "HandEmpty");
    }

    #[test]
    fn cloud_layout_is_xyz_rgb_float32_little_endian() {
        let cloud = PointCloud {
            width: 2,
            height: 1,
            points: vec![[1.0, -2.0, 0.5], [f32::NAN; 3]],
            colors: vec![[255, 128, 1], [0, 0, 0]],
        };
        let m = cloud_msg(&cloud, Header::default());
        assert_eq!(m.data.len(), 32);
        assert_eq!(m.row_step, 32);
        let f = |i: usize| f32::from_le_bytes(m.data[i..i + 4].try_into().unwrap());
        assert_eq!((f(0), f(4), f(8)), (1.0, -2.0, 0.5));
        let rgb = u32::from_le_bytes(m.data[12..16].try_into().unwrap());
        assert_eq!(rgb, 0x00ff_8001);
        assert!(f(16).is_nan());
        assert_eq!(
            m.fields
                .iter()
                .map(|f| (f.name.as_str(), f.offset))
                .collect::<Vec<_>>(),
            vec![("x", 0), ("y", 4), ("z", 8), ("rgb", 12)]
        );
    }
}
