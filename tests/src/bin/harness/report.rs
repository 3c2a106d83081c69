//! What a run measured: one record per episode, the summary (readable and as the final JSON
//! line), the paper's fleet-size rule from the measured rates, and the fleet_sim DES prediction
//! for the same durations, printed beside the measurement.

use fleet_queue::min_fleet_size;
use fleet_queue::sim::{simulate, DurationDist, SimConfig};
use hitl_tamp_msgs::action::RunEpisodeResult;
use serde_json::{json, Value};

use crate::options::{Mode, Options};

/// How an episode ended, as the gate said or as the harness saw it.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// The result's `outcome` constant.
    Gate(u8),
    /// The gate rejected the goal.
    Rejected,
    /// The harness gave up on it (the gate died, no answer in time); the text says why.
    Abandoned(String),
    /// Cancelled by the harness on Ctrl-C.
    Interrupted,
    /// With `--record`: the episode ran, but its bag is missing, unfinished or incomplete, or
    /// its recorder died during it (the text says which, and the gate's outcome). A lost demo
    /// is a loss to the system.
    RecordingFailed(String),
}

impl Outcome {
    /// Short name.
    pub fn name(&self) -> String {
        match self {
            Outcome::Gate(o) => match *o {
                RunEpisodeResult::SUCCESS => "SUCCESS".to_owned(),
                RunEpisodeResult::TAMP_FAILURE => "TAMP_FAILURE".to_owned(),
                RunEpisodeResult::HUMAN_FAILURE => "HUMAN_FAILURE".to_owned(),
                RunEpisodeResult::POLICY_FAILURE => "POLICY_FAILURE".to_owned(),
                RunEpisodeResult::HUMAN_TIMEOUT => "HUMAN_TIMEOUT".to_owned(),
                RunEpisodeResult::CANCELLED => "CANCELLED".to_owned(),
                RunEpisodeResult::ROBOT_LOST => "ROBOT_LOST".to_owned(),
                RunEpisodeResult::INVALID_GOAL => "INVALID_GOAL".to_owned(),
                other => format!("OUTCOME_{other}"),
            },
            Outcome::Rejected => "REJECTED".to_owned(),
            Outcome::Abandoned(_) => "ABANDONED".to_owned(),
            Outcome::Interrupted => "INTERRUPTED".to_owned(),
            Outcome::RecordingFailed(_) => "RECORDING_FAILED".to_owned(),
        }
    }

    /// The human (or policy) did not achieve an action's effects in time.
    pub fn is_human_failure(&self) -> bool {
        matches!(
            self,
            Outcome::Gate(
                RunEpisodeResult::HUMAN_FAILURE
                    | RunEpisodeResult::HUMAN_TIMEOUT
                    | RunEpisodeResult::POLICY_FAILURE
            )
        )
    }

    /// A rollout the paper's policy success rate counts: the episode ran to an outcome that is
    /// neither a TAMP failure nor a loss to the system (success, or the human/policy failed).
    pub fn is_valid_rollout(&self) -> bool {
        *self == Outcome::Gate(RunEpisodeResult::SUCCESS) || self.is_human_failure()
    }

    /// Lost to the system itself (robot lost, gate gone, goal refused, no answer): what the
    /// issue's "zero episodes lost to the system" counts.
    pub fn is_system_failure(&self) -> bool {
        matches!(
            self,
            Outcome::Gate(
                RunEpisodeResult::ROBOT_LOST
                    | RunEpisodeResult::INVALID_GOAL
                    | RunEpisodeResult::CANCELLED
            ) | Outcome::Rejected
                | Outcome::Abandoned(_)
                | Outcome::RecordingFailed(_)
        ) || matches!(self, Outcome::Gate(o) if *o > RunEpisodeResult::INVALID_GOAL)
    }
}

/// One episode.
#[derive(Debug, Clone)]
pub struct EpisodeRecord {
    /// Robot index.
    pub robot: u32,
    /// Episode index on that robot.
    pub index: u32,
    /// The goal's seed.
    pub seed: u32,
    /// How it ended.
    pub outcome: Outcome,
    /// The gate's result (default when there is none).
    pub result: RunEpisodeResult,
    /// Goal sent → result received (s, wall clock).
    pub wall_s: f64,
}

