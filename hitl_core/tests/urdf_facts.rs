//! The shipped Panda URDF/SRDF agree with `data/panda_facts.json` (the published kinematic
//! facts with their sources), and its forward kinematics agrees with the published
//! Denavit–Hartenberg table.

use std::collections::BTreeSet;
use std::path::PathBuf;

use hitl_core::model::{JointDrive, JointKind};
use hitl_core::panda::{self, Panda};
use hitl_core::se3::pose_distance;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::{rngs::ChaCha8Rng, RngExt, SeedableRng};
use serde_json::Value;

fn crate_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn facts() -> Value {
    let text = std::fs::read_to_string(crate_dir().join("data/panda_facts.json")).unwrap();
    serde_json::from_str(&text).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn v3(v: &Value) -> [f64; 3] {
    let a = v.as_array().unwrap();
    [f(&a[0]), f(&a[1]), f(&a[2])]
}

fn close(a: [f64; 3], b: [f64; 3], tol: f64) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() <= tol)
}

#[test]
fn vendored_facts_match_the_shared_copy_when_present() {
    let shared = crate_dir().join("../../shared/data/panda_facts.json");
    match std::fs::read(&shared) {
        Ok(bytes) => assert_eq!(
            bytes,
            std::fs::read(crate_dir().join("data/panda_facts.json")).unwrap(),
            "hitl_core/data/panda_facts.json differs from {}",
            shared.display()
        ),
        Err(_) => println!(
            "note: {} not present; checked the vendored copy only",
            shared.display()
        ),
    }
}

