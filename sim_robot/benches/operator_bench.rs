//! The scripted operator's figures (issue 3, "What must show"): per task, N seeded trials of
//! conventional teleoperation (`full_teleop` from a reset) with the success rate and the mean
//! episode length, and N seeded human `attach` steps from a constructed pre-contact pose with
//! the human segment lengths (to compare with TASKS.md's 19.8 steps for Square).
//!
//! `cargo bench -p sim_robot --no-default-features --bench operator_bench -- [--trials N]
//! [--seed S] [--noise 0|1|2] [--human-view operator|ground_truth] [--task NAME]...` — the
//! last line printed is one JSON object. `--noise` sets the sim's pose-noise level; the human
//! sees the true poses (`objects/operator_view`, decision 0007) unless `--human-view
//! ground_truth` gives it the noisy `objects/ground_truth` instead.
//!
//! `--trace SEED` (with one `--task`) runs that seed's `full_teleop` trial alone and prints
//! what happened: each phase change of the human with the TCP and object positions, what the
//! sim's contact check stopped (moving part and obstacle, with the fraction of the motion
//! made), grasps and releases, and the human's debug log. `--failures-only` skips the attach
//! steps and prints only failed seeds.

use std::time::Instant;

use sim_robot::operator::trial::{observe_view, use_osc};
use sim_robot::operator::Phase;

use sim_robot::operator::trial::{pre_contact, run_trial_viewing, ObjectView, TrialResult};
use sim_robot::operator::{HumanModel, NeededAction, ScriptedOperator, SUPPORTED_TASKS};
use sim_robot::sim::load_task;
use sim_robot::{NoiseLevel, SimConfig, Simulator};

/// Step limit of a conventional episode (60 s at 20 Hz).
const FULL_TELEOP_MAX_STEPS: u64 = 1200;
/// Step limit of one human step (20 s).
const ATTACH_MAX_STEPS: u64 = 400;
/// Pre-contact pose error (TAMP's approach is not exact): up to 5 mm and 0.1 rad.
const PRE_CONTACT_OFFSET_M: f64 = 0.005;
const PRE_CONTACT_YAW_RAD: f64 = 0.1;

struct Summary {
    trials: usize,
    successes: usize,
    mean_steps: f64,
    median_steps: f64,
    mean_attempts: f64,
    fumbles: u32,
    blocked: u32,
    missed: u32,
}

fn summarise(results: &[TrialResult], steps: impl Fn(&TrialResult) -> Option<u64>) -> Summary {
    let ok: Vec<u64> = results
        .iter()
        .filter(|r| r.success)
        .filter_map(&steps)
        .collect();
    let mut sorted = ok.clone();
    sorted.sort_unstable();
    let n = results.len().max(1) as f64;
    Summary {
        trials: results.len(),
        successes: results.iter().filter(|r| r.success).count(),
        mean_steps: if ok.is_empty() {
            f64::NAN
        } else {
            ok.iter().sum::<u64>() as f64 / ok.len() as f64
        },
        median_steps: sorted.get(sorted.len() / 2).map_or(f64::NAN, |&v| v as f64),
        mean_attempts: results
            .iter()
            .map(|r| f64::from(r.stats.attempts))
            .sum::<f64>()
            / n,
        fumbles: results.iter().map(|r| r.stats.fumbles).sum(),
        blocked: results.iter().map(|r| r.stats.blocked).sum(),
        missed: results.iter().map(|r| r.stats.missed_grasps).sum(),
    }
}

fn json_num(v: f64) -> String {
    if v.is_finite() {
        format!("{v:.2}")
    } else {
        "null".into()
    }
}

fn summary_json(s: &Summary) -> String {
    format!(
        "{{\"trials\": {}, \"successes\": {}, \"success_rate\": {}, \"mean_steps\": {}, \"median_steps\": {}, \"mean_attempts\": {}, \"fumbles\": {}, \"blocked\": {}, \"missed_grasps\": {}}}",
        s.trials,
        s.successes,
        json_num(s.successes as f64 / s.trials.max(1) as f64),
        json_num(s.mean_steps),
        json_num(s.median_steps),
        json_num(s.mean_attempts),
        s.fumbles,
        s.blocked,
        s.missed
    )
}

fn print_line(label: &str, s: &Summary) {
    println!(
        "  {label:<34} {:>3}/{:<3} ok  mean {:>6.1} steps  median {:>5.0}  attempts {:.2}  fumbles {}  blocked {}  missed grasps {}",
        s.successes, s.trials, s.mean_steps, s.median_steps, s.mean_attempts, s.fumbles, s.blocked, s.missed
    );
}

/// Prints the operator's debug log (the trace's phase and stall messages).
struct TraceLog;