impl EpisodeRecord {
    /// One line of `episodes.jsonl`.
    pub fn to_json(&self) -> Value {
        let r = &self.result;
        json!({
            "robot": format!("robot_{}", self.robot),
            "episode": self.index,
            "seed": self.seed,
            "outcome": self.outcome.name(),
            "message": match &self.outcome { Outcome::Abandoned(why) | Outcome::RecordingFailed(why) => why.clone(), _ => r.message.clone() },
            "episode_id": r.episode_id,
            "wall_s": self.wall_s,
            "tamp_segments": r.tamp_segments,
            "human_segments": r.human_segments,
            "tamp_duration_s": r.tamp_duration_s,
            "human_duration_s": r.human_duration_s,
            "waiting_duration_s": r.waiting_duration_s,
            "handoffs": r.handoffs,
            "episode_steps": r.episode_steps,
            "human_steps": r.human_steps,
            "bag_path": r.bag_path,
        })
    }
}

/// The run's figures.
#[derive(Debug, Clone, PartialEq)]
pub struct Summary {
    /// Episodes with an outcome (interrupted ones excluded).
    pub episodes: u64,
    /// SUCCESS.
    pub successes: u64,
    /// TAMP_FAILURE.
    pub tamp_failures: u64,
    /// HUMAN_FAILURE, HUMAN_TIMEOUT, POLICY_FAILURE.
    pub human_failures: u64,
    /// Lost to the system (see [`Outcome::is_system_failure`]).
    pub system_failures: u64,
    /// Episodes without a TAMP failure or a loss to the system ([`Outcome::is_valid_rollout`]).
    pub valid_episodes: u64,
    /// The paper's policy metric: `successes / valid_episodes` (0 when none).
    pub policy_success_rate: f64,
    /// Operator busy time during the run window (s).
    pub operator_busy_s: f64,
    /// The run window: first goal sent → last result (s).
    pub wall_s: f64,
    /// `operator_busy_s / wall_s`.
    pub operator_busy_fraction: f64,
    /// `successes / (wall_s / 60)`.
    pub demos_per_operator_min: f64,
    /// Σ human steps / Σ human segments.
    pub mean_human_segment_steps: f64,
    /// Mean control steps per episode (episodes the gate ran).
    pub mean_episode_steps: f64,
    /// Human segments over all episodes.
    pub human_segments: u64,
    /// Σ human segment time (s).
    pub human_duration_s: f64,
    /// Σ robot time that is neither a human segment nor waiting for the operator (planning,
    /// TAMP, resets) (s): what produces the queue's items.
    pub robot_production_s: f64,
    /// Per-episode mean human segment duration samples (s), for the DES's spread.
    pub human_segment_samples_s: Vec<f64>,
    /// Per-episode production time per human segment samples (s).
    pub production_samples_s: Vec<f64>,
}

/// Computes the summary from the records and the operator's busy time over `wall_s`.
pub fn summarize(records: &[EpisodeRecord], operator_busy_s: f64, wall_s: f64) -> Summary {
    let counted: Vec<&EpisodeRecord> = records
        .iter()
        .filter(|r| r.outcome != Outcome::Interrupted)
        .collect();
    let ran: Vec<&EpisodeRecord> = counted
        .iter()
        .copied()
        .filter(|r| matches!(r.outcome, Outcome::Gate(_)))
        .collect();
    let count =
        |f: &dyn Fn(&Outcome) -> bool| counted.iter().filter(|r| f(&r.outcome)).count() as u64;
    let successes = count(&|o| *o == Outcome::Gate(RunEpisodeResult::SUCCESS));
    let human_segments: u64 = ran.iter().map(|r| u64::from(r.result.human_segments)).sum();
    let human_steps: u64 = ran.iter().map(|r| r.result.human_steps).sum();
    let episode_steps: u64 = ran.iter().map(|r| r.result.episode_steps).sum();
    let human_duration_s: f64 = ran.iter().map(|r| r.result.human_duration_s).sum();
    let production = |r: &EpisodeRecord| {
        (r.wall_s - r.result.human_duration_s - r.result.waiting_duration_s).max(0.0)
    };
    let with_human: Vec<&&EpisodeRecord> =
        ran.iter().filter(|r| r.result.human_segments > 0).collect();
    let ratio = ratio_or_zero;
    let per_min = if wall_s > 0.0 {
        successes as f64 / (wall_s / 60.0)
    } else {
        0.0
    };
    Summary {
        episodes: counted.len() as u64,
        successes,
        tamp_failures: count(&|o| *o == Outcome::Gate(RunEpisodeResult::TAMP_FAILURE)),
        human_failures: count(&Outcome::is_human_failure),
        system_failures: count(&Outcome::is_system_failure),
        valid_episodes: count(&Outcome::is_valid_rollout),
        policy_success_rate: ratio(successes, count(&Outcome::is_valid_rollout)),
        operator_busy_s,
        wall_s,
        operator_busy_fraction: if wall_s > 0.0 {
            (operator_busy_s / wall_s).clamp(0.0, 1.0)
        } else {
            0.0
        },
        demos_per_operator_min: per_min,
        mean_human_segment_steps: ratio(human_steps, human_segments),
        mean_episode_steps: ratio(episode_steps, ran.len() as u64),
        human_segments,
        human_duration_s,
        robot_production_s: ran.iter().map(|r| production(r)).sum(),
        human_segment_samples_s: with_human
            .iter()
            .map(|r| r.result.human_duration_s / f64::from(r.result.human_segments))
            .collect(),
        production_samples_s: with_human
            .iter()
            .map(|r| production(r) / f64::from(r.result.human_segments))
            .collect(),
    }
}

