//! The harness's command line.

use std::path::PathBuf;

use thiserror::Error;

/// What the operator does the human part with.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// HITL-TAMP data collection: TAMP does all but the human actions (goal mode HUMAN).
    Hitl,
    /// The conventional baseline: the operator does the whole task (goal mode FULL_TELEOP).
    Conventional,
    /// A learned policy does the human actions (goal mode POLICY).
    Policy,
    /// The ungated baseline: a learned policy does the whole task (goal mode FULL_POLICY).
    FullPolicy,
}

impl Mode {
    /// The name on the command line and in the JSON.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Hitl => "hitl",
            Mode::Conventional => "conventional",
            Mode::Policy => "policy",
            Mode::FullPolicy => "full_policy",
        }
    }

    /// Whether a learned policy acts (a `policy_runner` per robot, no operator).
    pub fn uses_policy(self) -> bool {
        matches!(self, Mode::Policy | Mode::FullPolicy)
    }
}

/// Where the gates' planner state comes from (the gate's `observation_source`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Observation {
    /// `objects/ground_truth` from the simulator (with the reset's pose noise).
    GroundTruth,
    /// `objects/estimated` from one `perception` node per robot (the simulator's front camera).
    Estimated,
}

impl Observation {
    /// The name on the command line, in the JSON and as the gate's parameter value.
    pub fn name(self) -> &'static str {
        match self {
            Observation::GroundTruth => "ground_truth",
            Observation::Estimated => "estimated",
        }
    }
}

/// Where the node executables are.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Binaries {
    /// All in one directory (a cargo target profile directory).
    Dir(PathBuf),
    /// A colcon install prefix: `<prefix>/<package>/lib/<package>/<executable>`.
    Install(PathBuf),
}

/// Every option.
#[derive(Debug, Clone, PartialEq)]
pub struct Options {
    /// Task id (`square`, ...).
    pub task: String,
    /// Fleet size.
    pub robots: u32,
    /// Episodes per robot.
    pub episodes: u32,
    /// The mode of every goal.
    pub mode: Mode,
    /// The operator: `scripted` (the scripted operator) or `app` (the phone page, a person).
    pub operator: String,
    /// Base seed: robot `i` episode `k` runs seed `seed + 10000 i + k`.
    pub seed: u32,
    /// Output directory (logs, episodes.jsonl, summary.json, bags).
    pub out: Option<PathBuf>,
    /// Simulated seconds per wall-clock second of every simulator.
    pub time_scale: f64,
    /// Time limit of every episode (s).
    pub time_limit_s: f64,
    /// Where the executables are; `None`: beside the harness's own executable.
    pub binaries: Option<Binaries>,
    /// Start the nodes and supervise them until Ctrl-C, sending no goals.
    pub up: bool,
    /// Only these roles (for `--up` and tests); empty: all.
    pub only: Vec<String>,
    /// Restart a node that exits while the run goes on (as launch's `respawn`).
    pub respawn: bool,
    /// Wait this long before restarting (as launch's `respawn_delay`) (s).
    pub respawn_delay_s: f64,
    /// Ask the gates to record, and start the recorders (when `bags` has a `recorder`).
    pub record: bool,
    /// Longest wait for every node to come up (s).
    pub startup_timeout_s: f64,
    /// Extra `--ros-args` items for one role, `ROLE:ARG` (e.g. `teleop_gate:-p`), in order.
    pub node_args: Vec<(String, String)>,
    /// The gates' observation source; `Estimated` also starts a `perception` node per robot.
    pub observation: Observation,
    /// Reset pose-noise level of `objects/ground_truth` (0 none, 1 L1 5 mm / 5°, 2 L2).
    pub noise_level: u8,
    /// `--mode policy`: the policy checkpoint (`.safetensors`) every robot's `policy_runner`
    /// loads.
    pub policy: Option<PathBuf>,
    /// Run until this many episodes ended without a TAMP failure (the paper's evaluation:
    /// rollouts repeated until N had no TAMP failure); `--episodes` is then ignored and each
    /// robot runs at most `2 N` episodes.
    pub until_valid: Option<u32>,
    /// Run across hosts: a network namespace for the workstation (planner, queue, operator,
    /// recorders, the harness itself) and one per robot (its simulator, gate, perception,
    /// policy runner), on a bridge (issue 18; `hosts.rs`).
    pub hosts: bool,
    /// With `hosts`: a `tc netem` discipline on each robot's link, both ways (e.g.
    /// `delay 20ms 10ms loss 2%`).
    pub netem: Option<String>,
    /// The soak: keep every robot cycling episodes for this many minutes (`--episodes` is then
    /// ignored) and report each process's memory and CPU at the start and the end.
    pub minutes: Option<f64>,
}

