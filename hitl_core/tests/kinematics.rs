//! Forward kinematics against published Panda poses, Jacobians against finite differences,
//! IK round trips, a generic (non-Panda) URDF chain, and clear errors for bad URDFs.

use std::f64::consts::{FRAC_PI_2, PI};
use std::time::Instant;

use hitl_core::chain::KinematicChain;
use hitl_core::ik::{IkError, IkParams, IkSolver};
use hitl_core::model::{KinematicsError, ModelError, RobotModel};
use hitl_core::panda::{self, Panda};
use hitl_core::se3::{pose_distance, pose_from_xyz_rpy, Pose};
use nalgebra::{Matrix3, Matrix6xX, UnitQuaternion, Vector3};
use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};

fn assert_pose(pose: &Pose, xyz: [f64; 3], rot: Matrix3<f64>, tol: f64, what: &str) {
    let t = pose.translation.vector;
    assert!(
        (t - Vector3::from(xyz)).norm() < tol,
        "{what}: position {t:?}, expected {xyz:?}"
    );
    let r = pose.rotation.to_rotation_matrix().into_inner();
    assert!(
        (r - rot).norm() < tol,
        "{what}: rotation {r}, expected {rot}"
    );
}

#[test]
fn panda_fk_matches_published_poses() {
    let p = Panda::load().unwrap();
    let flange = KinematicChain::new(&p.model, panda::BASE_LINK, panda::FLANGE_LINK).unwrap();
    let down = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, -1.0));
    // Zero configuration: flange at (0.088, 0, 0.926) = (a7, 0, d1 + d3 + d5 − d_flange),
    // pointing down (Franka DH table; facts' `dh_modified_craig`).
    assert_pose(
        &flange.forward(&[0.0; 7]).unwrap(),
        [0.088, 0.0, 0.926],
        down,
        1e-9,
        "zero flange",
    );
    // The hand TCP is 0.1034 m further along the flange z axis (down), hand yawed −π/4.
    let tcp_zero = p.arm.forward(&[0.0; 7]).unwrap();
    let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -PI / 4.0);
    let tcp_rot = down * yaw.to_rotation_matrix().into_inner();
    assert_pose(
        &tcp_zero,
        [0.088, 0.0, 0.926 - 0.1034],
        tcp_rot,
        1e-9,
        "zero TCP",
    );
    // "ready" q = [0, −π/4, 0, −3π/4, 0, π/2, π/4]: the published end-effector pose
    // (franka_ros / libfranka O_T_EE at the start pose) is x = 0.307, y = 0, z = 0.487 with
    // the gripper pointing straight down and its x axis along the base x axis.
    let ready_tcp = p.arm.forward(&panda::READY).unwrap();
    assert_pose(&ready_tcp, [0.307, 0.0, 0.487], down, 1e-3, "ready TCP");
    let ready_flange = flange.forward(&panda::READY).unwrap();
    assert!(
        (ready_flange.translation.vector
            - ready_tcp.translation.vector
            - Vector3::new(0.0, 0.0, 0.1034))
        .norm()
            < 1e-9
    );
    // The whole-tree FK agrees with the chain.
    let q = p.configuration(&panda::READY, 0.04).unwrap();
    let all = p.model.link_poses(&q).unwrap();
    let d = pose_distance(&all[p.model.link_id(panda::TCP_LINK).unwrap()], &ready_tcp);
    assert!(d.position_m < 1e-12 && d.angle_rad < 1e-12);
    // Fingers open 0.04 m each along ±y of the hand.
    let hand = all[p.model.link_id(panda::HAND_LINK).unwrap()];
    let left = all[p.model.link_id("panda_leftfinger").unwrap()];
    let right = all[p.model.link_id("panda_rightfinger").unwrap()];
    let l_local = hand.inverse() * left;
    let r_local = hand.inverse() * right;
    assert!((l_local.translation.vector - Vector3::new(0.0, 0.04, 0.0584)).norm() < 1e-12);
    assert!((r_local.translation.vector - Vector3::new(0.0, -0.04, 0.0584)).norm() < 1e-12);
}