/// The final line: exactly the keys.
pub fn final_json(o: &Options, s: &Summary) -> Value {
    json!({
        "task": o.task,
        "mode": o.mode.name(),
        "robots": o.robots,
        "episodes": s.episodes,
        "successes": s.successes,
        "tamp_failures": s.tamp_failures,
        "human_failures": s.human_failures,
        "operator_busy_s": s.operator_busy_s,
        "wall_s": s.wall_s,
        "operator_busy_fraction": s.operator_busy_fraction,
        "demos_per_operator_min": s.demos_per_operator_min,
        "mean_human_segment_steps": s.mean_human_segment_steps,
        "mean_episode_steps": s.mean_episode_steps,
        "valid_episodes": s.valid_episodes,
        "policy_success_rate": s.policy_success_rate,
    })
}

fn mean_cv(samples: &[f64]) -> (f64, f64) {
    let n = samples.len() as f64;
    if samples.is_empty() {
        return (0.0, 0.0);
    }
    let mean = samples.iter().sum::<f64>() / n;
    if samples.len() < 2 || mean <= 0.0 {
        return (mean, 0.0);
    }
    let var = samples.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, var.sqrt() / mean)
}

fn dist(mean_s: f64, cv: f64) -> DurationDist {
    if cv > 1e-6 {
        DurationDist::LogNormal { mean_s, cv }
    } else {
        DurationDist::Fixed { s: mean_s }
    }
}

/// The model's view of the run: the paper's rule and the DES prediction for the measured
/// durations, beside the measurement.
#[derive(Debug, Clone, PartialEq)]
pub struct Prediction {
    /// `1/R_H`: operator time per human segment (busy / segments) (s).
    pub operator_s_per_segment: f64,
    /// `1/R_T`: robot production time per human segment (s).
    pub robot_s_per_segment: f64,
    /// The rule `1 + R_H/R_T` (X = 100: the scripted operator takes no breaks), unrounded.
    pub fleet_rule_exact: f64,
    /// The rule rounded up.
    pub fleet_rule_robots: u32,
    /// DES: operator busy fraction at this fleet size.
    pub des_busy_fraction: f64,
    /// DES: demos per operator-minute at this fleet size.
    pub des_demos_per_operator_min: f64,
}

/// The rule and the DES for a run; `None` when it had no human segment or no production time.
pub fn predict(o: &Options, s: &Summary) -> Option<Prediction> {
    if s.human_segments == 0 || s.robot_production_s <= 0.0 || s.operator_busy_s <= 0.0 {
        return None;
    }
    let segments = s.human_segments as f64;
    let operator_s = s.operator_busy_s / segments;
    let robot_s = s.robot_production_s / segments;
    let rule = min_fleet_size(1.0 / operator_s, 1.0 / robot_s, 100.0).ok()?;
    let (human_mean, human_cv) = mean_cv(&s.human_segment_samples_s);
    let (_, production_cv) = mean_cv(&s.production_samples_s);
    // Operator time beyond the segments themselves (taking over a robot) is the hand-off.
    let handoff_s = (operator_s - s.human_duration_s / segments).max(0.0);
    let cfg = SimConfig {
        robots: o.robots,
        tamp_segment: dist(robot_s, production_cv),
        human_segment: dist(human_mean.max(1e-3), human_cv),
        handoff: DurationDist::Fixed { s: handoff_s },
        reset: DurationDist::Fixed { s: 0.0 },
        human_segments_per_demo: 1,
        horizon_s: 36_000.0,
        seed: u64::from(o.seed),
        shift: None,
    };
    let r = simulate(&cfg).ok()?;
    // The DES counts one demo per human segment; scale to the run's successes per segment.
    let demos_per_segment = s.successes as f64 / segments;
    Some(Prediction {
        operator_s_per_segment: operator_s,
        robot_s_per_segment: robot_s,
        fleet_rule_exact: rule.exact,
        fleet_rule_robots: rule.robots,
        des_busy_fraction: r.busy_fraction,
        des_demos_per_operator_min: r.demos_per_operator_min * demos_per_segment,
    })
}