impl Default for Options {
    fn default() -> Self {
        Self {
            task: "square".to_owned(),
            robots: 1,
            episodes: 1,
            mode: Mode::Hitl,
            operator: "scripted".to_owned(),
            seed: 0,
            out: None,
            time_scale: 1.0,
            time_limit_s: 600.0,
            binaries: None,
            up: false,
            only: Vec::new(),
            respawn: false,
            respawn_delay_s: 0.0,
            record: false,
            startup_timeout_s: 60.0,
            node_args: Vec::new(),
            observation: Observation::GroundTruth,
            noise_level: 0,
            policy: None,
            until_valid: None,
            hosts: false,
            netem: None,
            minutes: None,
        }
    }
}

/// The roles the harness starts, in start order.
pub const ROLES: [&str; 9] = [
    "tamp_planner",
    "fleet_queue",
    "sim_robot",
    "perception",
    "teleop_gate",
    "recorder",
    "policy_runner",
    "scripted_operator",
    "operator_app",
];

/// A bad command line.
#[derive(Debug, Error, PartialEq)]
pub enum OptionsError {
    /// An option that does not exist.
    #[error("unknown option `{0}` (see --help)")]
    Unknown(String),
    /// An option without its value.
    #[error("{0} needs a value")]
    MissingValue(String),
    /// A value that does not parse or is out of range.
    #[error("{option} {value}: {why}")]
    BadValue {
        /// The option.
        option: String,
        /// The value given.
        value: String,
        /// What is wrong.
        why: String,
    },
}

/// What the command line asks for.
#[derive(Debug, PartialEq)]
pub enum Command {
    /// Print the usage.
    Help,
    /// Run (boxed: the options are much larger than `Help`).
    Run(Box<Options>),
}

/// The usage text.
pub const USAGE: &str = "\
harness — the launch-less HITL-TAMP run: planner, N sim robots with their gates, the fleet
queue, the scripted operator (and recorders), then E run_episode goals per robot.