impl log::Log for TraceLog {
    fn enabled(&self, m: &log::Metadata<'_>) -> bool {
        m.level() <= log::Level::Debug && m.target().starts_with("sim_robot::operator")
    }
    fn log(&self, r: &log::Record<'_>) {
        if self.enabled(r.metadata()) {
            println!("    log: {}", r.args());
        }
    }
    fn flush(&self) {}
}

/// One `full_teleop` trial of `def` with `seed`, traced step by step.
fn trace(def: &hitl_core::task::TaskDef, model: HumanModel, seed: u64, noise: NoiseLevel) {
    let _ = log::set_logger(&TraceLog).map(|()| log::set_max_level(log::LevelFilter::Debug));
    let mut sim =
        Simulator::new(SimConfig::default(), def.clone(), seed, noise).expect("the task loads");
    let mut human = ScriptedOperator::new(def.clone(), model, seed).expect("supported");
    use_osc(&mut sim).expect("the OSC");
    human.hand_off(NeededAction::FullTeleop, sim.time_s());
    let mut last_phase = Phase::Idle;
    let mut last_block = None;
    let names: Vec<String> = sim
        .world()
        .objects()
        .iter()
        .map(|o| o.name.clone())
        .collect();
    for step in 0..FULL_TELEOP_MAX_STEPS {
        let obs = observe_view(&sim, ObjectView::Operator).expect("observed");
        if obs.success {
            println!("  step {step}: success");
            return;
        }
        let cmd = human.step(&obs);
        if human.phase() != last_phase {
            last_phase = human.phase();
            let p = obs.ee_pose.translation.vector;
            let z = obs.ee_pose.rotation * nalgebra::Vector3::z();
            print!(
                "  step {step}: {last_phase:?}  tcp ({:.3}, {:.3}, {:.3}) z-axis ({:.2}, {:.2}, {:.2})  q {:.2?}",
                p.x, p.y, p.z, z.x, z.y, z.z, sim.world().q_arm()
            );
            for (n, o) in &obs.objects {
                let t = o.translation.vector;
                let x = o.rotation * nalgebra::Vector3::x();
                print!(
                    "  {n} ({:.3}, {:.3}, {:.3}) x-axis ({:.2}, {:.2}, {:.2})",
                    t.x, t.y, t.z, x.x, x.y, x.z
                );
            }
            println!("  holds {:?}", obs.holding);
        }
        sim.command_twist(&cmd.twist, sim.time_s()).expect("twist");
        sim.command_gripper(&[cmd.gripper]).expect("gripper");
        let r = sim.step();
        let owner = |o: sim_robot::world::Owner| match o.object() {
            Some(i) => names[i].clone(),
            None => format!("{o:?}"),
        };
        let block = r.arm_blocked_by.map(|(a, b)| (owner(a), owner(b)));
        if block != last_block {
            println!(
                "  step {step}: blocked {block:?} (fraction made {:.3})",
                r.min_arm_fraction
            );
            last_block = block;
        }
        if let Some(i) = r.grasped {
            println!("  step {step}: grasped {}", names[i]);
        }
        if let Some(i) = r.released {
            println!("  step {step}: released {}", names[i]);
        }
    }
    println!(
        "  failed after {FULL_TELEOP_MAX_STEPS} steps: {:?}",
        human.stats()
    );
}