#[test]
fn generator_reproduces_the_committed_files() {
    let script = crate_dir().join("scripts/gen_panda_urdf.py");
    match std::process::Command::new("python3")
        .arg(&script)
        .arg("--check")
        .output()
    {
        Ok(out) => assert!(
            out.status.success(),
            "{} --check failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        ),
        Err(e) => println!("note: python3 not runnable ({e}); generator check skipped"),
    }
}

#[test]
fn urdf_joints_match_the_facts() {
    let facts = facts();
    let p = Panda::load().unwrap();
    let m = &p.model;
    let limits = &facts["joint_limits"]["franka_datasheet"];
    let mut seen = 0;
    for j in facts["kinematic_chain_urdf"]["joints"].as_array().unwrap() {
        let name = j["name"].as_str().unwrap();
        if name.starts_with("panda_finger_joint") || name == "panda_grasptarget_hand" {
            // The URDF uses franka_description's prismatic fingers and its panda_hand_tcp
            // (README: "Choices"); checked separately below.
            continue;
        }
        let joint = &m.joints()[m.joint_id(name).unwrap_or_else(|| panic!("{name} missing"))];
        assert_eq!(
            m.links()[joint.parent].name,
            j["parent"].as_str().unwrap(),
            "{name} parent"
        );
        assert_eq!(
            m.links()[joint.child].name,
            j["child"].as_str().unwrap(),
            "{name} child"
        );
        let expect = hitl_core::se3::pose_from_xyz_rpy(v3(&j["origin_xyz"]), v3(&j["origin_rpy"]));
        let d = pose_distance(&joint.origin, &expect);
        assert!(
            d.position_m < 1e-12 && d.angle_rad < 1e-12,
            "{name} origin off by {d:?}"
        );
        match j["type"].as_str().unwrap() {
            "revolute" => {
                assert_eq!(joint.kind, JointKind::Revolute, "{name}");
                let axis = v3(&j["axis"]);
                assert!(
                    close(joint.axis.into_inner().into(), axis, 1e-12),
                    "{name} axis"
                );
                let i = name
                    .trim_start_matches("panda_joint")
                    .parse::<usize>()
                    .unwrap()
                    - 1;
                let l = joint.limits.unwrap();
                assert_eq!(l.lower, f(&limits["position_lower"][i]), "{name} lower");
                assert_eq!(l.upper, f(&limits["position_upper"][i]), "{name} upper");
                assert_eq!(l.velocity, f(&limits["velocity"][i]), "{name} velocity");
                assert_eq!(l.effort, f(&limits["effort"][i]), "{name} effort");
                // URDF 1.0 carries no acceleration / jerk; the crate's constants do.
                assert_eq!(l.acceleration, f64::INFINITY, "{name} acceleration");
                assert_eq!(
                    panda::ACCELERATION_LIMITS_RAD_PER_S2[i],
                    f(&limits["acceleration"][i])
                );
                assert_eq!(panda::JERK_LIMITS_RAD_PER_S3[i], f(&limits["jerk"][i]));
                assert_eq!(
                    joint.drive,
                    JointDrive::Dof(i),
                    "{name} is configuration entry {i}"
                );
            }
            "fixed" => assert_eq!(joint.kind, JointKind::Fixed, "{name}"),
            other => panic!("unexpected joint type {other}"),
        }
        seen += 1;
    }
    assert_eq!(seen, 9, "7 arm joints, joint8 and the hand joint");
    assert_eq!(
        m.dof(),
        8,
        "7 arm joints and one finger joint (the other mimics it)"
    );

    // Fingers: prismatic along ±y of the hand at z 0.0584, 0 … 0.04 m; finger 2 mimics 1.
    for (name, axis) in [
        ("panda_finger_joint1", [0.0, 1.0, 0.0]),
        ("panda_finger_joint2", [0.0, -1.0, 0.0]),
    ] {
        let j = &m.joints()[m.joint_id(name).unwrap()];
        assert_eq!(j.kind, JointKind::Prismatic);
        assert_eq!(m.links()[j.parent].name, panda::HAND_LINK);
        assert!(close(
            j.origin.translation.vector.into(),
            [0.0, 0.0, 0.0584],
            1e-12
        ));
        assert!(close(j.axis.into_inner().into(), axis, 1e-12));
        let l = j.limits.unwrap();
        assert_eq!((l.lower, l.upper), (0.0, 0.04));
    }
    let j2 = &m.joints()[m.joint_id("panda_finger_joint2").unwrap()];
    assert!(
        matches!(j2.drive, JointDrive::Mimic(mm) if mm.source_dof == 7 && mm.multiplier == 1.0)
    );
    // TCP: franka_description's panda_hand_tcp, hand + 0.1034 m along z (facts' notes).
    let tcp = &m.joints()[m.joint_id("panda_hand_tcp_joint").unwrap()];
    assert!(close(
        tcp.origin.translation.vector.into(),
        [0.0, 0.0, 0.1034],
        1e-12
    ));
}

#[test]
fn collision_spheres_match_the_facts() {
    let facts = facts();
    let p = Panda::load().unwrap();
    let m = &p.model;
    let vamp = facts["vamp_sphere_model"]["links"].as_object().unwrap();
    let curobo = facts["curobo_sphere_model"]["links"].as_object().unwrap();
    let mut total = 0;
    for link in m.links() {
        let source = if panda::FINGER_LINKS.contains(&link.name.as_str()) {
            curobo
        } else {
            vamp
        };
        let expect = source
            .get(&link.name)
            .and_then(Value::as_array)
            .cloned()
            .unwrap_or_default();
        let got = p.collision.link_spheres(m.link_id(&link.name).unwrap());
        assert_eq!(got.len(), expect.len(), "{} sphere count", link.name);
        for (g, e) in got.iter().zip(&expect) {
            assert!(
                close(g.center.coords.into(), v3(&e["center"]), 1e-12),
                "{} centre",
                link.name
            );
            assert_eq!(g.radius_m, f(&e["radius"]), "{} radius", link.name);
        }
        total += got.len();
    }
    // VAMP has 59 spheres with 2 per finger; the cuRobo fingers also have 2 each.
    assert_eq!(
        total as u64,
        facts["vamp_sphere_model"]["n_spheres"].as_u64().unwrap()
    );
}

#[test]
fn srdf_self_collision_pairs_are_vamps() {
    let facts = facts();
    let p = Panda::load().unwrap();
    let names = |a: usize, b: usize| {
        let (x, y) = (
            p.model.links()[a].name.clone(),
            p.model.links()[b].name.clone(),
        );
        if x < y {
            (x, y)
        } else {
            (y, x)
        }
    };
    let got: BTreeSet<(String, String)> = p
        .collision
        .self_collision_pairs()
        .iter()
        .map(|&(a, b)| names(a, b))
        .collect();
    let expect: BTreeSet<(String, String)> = facts["vamp_sphere_model"]
        ["self_collision_link_pairs"]
        .as_array()
        .unwrap()
        .iter()
        .map(|pair| {
            let (x, y) = (
                pair[0].as_str().unwrap().to_string(),
                pair[1].as_str().unwrap().to_string(),
            );
            if x < y {
                (x, y)
            } else {
                (y, x)
            }
        })
        .collect();
    assert_eq!(got, expect);
    let ready = p.srdf.group_state(panda::ARM_GROUP, "ready").unwrap();
    let mut q = vec![0.0; p.model.dof()];
    p.srdf.apply_state(&p.model, ready, &mut q).unwrap();
    assert_eq!(&q[..7], &panda::READY);
}

/// Modified (Craig) DH: T_{i−1,i} = RotX(α) · TransX(a) · RotZ(θ) · TransZ(d).
fn mdh_flange(rows: &[Value], q: &[f64]) -> Isometry3<f64> {
    let mut t = Isometry3::identity();
    for (i, r) in rows.iter().enumerate() {
        let theta = if i < 7 { q[i] } else { 0.0 };
        t = t
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), f(&r["alpha"]))
            * Translation3::new(f(&r["a"]), 0.0, 0.0)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta)
            * Translation3::new(0.0, 0.0, f(&r["d"]));
    }
    t
}

#[test]
fn urdf_flange_matches_the_published_dh_table() {
    let facts = facts();
    let rows = facts["dh_modified_craig"]["rows"]
        .as_array()
        .unwrap()
        .clone();
    assert_eq!(rows.len(), 8);
    let p = Panda::load().unwrap();
    let flange = p.model.link_id(panda::FLANGE_LINK).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (lo, hi) = (p.arm.lower_limits().to_vec(), p.arm.upper_limits().to_vec());
    let mut worst = (0.0f64, 0.0f64);
    for k in 0..200 {
        let arm: Vec<f64> = if k == 0 {
            vec![0.0; 7]
        } else {
            (0..7).map(|i| rng.random_range(lo[i]..=hi[i])).collect()
        };
        let q = p.configuration(&arm, 0.02).unwrap();
        let urdf = p.model.link_poses(&q).unwrap()[flange];
        let d = pose_distance(&urdf, &mdh_flange(&rows, &arm));
        worst = (worst.0.max(d.position_m), worst.1.max(d.angle_rad));
    }
    println!(
        "URDF vs MDH flange over 200 configurations: {:.2e} m, {:.2e} rad",
        worst.0, worst.1
    );
    assert!(worst.0 < 1e-9 && worst.1 < 1e-9, "{worst:?}");
}
