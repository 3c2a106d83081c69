//! The scripted operator against the simulator directly (no DDS): conventional teleoperation
//! (`full_teleop`) of Square from a reset, and the human `attach` step from a pre-contact pose.

use sim_robot::operator::trial::{pre_contact, run_trial};
use sim_robot::operator::{HumanModel, NeededAction, ScriptedOperator};
use sim_robot::sim::load_task;
use sim_robot::{NoiseLevel, SimConfig, Simulator};

fn sim(task: &str, seed: u64) -> Simulator {
    Simulator::builtin(SimConfig::default(), task, seed, NoiseLevel::None).unwrap()
}

fn human(task: &str, seed: u64, model: HumanModel) -> ScriptedOperator {
    ScriptedOperator::new(load_task(task).unwrap(), model, seed).unwrap()
}

#[test]
fn full_teleop_square_from_a_reset_succeeds_and_success_is_detected() {
    for seed in [1, 2] {
        let mut s = sim("square", seed);
        assert!(!s.task_status().unwrap().report.success);
        let mut h = human("square", seed, HumanModel::default());
        let r = run_trial(&mut s, &mut h, NeededAction::FullTeleop, None, 1200).unwrap();
        assert!(r.success, "seed {seed}: {r:?}");
        assert!(s.task_status().unwrap().report.success, "seed {seed}");
        // The human said done once it saw success, not before.
        let (effect, done) = (r.effect_steps.unwrap(), r.done_steps.unwrap());
        assert!(done >= effect, "seed {seed}: {r:?}");
    }
}

#[test]
fn attach_square_inserts_the_held_nut_and_lets_go() {
    let mut s = sim("square", 4);
    pre_contact(&mut s, "square_nut", "square_peg", 0.005, 0.1, 4).unwrap();
    assert!(s.world().held().is_some());
    assert!(!s.task_status().unwrap().report.success);
    let mut h = human("square", 4, HumanModel::default());
    let r = run_trial(
        &mut s,
        &mut h,
        NeededAction::Attach,
        Some(("square_nut", "square_peg")),
        400,
    )
    .unwrap();
    assert!(r.success, "{r:?}");
    assert!(s.world().held().is_none(), "the nut is still in the hand");
    assert!(r.done_steps.is_some(), "{r:?}");
}

#[test]
fn a_fumbled_insertion_is_noticed_and_retried() {
    // The first try misaligned by 12 mm (more than the 6.75 mm clearance): the nut lands on the
    // peg's top, the human sees the stall, backs off, re-aims and gets it in.
    let model = HumanModel {
        fumble_probability: 1.0,
        ..HumanModel::default()
    };
    let mut s = sim("square", 5);
    pre_contact(&mut s, "square_nut", "square_peg", 0.0, 0.0, 5).unwrap();
    let mut h = human("square", 5, model);
    let r = run_trial(
        &mut s,
        &mut h,
        NeededAction::Attach,
        Some(("square_nut", "square_peg")),
        400,
    )
    .unwrap();
    assert!(r.stats.fumbles >= 1 && r.stats.blocked >= 1, "{r:?}");
    assert!(r.success, "{r:?}");
}

#[test]
fn the_same_seed_gives_the_same_commands() {
    let run = |seed| {
        let mut s = sim("stack_three", 3);
        pre_contact(&mut s, "cube_a", "cube_b", 0.005, 0.1, 3).unwrap();
        let mut h = human("stack_three", seed, HumanModel::default());
        run_trial(
            &mut s,
            &mut h,
            NeededAction::Attach,
            Some(("cube_a", "cube_b")),
            200,
        )
        .unwrap();
        s.ee_pose_in_base()
    };
    assert_eq!(run(7), run(7));
    assert_ne!(run(7), run(8));
}