usage: tests/harness [options]            (runs inside scripts/netns-run; builds nothing)

  --task NAME          task id (default square)
  --robots N           fleet size, 1..=64 (default 1)
  --episodes E         episodes per robot, 0..=100000 (default 1)
  --mode M             hitl | conventional | policy | full_policy (default hitl);
                       policy and full_policy start a policy_runner per robot (need
                       --policy) and no operator; full_policy: the policy does the whole
                       task without TAMP (the ungated baseline, goal mode FULL_POLICY)
  --policy CKPT        the checkpoint (.safetensors, from `policy_runner train`) of
                       --mode policy
  --until-valid N      run until N episodes ended without a TAMP failure (the paper's
                       rollout count; --episodes ignored, at most 2 N per robot)
  --operator KIND      scripted (default: the scripted operator) | app: a person, on the
                       phone page of operator_app; the harness prints its URL and QR
                       code (reach it from the LAN: tests/harness --lan)
  --seed S             base seed: robot i, episode k runs seed S + 10000 i + k; the
                       simulator of robot i starts with seed S + i (default 0)
  --out DIR            logs, episodes.jsonl, summary.json, bags (default
                       harness_out/<task>-<mode>-<N>r-<unix time>)
  --time-scale X       simulated seconds per wall second, > 0 (default 1)
  --time-limit-s T     time limit of each episode, > 0 (default 600)
  --observation SRC    ground_truth | estimated: the gates' observation_source; estimated
                       also starts a perception node per robot on the simulator's front
                       camera (default ground_truth)
  --noise-level L      reset pose noise of objects/ground_truth: 0 none, 1 L1 (5 mm / 5 deg),
                       2 L2 (10 mm / 10 deg); the gates' and simulators' noise_level (default 0)
  --record             gates record and recorders run (needs the bags recorder)
  --minutes M          the soak: keep every robot cycling episodes for M minutes (--episodes
                       ignored); summary.json and stderr report each process's RSS at the
                       start and the end (growth per hour) and its CPU share
  --hosts              run across hosts: one network namespace for the workstation (planner,
                       queue, operator, recorders, this harness) and one per robot
                       (simulator, gate, perception, policy runner), veth pairs on a bridge,
                       inside the private namespace; needs root (issue 18)
  --netem SPEC         with --hosts: `tc qdisc ... netem SPEC` on every robot's link, both
                       ways (e.g. --netem 'delay 20ms 10ms loss 2%')
  --respawn            restart a node that exits during the run (as launch's respawn)
  --respawn-delay-s T  wait T s before restarting it (default 0)
  --startup-timeout-s T  longest wait for the nodes to come up (default 60)
  --node-arg ROLE:ARG  append ARG to ROLE's --ros-args (repeat; e.g.
                       --node-arg teleop_gate:-p --node-arg teleop_gate:human_timeout_s:=60)
  --up                 start and supervise the nodes until Ctrl-C; send no goals
  --only R1,R2         start only these roles (tamp_planner, fleet_queue, sim_robot,
                       perception, teleop_gate, recorder, scripted_operator,
                       operator_app; perception
                       runs only with --observation estimated)
  --bin-dir DIR        the executables' directory (default: the harness's own, i.e.
                       ${CARGO_TARGET_DIR:-target}/<profile>)
  --install PREFIX     take the executables from a colcon install prefix instead
  --release            (tests/harness only) use target/release instead of target/debug
  -h, --help           this text