/// Central-difference Jacobian: linear part from positions, angular part from the rotation
/// vector of R(q + h) R(q − h)ᵀ.
fn numeric_jacobian(chain: &KinematicChain, q: &[f64], h: f64) -> Matrix6xX<f64> {
    let mut j = Matrix6xX::zeros(q.len());
    for i in 0..q.len() {
        let (mut qp, mut qm) = (q.to_vec(), q.to_vec());
        qp[i] += h;
        qm[i] -= h;
        let (tp, tm) = (chain.forward(&qp).unwrap(), chain.forward(&qm).unwrap());
        let v = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
        let w = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
        j.column_mut(i)
            .copy_from_slice(&[v.x, v.y, v.z, w.x, w.y, w.z]);
    }
    j
}

fn random_q(rng: &mut ChaCha8Rng, chain: &KinematicChain) -> Vec<f64> {
    (0..chain.dof())
        .map(|i| {
            let (lo, hi) = (
                chain.lower_limits()[i].max(-PI),
                chain.upper_limits()[i].min(PI),
            );
            rng.random_range(lo..=hi)
        })
        .collect()
}

#[test]
fn panda_jacobian_matches_finite_differences() {
    let p = Panda::load().unwrap();
    let tcp = pose_from_xyz_rpy([0.01, -0.02, 0.03], [0.1, 0.2, 0.3]);
    let chain = p.arm.clone().with_tcp(tcp);
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut worst = 0.0f64;
    for _ in 0..100 {
        let q = random_q(&mut rng, &chain);
        let j = chain.jacobian(&q).unwrap();
        let n = numeric_jacobian(&chain, &q, 1e-6);
        worst = worst.max((j - n).abs().max());
    }
    println!("Panda Jacobian vs central differences, 100 configurations: max |ΔJ| = {worst:.2e}");
    assert!(worst < 1e-7, "{worst}");
}

/// A non-Panda robot: continuous, prismatic (off-axis), revolute about a tilted axis, fixed
/// joints with rpy origins, a mimic joint on the chain, and a side branch.
const GENERIC: &str = r#"
<robot name="generic">
  <link name="base"/>
  <link name="l1"/>
  <link name="l2"/>
  <link name="l3"/>
  <link name="l4"/>
  <link name="tool"/>
  <link name="side"/>
  <joint name="j_cont" type="continuous">
    <origin xyz="0 0 0.2" rpy="0 0 0.3"/>
    <parent link="base"/><child link="l1"/>
    <axis xyz="0 0 1"/>
  </joint>
  <joint name="j_slide" type="prismatic">
    <origin xyz="0.1 0 0" rpy="0.2 0 0"/>
    <parent link="l1"/><child link="l2"/>
    <axis xyz="1 1 0"/>
    <limit lower="-0.2" upper="0.3" effort="10" velocity="0.5"/>
  </joint>
  <joint name="j_tilt" type="revolute">
    <origin xyz="0 0.15 0.05" rpy="0.1 -0.4 0.7"/>
    <parent link="l2"/><child link="l3"/>
    <axis xyz="0 0.6 0.8"/>
    <limit lower="-2" upper="2" effort="10" velocity="1"/>
  </joint>
  <joint name="j_follow" type="revolute">
    <origin xyz="0.25 0 0" rpy="-0.3 0.2 0"/>
    <parent link="l3"/><child link="l4"/>
    <axis xyz="1 0 0"/>
    <limit lower="-3" upper="3" effort="10" velocity="1"/>
    <mimic joint="j_tilt" multiplier="-0.5" offset="0.1"/>
  </joint>
  <joint name="j_fixed" type="fixed">
    <origin xyz="0.1 0.02 -0.03" rpy="0.5 0.4 0.3"/>
    <parent link="l4"/><child link="tool"/>
  </joint>
  <joint name="j_side" type="revolute">
    <origin xyz="0 0 0.1"/>
    <parent link="l1"/><child link="side"/>
    <axis xyz="0 1 0"/>
    <limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
</robot>
"#;