#[test]
fn full_teleop_coffee_seats_the_pod_and_closes_the_lid() {
    let mut s = sim("coffee", 1);
    let mut h = human("coffee", 1, HumanModel::default());
    let r = run_trial(&mut s, &mut h, NeededAction::FullTeleop, None, 1200).unwrap();
    assert!(r.success, "{r:?}");
    let lid = s.world().joint_positions()["lid_hinge"];
    assert!(lid < 15f64.to_radians(), "lid at {lid} rad");
}

#[test]
fn full_teleop_three_piece_assembly_stacks_both_pieces_by_their_knobs() {
    // Seed 2's first grasp is a fumble (the fingers close beside the knob): seen and redone.
    let mut s = sim("three_piece_assembly", 2);
    let mut h = human("three_piece_assembly", 2, HumanModel::default());
    let r = run_trial(&mut s, &mut h, NeededAction::FullTeleop, None, 1200).unwrap();
    assert!(r.success, "{r:?}");
    assert!(r.stats.fumbles >= 1 && r.stats.missed_grasps >= 1, "{r:?}");
    let holding = s.task_status().unwrap();
    let holding = holding.holding();
    for goal in ["Attached(piece_1, base)", "Attached(piece_2, piece_1)"] {
        assert!(holding.contains(&goal), "{goal} not in {holding:?}");
    }
}

#[test]
fn attach_inserts_each_piece_and_the_tool_hang_frame() {
    for (task, object, target) in [
        ("three_piece_assembly", "piece_1", "base"),
        ("three_piece_assembly", "piece_2", "piece_1"),
        ("tool_hang", "frame", "stand"),
        ("tool_hang", "tool", "frame"),
    ] {
        let mut s = sim(task, 2);
        pre_contact(&mut s, object, target, 0.003, 0.05, 2).unwrap();
        let mut h = human(task, 2, HumanModel::default());
        let r = run_trial(
            &mut s,
            &mut h,
            NeededAction::Attach,
            Some((object, target)),
            400,
        )
        .unwrap();
        assert!(r.success && r.done_steps.is_some(), "{task}: {r:?}");
    }
}

#[test]
fn full_teleop_tool_hang_stands_the_lying_frame_up_inserts_it_and_hangs_the_tool() {
    // The frame lies flat: grasped from above across its grip, lifted, rolled a quarter turn
    // about its arm (rod down), inserted; then the tool, turned on the way into its hanging
    // orientation, threaded onto the arm.
    let mut s = sim("tool_hang", 3);
    let mut h = human("tool_hang", 3, HumanModel::default());
    assert!(h.supports(NeededAction::FullTeleop));
    let r = run_trial(&mut s, &mut h, NeededAction::FullTeleop, None, 1200).unwrap();
    assert!(r.success && r.done_steps.is_some(), "{r:?}");
    assert!(s.task_status().unwrap().report.success);
}

#[test]
fn a_goal_without_a_skill_is_given_up_not_claimed_done() {
    // Tool Hang with its first goal asking for something the scripted human has no skill for
    // (the tool into the stand): conventional teleoperation neither moves nor says done.
    let mut task = load_task("tool_hang").unwrap();
    task.goals[0].literal = "Attached(tool, stand)".to_string();
    let h0 = ScriptedOperator::new(task.clone(), HumanModel::default(), 1).unwrap();
    assert!(!h0.supports(NeededAction::FullTeleop));
    assert!(h0.supports(NeededAction::Attach));
    let mut s = sim("tool_hang", 1);
    let tcp0 = s.ee_pose_in_base();
    let mut h = ScriptedOperator::new(task, HumanModel::default(), 1).unwrap();
    let r = run_trial(&mut s, &mut h, NeededAction::FullTeleop, None, 40).unwrap();
    assert!(!r.success && r.done_steps.is_none(), "{r:?}");
    assert_eq!(h.phase(), sim_robot::operator::Phase::GaveUp);
    let moved = (s.ee_pose_in_base().translation.vector - tcp0.translation.vector).norm();
    assert!(moved < 1e-3, "the hand moved {moved} m");
}