The last stdout line is one JSON object: task, mode, robots, episodes, successes,
tamp_failures, human_failures, operator_busy_s, wall_s, operator_busy_fraction,
demos_per_operator_min, mean_human_segment_steps, mean_episode_steps, valid_episodes
(episodes without a TAMP failure or a loss to the system), policy_success_rate (successes /
valid_episodes: the paper's policy metric).
Exit status: 0 every episode ran (any outcome), 1 a node failed or episodes were lost,
2 bad options or missing executables, 130 interrupted (Ctrl-C / SIGTERM).
";

fn parse_num<T: std::str::FromStr>(option: &str, value: &str) -> Result<T, OptionsError>
where
    T::Err: std::fmt::Display,
{
    value.parse::<T>().map_err(|e| OptionsError::BadValue {
        option: option.to_owned(),
        value: value.to_owned(),
        why: e.to_string(),
    })
}

fn bad(option: &str, value: &str, why: &str) -> OptionsError {
    OptionsError::BadValue {
        option: option.to_owned(),
        value: value.to_owned(),
        why: why.to_owned(),
    }
}

/// Parses the arguments after the program name.
pub fn parse<I, S>(args: I) -> Result<Command, OptionsError>
where
    I: IntoIterator<Item = S>,
    S: Into<String>,
{
    let mut o = Options::default();
    let mut args = args.into_iter().map(Into::into);
    while let Some(arg) = args.next() {
        // `--opt=value` as well as `--opt value`.
        let (name, inline) = match arg.split_once('=') {
            Some((n, v)) if n.starts_with("--") => (n.to_owned(), Some(v.to_owned())),
            _ => (arg.clone(), None),
        };
        let mut value = |name: &str| -> Result<String, OptionsError> {
            match inline.clone() {
                Some(v) => Ok(v),
                None => args
                    .next()
                    .ok_or_else(|| OptionsError::MissingValue(name.to_owned())),
            }
        };
        match name.as_str() {
            "-h" | "--help" => return Ok(Command::Help),
            "--task" => {
                let v = value(&name)?;
                if v.is_empty() || !v.chars().all(|c| c.is_ascii_alphanumeric() || c == '_') {
                    return Err(bad(&name, &v, "a task id is letters, digits and _"));
                }
                o.task = v;
            }
            "--robots" => {
                let v = value(&name)?;
                o.robots = parse_num(&name, &v)?;
                if !(1..=64).contains(&o.robots) {
                    return Err(bad(&name, &v, "must be in 1..=64"));
                }
            }
            "--episodes" => {
                let v = value(&name)?;
                o.episodes = parse_num(&name, &v)?;
                if o.episodes > 100_000 {
                    return Err(bad(&name, &v, "must be in 0..=100000"));
                }
            }
            "--mode" => {
                let v = value(&name)?;
                o.mode = match v.as_str() {
                    "hitl" => Mode::Hitl,
                    "conventional" => Mode::Conventional,
                    "policy" => Mode::Policy,
                    "full_policy" => Mode::FullPolicy,
                    _ => {
                        return Err(bad(
                            &name,
                            &v,
                            "one of hitl, conventional, policy, full_policy",
                        ))
                    }
                };
            }
            "--operator" => {
                let v = value(&name)?;
                if v != "scripted" && v != "app" {
                    return Err(bad(&name, &v, "one of scripted, app"));
                }
                o.operator = v;
            }
            "--seed" => {
                let v = value(&name)?;
                o.seed = parse_num(&name, &v)?;
            }
            "--out" => o.out = Some(PathBuf::from(value(&name)?)),
            "--time-scale" => {
                let v = value(&name)?;
                o.time_scale = parse_num(&name, &v)?;
                if !(o.time_scale.is_finite() && o.time_scale > 0.0 && o.time_scale <= 1000.0) {
                    return Err(bad(&name, &v, "must be in (0, 1000]"));
                }
            }
            "--time-limit-s" => {
                let v = value(&name)?;
                o.time_limit_s = parse_num(&name, &v)?;
                if !(o.time_limit_s.is_finite() && o.time_limit_s > 0.0) {
                    return Err(bad(&name, &v, "must be > 0"));
                }
            }
            "--startup-timeout-s" => {
                let v = value(&name)?;
                o.startup_timeout_s = parse_num(&name, &v)?;
                if !(o.startup_timeout_s.is_finite() && o.startup_timeout_s > 0.0) {
                    return Err(bad(&name, &v, "must be > 0"));
                }
            }
            "--respawn-delay-s" => {
                let v = value(&name)?;
                o.respawn_delay_s = parse_num(&name, &v)?;
                if !(o.respawn_delay_s.is_finite() && (0.0..=3600.0).contains(&o.respawn_delay_s)) {
                    return Err(bad(&name, &v, "must be in [0, 3600]"));
                }
            }
            "--observation" => {
                let v = value(&name)?;
                o.observation = match v.as_str() {
                    "ground_truth" => Observation::GroundTruth,
                    "estimated" => Observation::Estimated,
                    _ => return Err(bad(&name, &v, "one of ground_truth, estimated")),
                };
            }
            "--noise-level" => {
                let v = value(&name)?;
                o.noise_level = parse_num(&name, &v)?;
                if o.noise_level > 2 {
                    return Err(bad(&name, &v, "must be 0, 1 or 2"));
                }
            }
            "--policy" => o.policy = Some(PathBuf::from(value(&name)?)),
            "--until-valid" => {
                let v = value(&name)?;
                let n: u32 = parse_num(&name, &v)?;
                if !(1..=100_000).contains(&n) {
                    return Err(bad(&name, &v, "must be in 1..=100000"));
                }
                o.until_valid = Some(n);
            }
            "--record" => o.record = true,
            "--hosts" => o.hosts = true,
            "--minutes" => {
                let v = value(&name)?;
                let m: f64 = parse_num(&name, &v)?;
                if !(m.is_finite() && m > 0.0 && m <= 10080.0) {
                    return Err(bad(&name, &v, "minutes in (0, 10080]"));
                }
                o.minutes = Some(m);
            }
            "--netem" => {
                let v = value(&name)?;
                let ok = !v.trim().is_empty()
                    && v.chars()
                        .all(|c| c.is_ascii_alphanumeric() || " .%_-".contains(c));
                if !ok {
                    return Err(bad(
                        &name,
                        &v,
                        "a netem discipline, e.g. 'delay 20ms 10ms loss 2%' (letters, digits, spaces, . % _ -)",
                    ));
                }
                o.netem = Some(v);
            }
            "--respawn" => o.respawn = true,
            "--up" => o.up = true,
            "--only" => {
                let v = value(&name)?;
                for role in v.split(',').filter(|r| !r.is_empty()) {
                    if !ROLES.contains(&role) {
                        return Err(bad(
                            &name,
                            &v,
                            &format!("unknown role `{role}`; roles: {}", ROLES.join(", ")),
                        ));
                    }
                    o.only.push(role.to_owned());
                }
            }
            "--node-arg" => {
                let v = value(&name)?;
                let Some((role, arg)) = v.split_once(':') else {
                    return Err(bad(&name, &v, "ROLE:ARG"));
                };
                if !ROLES.contains(&role) {
                    return Err(bad(
                        &name,
                        &v,
                        &format!("unknown role `{role}`; roles: {}", ROLES.join(", ")),
                    ));
                }
                o.node_args.push((role.to_owned(), arg.to_owned()));
            }
            "--bin-dir" => o.binaries = Some(Binaries::Dir(PathBuf::from(value(&name)?))),
            "--install" => o.binaries = Some(Binaries::Install(PathBuf::from(value(&name)?))),
            // Read by the tests/harness script (which picks the harness binary); nothing here.
            "--release" => {}
            _ => return Err(OptionsError::Unknown(arg)),
        }
    }
    if o.netem.is_some() && !o.hosts {
        return Err(bad(
            "--netem",
            o.netem.as_deref().unwrap_or_default(),
            "only with --hosts",
        ));
    }
    match (&o.policy, o.mode) {
        (None, m) if m.uses_policy() && !o.up => {
            return Err(OptionsError::MissingValue(format!(
                "--mode {} needs --policy CKPT: --policy",
                m.name()
            )))
        }
        (Some(p), m) if !m.uses_policy() => {
            return Err(bad(
                "--policy",
                &p.display().to_string(),
                "only with --mode policy or full_policy",
            ))
        }
        _ => {}
    }
    Ok(Command::Run(Box::new(o)))
}

impl Options {
    /// Whether the harness starts `role` (`perception` only with `--observation estimated`).
    pub fn starts(&self, role: &str) -> bool {
        if role == "perception" && self.observation != Observation::Estimated {
            return false;
        }
        // A policy does the human actions: no operator; only then a policy runner.
        match role {
            "policy_runner" if !self.mode.uses_policy() => return false,
            "scripted_operator" if self.mode.uses_policy() || self.operator == "app" => {
                return false
            }
            "operator_app" if self.mode.uses_policy() || self.operator != "app" => return false,
            _ => {}
        }
        self.only.is_empty() || self.only.iter().any(|r| r == role)
    }

    /// Extra `--ros-args` items for `role`.
    pub fn extra_args(&self, role: &str) -> Vec<String> {
        self.node_args
            .iter()
            .filter(|(r, _)| r == role)
            .map(|(_, a)| a.clone())
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(args: &[&str]) -> Options {
        match parse(args.iter().copied()).unwrap() {
            Command::Run(o) => *o,
            Command::Help => panic!("not help"),
        }
    }

    #[test]
    fn defaults_and_every_option() {
        assert_eq!(run(&[]), Options::default());
        let o = run(&[
            "--task",
            "square",
            "--robots=6",
            "--episodes",
            "3",
            "--mode",
            "conventional",
            "--operator",
            "scripted",
            "--seed",
            "7",
            "--out",
            "/tmp/x",
            "--time-scale",
            "2.5",
            "--time-limit-s",
            "90",
            "--record",
            "--respawn",
            "--respawn-delay-s",
            "2.5",
            "--only",
            "sim_robot,fleet_queue",
            "--node-arg",
            "teleop_gate:-p",
            "--node-arg",
            "teleop_gate:human_timeout_s:=60",
            "--install",
            "install",
            "--observation",
            "estimated",
            "--noise-level=1",
            "--release",
        ]);
        assert_eq!(o.observation, Observation::Estimated);
        assert_eq!(o.noise_level, 1);
        assert_eq!(o.robots, 6);
        assert_eq!(o.episodes, 3);
        assert_eq!(o.mode, Mode::Conventional);
        assert_eq!(o.seed, 7);
        assert_eq!(o.time_scale, 2.5);
        assert_eq!(o.time_limit_s, 90.0);
        assert!(o.record && o.respawn && !o.up);
        assert_eq!(o.respawn_delay_s, 2.5);
        assert!(o.starts("sim_robot") && !o.starts("teleop_gate"));
        assert_eq!(
            o.extra_args("teleop_gate"),
            vec!["-p".to_owned(), "human_timeout_s:=60".to_owned()]
        );
        assert_eq!(
            o.binaries,
            Some(Binaries::Install(PathBuf::from("install")))
        );
        assert_eq!(parse(["--help"]).unwrap(), Command::Help);
    }

    #[test]
    fn bad_values_are_refused_with_the_reason() {
        let err = |args: &[&str]| parse(args.iter().copied()).unwrap_err().to_string();
        assert!(err(&["--robots", "0"]).contains("1..=64"));
        assert!(err(&["--robots", "two"]).contains("invalid digit"));
        assert!(err(&["--mode", "auto"]).contains("hitl, conventional, policy, full_policy"));
        assert!(err(&["--mode", "full_policy"]).contains("--policy"));
        assert!(err(&["--mode", "policy"]).contains("--policy"));
        assert!(err(&["--policy", "a.safetensors"]).contains("only with --mode policy"));
        assert!(
            err(&["--mode", "policy", "--policy", "a", "--until-valid", "0"])
                .contains("1..=100000")
        );
        let p = run(&[
            "--mode",
            "policy",
            "--policy",
            "a.safetensors",
            "--until-valid",
            "50",
        ]);
        assert_eq!(p.until_valid, Some(50));
        assert!(p.starts("policy_runner") && !p.starts("scripted_operator"));
        let h = run(&[]);
        assert!(!h.starts("policy_runner") && h.starts("scripted_operator"));
        assert!(err(&["--operator", "phone"]).contains("one of scripted, app"));
        let a = run(&["--operator", "app"]);
        assert!(a.starts("operator_app") && !a.starts("scripted_operator"));
        assert!(!h.starts("operator_app"));
        assert!(err(&["--time-scale", "0"]).contains("(0, 1000]"));
        assert!(err(&["--time-scale", "NaN"]).contains("(0, 1000]"));
        assert!(err(&["--time-limit-s", "-1"]).contains("> 0"));
        assert!(err(&["--respawn-delay-s", "-1"]).contains("[0, 3600]"));
        assert!(err(&["--netem", "delay 20ms"]).contains("only with --hosts"));
        assert!(err(&["--minutes", "0"]).contains("(0, 10080]"));
        assert!(err(&["--hosts", "--netem", "delay 1ms; reboot"]).contains("--netem"));
        assert!(err(&["--task", "../x"]).contains("letters"));
        assert!(err(&["--only", "sim_robot,gate"]).contains("unknown role `gate`"));
        assert!(err(&["--node-arg", "nope"]).contains("ROLE:ARG"));
        assert!(err(&["--seed"]).contains("needs a value"));
        assert!(err(&["--frobnicate"]).contains("unknown option"));
        assert!(err(&["--observation", "lidar"]).contains("ground_truth, estimated"));
        assert!(err(&["--noise-level", "3"]).contains("0, 1 or 2"));
        assert!(err(&["--noise-level", "-1"]).contains("invalid digit"));
    }

    #[test]
    fn perception_starts_only_with_estimated_observations() {
        assert!(!run(&[]).starts("perception"));
        assert!(run(&["--observation", "estimated"]).starts("perception"));
        assert!(!run(&["--observation", "estimated", "--only", "sim_robot"]).starts("perception"));
        assert!(!run(&["--only", "perception"]).starts("perception"));
    }
}