#[test]
fn generic_chain_fk_matches_hand_composed_transforms() {
    let m = RobotModel::from_urdf_str(GENERIC).unwrap();
    assert_eq!(
        m.dof_names().collect::<Vec<_>>(),
        ["j_cont", "j_slide", "j_tilt", "j_side"]
    );
    let chain = KinematicChain::new(&m, "base", "tool").unwrap();
    assert_eq!(chain.joint_names(), ["j_cont", "j_slide", "j_tilt"]);
    assert_eq!(chain.movable_joint_count(), 4);
    let q = [0.7, 0.12, -0.9];
    let rot = |axis: Vector3<f64>, a: f64| {
        UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(axis), a)
    };
    let tr = |v: Vector3<f64>| nalgebra::Translation3::from(v);
    let expect = pose_from_xyz_rpy([0.0, 0.0, 0.2], [0.0, 0.0, 0.3])
        * rot(Vector3::z(), q[0])
        * pose_from_xyz_rpy([0.1, 0.0, 0.0], [0.2, 0.0, 0.0])
        * tr(Vector3::new(1.0, 1.0, 0.0).normalize() * q[1])
        * pose_from_xyz_rpy([0.0, 0.15, 0.05], [0.1, -0.4, 0.7])
        * rot(Vector3::new(0.0, 0.6, 0.8), q[2])
        * pose_from_xyz_rpy([0.25, 0.0, 0.0], [-0.3, 0.2, 0.0])
        * rot(Vector3::x(), -0.5 * q[2] + 0.1)
        * pose_from_xyz_rpy([0.1, 0.02, -0.03], [0.5, 0.4, 0.3]);
    let got = chain.forward(&q).unwrap();
    let d = pose_distance(&got, &expect);
    assert!(d.position_m < 1e-12 && d.angle_rad < 1e-12, "{d:?}");
    // Whole-tree FK with the robot configuration.
    let mut full = vec![0.0; m.dof()];
    chain.to_robot_config(&q, &mut full).unwrap();
    full[3] = 0.4;
    let poses = m.link_poses(&full).unwrap();
    let d = pose_distance(&poses[m.link_id("tool").unwrap()], &expect);
    assert!(d.position_m < 1e-12 && d.angle_rad < 1e-12);
    assert_eq!(chain.from_robot_config(&full).unwrap(), q.to_vec());
    // A sub-chain that does not start at the root.
    let sub = KinematicChain::new(&m, "l2", "l4").unwrap();
    assert_eq!(sub.joint_names(), ["j_tilt"]);
    // Not a serial chain from base to tip.
    assert!(matches!(
        KinematicChain::new(&m, "side", "tool"),
        Err(KinematicsError::NotAncestor { .. })
    ));
    assert!(matches!(
        chain.forward(&[0.0; 2]),
        Err(KinematicsError::ConfigLength {
            expected: 3,
            got: 2
        })
    ));
    assert!(matches!(
        chain.forward(&[0.0, f64::NAN, 0.0]),
        Err(KinematicsError::NonFinite { index: 1, .. })
    ));
}

#[test]
fn generic_jacobian_matches_finite_differences() {
    let m = RobotModel::from_urdf_str(GENERIC).unwrap();
    let chain = KinematicChain::new(&m, "base", "tool")
        .unwrap()
        .with_tcp(pose_from_xyz_rpy([0.05, 0.0, 0.02], [0.0, FRAC_PI_2, 0.0]));
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..50 {
        let q = random_q(&mut rng, &chain);
        let err = (chain.jacobian(&q).unwrap() - numeric_jacobian(&chain, &q, 1e-6))
            .abs()
            .max();
        assert!(err < 1e-7, "{err}");
    }
}