fn ratio_or_zero(a: u64, b: u64) -> f64 {
    if b == 0 {
        0.0
    } else {
        a as f64 / b as f64
    }
}

/// The readable summary.
pub fn readable(o: &Options, s: &Summary, p: Option<&Prediction>, notes: &[String]) -> String {
    let mut t = String::new();
    let mode = match o.mode {
        Mode::Hitl => "HITL-TAMP (goal mode HUMAN)",
        Mode::Conventional => "conventional teleoperation (goal mode FULL_TELEOP)",
        Mode::Policy => "policy (goal mode POLICY)",
        Mode::FullPolicy => "ungated policy (goal mode FULL_POLICY)",
    };
    t.push_str(&format!(
        "== {} · {mode} · {} robot(s) · {} operator · time scale {} · objects/{} · noise level {} ==\n",
        o.task,
        o.robots,
        o.operator,
        o.time_scale,
        o.observation.name(),
        o.noise_level
    ));
    t.push_str(&format!(
        "episodes {}: {} succeeded, {} TAMP failures, {} human/policy failures, {} lost to the system\n",
        s.episodes, s.successes, s.tamp_failures, s.human_failures, s.system_failures
    ));
    if o.mode.uses_policy() {
        t.push_str(&format!(
            "policy success rate {:.1}% ({} of {} episodes without a TAMP failure; raw {:.1}%)\n",
            100.0 * s.policy_success_rate,
            s.successes,
            s.valid_episodes,
            100.0 * ratio_or_zero(s.successes, s.episodes)
        ));
    }
    t.push_str(&format!(
        "wall {:.1} s; operator busy {:.1} s ({:.1}%); {:.2} demos per operator-minute\n",
        s.wall_s,
        s.operator_busy_s,
        100.0 * s.operator_busy_fraction,
        s.demos_per_operator_min
    ));
    t.push_str(&format!(
        "mean steps: {:.1} per human segment, {:.1} per episode\n",
        s.mean_human_segment_steps, s.mean_episode_steps
    ));
    match p {
        Some(_) if matches!(o.mode, Mode::Conventional | Mode::FullPolicy) => t.push_str(
            "model: conventional teleoperation has no TAMP segments to overlap; the fleet-size rule and the DES do not apply\n",
        ),
        Some(p) => {
            t.push_str(&format!(
                "model: 1/R_H = {:.2} s operator time per human segment, 1/R_T = {:.2} s robot time per segment\n",
                p.operator_s_per_segment, p.robot_s_per_segment
            ));
            t.push_str(&format!(
                "  fleet-size rule N >= 1 + R_H/R_T = {:.2} -> {} robot(s) (X = 100%); this run: {}\n",
                p.fleet_rule_exact, p.fleet_rule_robots, o.robots
            ));
            t.push_str(&format!(
                "  fleet_sim DES for {} robot(s): busy {:.1}% (measured {:.1}%), {:.2} demos/operator-min (measured {:.2})\n",
                o.robots,
                100.0 * p.des_busy_fraction,
                100.0 * s.operator_busy_fraction,
                p.des_demos_per_operator_min,
                s.demos_per_operator_min
            ));
        }
        None => t.push_str("model: no human segments with operator time measured; no fleet-size rule or DES prediction\n"),
    }
    for n in notes {
        t.push_str(&format!("note: {n}\n"));
    }
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(robot: u32, outcome: Outcome, human_s: f64, wall_s: f64) -> EpisodeRecord {
        EpisodeRecord {
            robot,
            index: 0,
            seed: 0,
            outcome,
            result: RunEpisodeResult {
                tamp_segments: 1,
                human_segments: 1,
                tamp_duration_s: wall_s - human_s - 1.0,
                human_duration_s: human_s,
                waiting_duration_s: 1.0,
                episode_steps: 400,
                human_steps: 80,
                ..Default::default()
            },
            wall_s,
        }
    }

    /// Issue 15: a recorded episode whose bag is missing or incomplete is a loss to the
    /// system, not a success, and episodes.jsonl says why.
    #[test]
    fn a_failed_recording_is_a_system_failure_not_a_success() {
        let failed = Outcome::RecordingFailed("SUCCESS, but bag b: no metadata.yaml".into());
        assert!(failed.is_system_failure() && !failed.is_human_failure());
        assert_eq!(failed.name(), "RECORDING_FAILED");
        let rec = record(0, failed, 4.0, 20.0);
        assert_eq!(
            rec.to_json()["message"],
            "SUCCESS, but bag b: no metadata.yaml"
        );
        let s = summarize(&[rec], 1.0, 10.0);
        assert_eq!((s.successes, s.system_failures), (0, 1));
    }

    #[test]
    fn counts_rates_and_the_final_line() {
        let ok = Outcome::Gate(RunEpisodeResult::SUCCESS);
        let records = vec![
            record(0, ok.clone(), 4.0, 20.0),
            record(1, ok.clone(), 4.0, 20.0),
            record(0, Outcome::Gate(RunEpisodeResult::TAMP_FAILURE), 0.0, 5.0),
            record(1, Outcome::Gate(RunEpisodeResult::HUMAN_TIMEOUT), 4.0, 20.0),
            record(2, Outcome::Abandoned("gate gone".into()), 0.0, 1.0),
            record(2, Outcome::Interrupted, 0.0, 1.0),
        ];
        let s = summarize(&records, 12.0, 60.0);
        assert_eq!(s.episodes, 5);
        assert_eq!(s.successes, 2);
        assert_eq!(s.tamp_failures, 1);
        assert_eq!(s.human_failures, 1);
        assert_eq!(s.system_failures, 1);
        // Success and the human's timeout are rollouts; the TAMP failure and the loss are not.
        assert_eq!(s.valid_episodes, 3);
        assert!((s.policy_success_rate - 2.0 / 3.0).abs() < 1e-12);
        assert!((s.operator_busy_fraction - 0.2).abs() < 1e-12);
        assert!((s.demos_per_operator_min - 2.0).abs() < 1e-12);
        assert!((s.mean_human_segment_steps - 80.0).abs() < 1e-12);
        assert!((s.mean_episode_steps - 400.0).abs() < 1e-12);
        let o = Options {
            robots: 3,
            ..Options::default()
        };
        let line = final_json(&o, &s);
        let keys: Vec<&str> = line
            .as_object()
            .unwrap()
            .keys()
            .map(String::as_str)
            .collect();
        let mut expected = vec![
            "task",
            "mode",
            "robots",
            "episodes",
            "successes",
            "tamp_failures",
            "human_failures",
            "operator_busy_s",
            "wall_s",
            "operator_busy_fraction",
            "demos_per_operator_min",
            "mean_human_segment_steps",
            "mean_episode_steps",
            "valid_episodes",
            "policy_success_rate",
        ];
        expected.sort_unstable();
        let mut keys = keys;
        keys.sort_unstable();
        assert_eq!(keys, expected);
        assert_eq!(line["mode"], "hitl");
    }

    #[test]
    fn prediction_follows_the_rule_for_fixed_durations() {
        // Every episode: 16 s of robot production, 4 s human: the rule gives 1 + 16/4 = 5.
        let ok = Outcome::Gate(RunEpisodeResult::SUCCESS);
        let records: Vec<_> = (0..4)
            .map(|i| {
                let mut r = record(i, ok.clone(), 4.0, 20.0);
                r.result.waiting_duration_s = 0.0;
                r
            })
            .collect();
        let s = summarize(&records, 16.0, 80.0);
        let o = Options {
            robots: 2,
            ..Options::default()
        };
        let p = predict(&o, &s).unwrap();
        assert!((p.fleet_rule_exact - 5.0).abs() < 1e-9, "{p:?}");
        assert_eq!(p.fleet_rule_robots, 5);
        // Two robots cycling 20 s keep a 4 s operator busy 2 · 4 / 20 = 40% of the time.
        assert!((p.des_busy_fraction - 0.4).abs() < 0.01, "{p:?}");
        assert!((p.des_demos_per_operator_min - 6.0).abs() < 0.1, "{p:?}");
        let text = readable(&o, &s, Some(&p), &["a note".into()]);
        assert!(text.contains("fleet-size rule") && text.contains("note: a note"));
        // No human segments: no prediction.
        assert!(predict(&o, &summarize(&[], 0.0, 10.0)).is_none());
    }
}