fn main() {
    let mut trials = 20usize;
    let mut trace_seed: Option<u64> = None;
    let mut failures_only = false;
    let mut seed0 = 0u64;
    let mut tasks: Vec<String> = Vec::new();
    let mut noise = NoiseLevel::None;
    let mut view = ObjectView::Operator;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--trials" => trials = args.next().and_then(|v| v.parse().ok()).unwrap_or(trials),
            "--seed" => seed0 = args.next().and_then(|v| v.parse().ok()).unwrap_or(seed0),
            "--task" => tasks.extend(args.next()),
            "--trace" => trace_seed = args.next().and_then(|v| v.parse().ok()),
            "--failures-only" => failures_only = true,
            "--noise" => {
                noise = args
                    .next()
                    .and_then(|v| v.parse().ok())
                    .and_then(NoiseLevel::from_msg)
                    .unwrap_or(noise)
            }
            "--human-view" => match args.next().as_deref() {
                Some("operator") => view = ObjectView::Operator,
                Some("ground_truth") => view = ObjectView::GroundTruth,
                other => panic!("--human-view operator|ground_truth, not {other:?}"),
            },
            // cargo bench passes --bench.
            _ => {}
        }
    }
    if tasks.is_empty() {
        tasks = [
            "square",
            "stack_three",
            "coffee",
            "three_piece_assembly",
            "tool_hang",
        ]
        .map(String::from)
        .to_vec();
    }
    let model = HumanModel::default();
    println!("scripted operator, default human model: {model:?}");
    println!("supported tasks: {}", SUPPORTED_TASKS.join(", "));
    println!("sim pose noise (objects/ground_truth): {noise:?}; the human sees: {view:?}");
    let started = Instant::now();
    let mut json_tasks = Vec::new();
    for task in &tasks {
        println!("{task}:");
        let def = match load_task(task) {
            Ok(d) => d,
            Err(e) => {
                println!("  skipped: {e}");
                continue;
            }
        };
        let new_human = |seed: u64| ScriptedOperator::new(def.clone(), model, seed);
        if let Some(seed) = trace_seed {
            trace(&def, model, seed, noise);
            continue;
        }
        if let Err(e) = new_human(0) {
            println!("  skipped: {e}");
            json_tasks.push(format!("\"{task}\": {{\"supported\": false}}"));
            continue;
        }
        // Conventional teleoperation from a reset.
        let full_supported = new_human(0).is_ok_and(|h| h.supports(NeededAction::FullTeleop));
        let mut full = Vec::new();
        for k in 0..if full_supported { trials as u64 } else { 0 } {
            let seed = seed0 + k;
            let mut sim = Simulator::new(SimConfig::default(), def.clone(), seed, noise)
                .expect("the task loads");
            let mut human = new_human(seed).expect("supported");
            match run_trial_viewing(
                &mut sim,
                &mut human,
                NeededAction::FullTeleop,
                None,
                FULL_TELEOP_MAX_STEPS,
                view,
            ) {
                Ok(r) => {
                    if !r.success {
                        println!("  full_teleop seed {seed} failed: {r:?}");
                    }
                    full.push(r)
                }
                Err(e) => println!("  full_teleop seed {seed}: error {e}"),
            }
        }
        let full_s = summarise(&full, |r| r.effect_steps);
        if full_supported {
            print_line("full_teleop (steps to success)", &full_s);
        } else {
            println!("  full_teleop: not supported (some goal has no pick or place skill)");
        }
        // Human attach steps from a pre-contact pose.
        let mut attach_json = Vec::new();
        for (o, t) in def.attachments().into_iter().filter(|_| !failures_only) {
            let mut probe_sim =
                Simulator::new(SimConfig::default(), def.clone(), seed0, NoiseLevel::None)
                    .expect("the task loads");
            if let Err(e) = pre_contact(&mut probe_sim, &o, &t, 0.0, 0.0, seed0) {
                println!("  attach {o}->{t}: not supported ({e})");
                continue;
            }
            let mut res = Vec::new();
            for k in 0..trials as u64 {
                let seed = seed0 + k;
                let mut sim = Simulator::new(SimConfig::default(), def.clone(), seed, noise)
                    .expect("the task loads");
                if let Err(e) = pre_contact(
                    &mut sim,
                    &o,
                    &t,
                    PRE_CONTACT_OFFSET_M,
                    PRE_CONTACT_YAW_RAD,
                    seed,
                ) {
                    println!("  attach {o} on {t} seed {seed}: {e}");
                    continue;
                }
                let mut human = new_human(seed).expect("supported");
                match run_trial_viewing(
                    &mut sim,
                    &mut human,
                    NeededAction::Attach,
                    Some((&o, &t)),
                    ATTACH_MAX_STEPS,
                    view,
                ) {
                    Ok(r) => {
                        if !r.success {
                            println!(
                                "  attach {o} on {t} seed {seed} failed: {r:?}; joints at the end {:?}",
                                sim.world().joint_positions()
                            );
                        }
                        res.push(r)
                    }
                    Err(e) => println!("  attach seed {seed}: error {e}"),
                }
            }
            let effect = summarise(&res, |r| r.effect_steps);
            let done = summarise(&res, |r| r.done_steps);
            print_line(&format!("attach {o}->{t} (to effect)"), &effect);
            print_line(&format!("attach {o}->{t} (to done)"), &done);
            attach_json.push(format!(
                "{{\"object\": \"{o}\", \"target\": \"{t}\", \"to_effect\": {}, \"to_done_mean_steps\": {}}}",
                summary_json(&effect),
                json_num(done.mean_steps)
            ));
        }
        json_tasks.push(format!(
            "\"{task}\": {{\"supported\": true, \"full_teleop\": {}, \"attach\": [{}]}}",
            if full_supported {
                summary_json(&full_s)
            } else {
                "null".to_string()
            },
            attach_json.join(", ")
        ));
    }
    println!("wall time {:.1} s", started.elapsed().as_secs_f64());
    println!(
        "{{\"bench\": \"operator_bench\", \"trials_per_task\": {trials}, \"seed\": {seed0}, \"noise_level\": {}, \"human_view\": \"{view:?}\", \"control_rate_hz\": 20, \"tasks\": {{{}}}}}",
        noise.to_msg(),
        json_tasks.join(", ")
    );
}