#[test]
fn panda_ik_round_trips_from_random_reachable_poses() {
    let p = Panda::load().unwrap();
    let chain = &p.arm;
    let mut solver = IkSolver::new(
        chain,
        IkParams {
            rng_seed: 42,
            ..IkParams::default()
        },
    )
    .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(2024);
    let n = 300;
    let (mut ok, mut from_seed, mut worst_pos, mut worst_ang, mut attempts) =
        (0, 0, 0.0f64, 0.0f64, 0);
    let mut near_seed_ok = 0;
    let t0 = Instant::now();
    for k in 0..n {
        let q_true = random_q(&mut rng, chain);
        let target = chain.forward(&q_true).unwrap();
        // Half from the mid configuration (a cold start), half from a nearby seed (tracking).
        let seed: Vec<f64> = if k % 2 == 0 {
            p.model.mid_configuration()[..7].to_vec()
        } else {
            q_true
                .iter()
                .map(|v| v + rng.random_range(-0.2..=0.2))
                .collect()
        };
        match solver.solve(&target, &seed) {
            Ok(sol) => {
                ok += 1;
                if k % 2 == 1 {
                    near_seed_ok += 1;
                }
                attempts += sol.attempts;
                if sol.attempts == 1 {
                    from_seed += 1;
                }
                assert!(
                    chain.within_limits(&sol.q, 0.0),
                    "solution outside the limits"
                );
                let d = pose_distance(&chain.forward(&sol.q).unwrap(), &target);
                assert!(d.within(1e-4, 1e-3), "reported success but {d:?}");
                worst_pos = worst_pos.max(d.position_m);
                worst_ang = worst_ang.max(d.angle_rad);
            }
            Err(e) => println!("target {k}: {e}"),
        }
    }
    let elapsed = t0.elapsed().as_secs_f64();
    let rate = ok as f64 / n as f64;
    println!(
        "IK round trips: {ok}/{n} solved ({:.1}%), {from_seed} from the seed, mean attempts {:.2}, \
         worst error {worst_pos:.2e} m / {worst_ang:.2e} rad, {:.2} ms per solve (test profile)",
        100.0 * rate,
        attempts as f64 / ok.max(1) as f64,
        1e3 * elapsed / n as f64
    );
    assert!(rate >= 0.97, "success rate {rate}");
    assert_eq!(
        near_seed_ok,
        n / 2,
        "every target near its seed must be solved"
    );
}

#[test]
fn ik_is_deterministic_for_a_seed_and_reports_failure_clearly() {
    let p = Panda::load().unwrap();
    let target = p
        .arm
        .forward(&[0.3, 0.2, -0.4, -1.8, 0.5, 1.9, -0.6])
        .unwrap();
    let seed = [0.0, 0.0, 0.0, -2.0, 0.0, 2.0, 0.0];
    let solve = |rng_seed| {
        let mut s = IkSolver::new(
            &p.arm,
            IkParams {
                rng_seed,
                ..IkParams::default()
            },
        )
        .unwrap();
        // Reject every solution whose joint 1 is negative, to force restarts.
        s.solve_filtered(&target, &seed, |q| q[0] > 0.0)
    };
    let a = solve(5).unwrap();
    let b = solve(5).unwrap();
    assert_eq!(a, b, "same seed, same result");
    assert!(a.q[0] > 0.0);
    // Out of reach: 2 m away.
    let far = pose_from_xyz_rpy([2.0, 0.0, 0.5], [PI, 0.0, 0.0]);
    let mut s = IkSolver::new(
        &p.arm,
        IkParams {
            max_attempts: 5,
            ..IkParams::default()
        },
    )
    .unwrap();
    match s.solve(&far, &seed) {
        Err(IkError::NotConverged {
            attempts,
            best_position_error_m,
            best_q,
            ..
        }) => {
            assert_eq!(attempts, 5);
            assert!(best_position_error_m > 0.9, "{best_position_error_m}");
            assert!(p.arm.within_limits(&best_q, 0.0));
        }
        other => panic!("expected NotConverged, got {other:?}"),
    }
    assert!(matches!(
        s.solve(&far, &[0.0; 3]),
        Err(IkError::Seed(KinematicsError::ConfigLength { .. }))
    ));
    assert!(IkSolver::new(
        &p.arm,
        IkParams {
            position_tolerance_m: 0.0,
            ..IkParams::default()
        }
    )
    .is_err());
}

#[test]
fn generic_ik_solves_with_a_mimic_joint() {
    let m = RobotModel::from_urdf_str(GENERIC).unwrap();
    let chain = KinematicChain::new(&m, "base", "tool").unwrap();
    // Three variables cannot reach arbitrary 6-D poses: targets come from FK.
    let mut solver = IkSolver::new(
        &chain,
        IkParams {
            rng_seed: 1,
            ..IkParams::default()
        },
    )
    .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let mut ok = 0;
    for _ in 0..50 {
        let q = random_q(&mut rng, &chain);
        let target = chain.forward(&q).unwrap();
        if let Ok(sol) = solver.solve(&target, &[0.0, 0.0, 0.0]) {
            assert!(pose_distance(&chain.forward(&sol.q).unwrap(), &target).within(1e-4, 1e-3));
            ok += 1;
        }
    }
    println!("generic 3-DoF chain IK: {ok}/50");
    assert!(ok >= 45, "{ok}/50");
}

fn load_err(urdf: &str) -> ModelError {
    RobotModel::from_urdf_str(urdf).expect_err("bad URDF must be rejected")
}

fn wrap(body: &str) -> String {
    format!(r#"<robot name="bad"><link name="a"/><link name="b"/>{body}</robot>"#)
}

const REV: &str = r#"<parent link="a"/><child link="b"/><axis xyz="0 0 1"/>"#;

#[test]
fn bad_urdfs_give_clear_errors() {
    let e = load_err("<robot name='x'><link name='a'>");
    assert!(matches!(e, ModelError::Parse(_)), "{e}");
    assert!(e.to_string().starts_with("URDF parse error"), "{e}");

    let e = load_err(&wrap(
        r#"<joint name="j" type="revolute"><parent link="a"/><child link="zz"/><limit lower="0" upper="1" velocity="1"/></joint>"#,
    ));
    assert!(
        matches!(&e, ModelError::UnknownLink { link, role: "child", .. } if link == "zz"),
        "{e}"
    );
    assert!(e.to_string().contains("\"zz\""), "{e}");

    let e = load_err(&wrap(&format!(
        r#"<joint name="j" type="revolute">{REV}</joint>"#
    )));
    assert!(
        matches!(&e, ModelError::InvalidLimits { joint, .. } if joint == "j"),
        "{e}"
    );
    assert!(e.to_string().contains("missing <limit>"), "{e}");

    let e = load_err(&wrap(&format!(
        r#"<joint name="j" type="revolute">{REV}<limit lower="1" upper="0" velocity="1"/></joint>"#
    )));
    assert!(matches!(e, ModelError::InvalidLimits { .. }), "{e}");

    let e = load_err(&wrap(
        r#"<joint name="j" type="revolute"><parent link="a"/><child link="b"/><axis xyz="0 0 0"/><limit lower="0" upper="1" velocity="1"/></joint>"#,
    ));
    assert!(matches!(e, ModelError::InvalidAxis { .. }), "{e}");

    let e = load_err(&wrap(
        r#"<joint name="j" type="floating"><parent link="a"/><child link="b"/></joint>"#,
    ));
    assert!(
        matches!(&e, ModelError::UnsupportedJoint { kind, .. } if kind == "floating"),
        "{e}"
    );

    let e = load_err(&wrap(""));
    assert!(
        matches!(&e, ModelError::MultipleRoots { roots } if roots.len() == 2),
        "{e}"
    );

    let e = load_err(&wrap(
        r#"<joint name="j1" type="fixed"><parent link="a"/><child link="b"/></joint><joint name="j2" type="fixed"><parent link="b"/><child link="a"/></joint>"#,
    ));
    assert!(
        matches!(e, ModelError::NoRoot | ModelError::MultipleParents { .. }),
        "{e}"
    );

    let e = load_err(r#"<robot name="bad"><link name="a"/><link name="a"/></robot>"#);
    assert!(
        matches!(&e, ModelError::DuplicateLink(n) if n == "a"),
        "{e}"
    );

    let e = load_err(&wrap(&format!(
        r#"<joint name="j" type="revolute">{REV}<limit lower="0" upper="1" velocity="1"/><mimic joint="nope"/></joint>"#
    )));
    assert!(
        matches!(&e, ModelError::InvalidMimic { source_joint, .. } if source_joint == "nope"),
        "{e}"
    );

    let e = load_err(
        r#"<robot name="bad"><link name="a"><collision><geometry><sphere radius="-1"/></geometry></collision></link></robot>"#,
    );
    assert!(
        matches!(&e, ModelError::InvalidGeometry { link, .. } if link == "a"),
        "{e}"
    );

    let e = RobotModel::from_urdf_file("/nonexistent/robot.urdf").unwrap_err();
    assert!(
        matches!(e, ModelError::Io { .. }) && e.to_string().contains("/nonexistent/robot.urdf"),
        "{e}"
    );

    // Unknown link names in queries.
    let m = RobotModel::from_urdf_str(GENERIC).unwrap();
    assert_eq!(
        KinematicChain::new(&m, "base", "nope").unwrap_err(),
        KinematicsError::UnknownLink("nope".into())
    );
}
