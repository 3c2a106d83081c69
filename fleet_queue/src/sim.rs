//! A seeded discrete-event simulation of `N` robots sharing one operator through a
//! [`FleetQueue`] (FIFO).
//!
//! Each robot loops: a TAMP segment (planning and execution up to the pre-contact pose), then it
//! enqueues and waits for the operator; once served, the operator spends a hand-off time plus a
//! human segment on it, then releases it. Every `human_segments_per_demo`-th human segment
//! completes a demonstration, after which the robot also spends a reset time before its next TAMP
//! segment. All durations are drawn from configurable [`DurationDist`]s with a seeded generator,
//! so a run is reproducible from its [`SimConfig`].
//!
//! The simulation predicts the operator's utilisation (busy fraction) and throughput (demos per
//! operator-minute) for a given fleet size; [`SimConfig::fleet_rule`] gives the paper's rule for
//! the same durations, for comparison.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use thiserror::Error;

use crate::fleet_size::{min_fleet_size, FleetSize, FleetSizeError};
use crate::queue::{EnqueueOutcome, FleetQueue, QueueError, ReleaseEffect, ReleaseOutcome};

/// Bad simulation input.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SimError {
    /// A duration distribution had bad parameters.
    #[error("{which} distribution is invalid: {problem}")]
    BadDistribution {
        /// Which duration (`tamp_segment`, `human_segment`, `reset`, `handoff`).
        which: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// The operator's shift was not `on_s > 0`, `off_s >= 0`, both finite.
    #[error("shift of {on_s} s on, {off_s} s off is invalid")]
    BadShift {
        /// Working time given (s).
        on_s: f64,
        /// Resting time given (s).
        off_s: f64,
    },
    /// The fleet size was zero.
    #[error("the fleet needs at least one robot")]
    NoRobots,
    /// `human_segments_per_demo` was zero.
    #[error("a demo needs at least one human segment")]
    NoHumanSegments,
    /// The horizon was not finite and positive.
    #[error("horizon {horizon_s} s must be finite and > 0")]
    BadHorizon {
        /// The horizon given.
        horizon_s: f64,
    },
    /// The human and TAMP durations have zero mean, so the fleet rule is undefined.
    #[error("fleet rule: {0}")]
    FleetRule(#[from] FleetSizeError),
    /// The queue rejected an event (a bug in the simulation if it ever happens).
    #[error("queue rejected a simulated event: {0}")]
    Queue(#[from] QueueError),
}

/// A distribution of durations (s). Samples are clamped at 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DurationDist {
    /// Always `s`.
    Fixed {
        /// The duration (s).
        s: f64,
    },
    /// Uniform on `[min_s, max_s]`.
    Uniform {
        /// Lower bound (s).
        min_s: f64,
        /// Upper bound (s).
        max_s: f64,
    },
    /// Exponential with the given mean.
    Exponential {
        /// Mean (s).
        mean_s: f64,
    },
    /// Log-normal with the given mean and coefficient of variation (std / mean).
    LogNormal {
        /// Mean (s).
        mean_s: f64,
        /// Coefficient of variation (> 0).
        cv: f64,
    },
}

impl DurationDist {
    /// The distribution's mean (s).
    pub fn mean_s(&self) -> f64 {
        match *self {
            DurationDist::Fixed { s } => s,
            DurationDist::Uniform { min_s, max_s } => 0.5 * (min_s + max_s),
            DurationDist::Exponential { mean_s } | DurationDist::LogNormal { mean_s, .. } => mean_s,
        }
    }

    fn validate(&self, which: &'static str) -> Result<(), SimError> {
        let bad = |problem: String| Err(SimError::BadDistribution { which, problem });
        let finite_nonneg = |v: f64| v.is_finite() && v >= 0.0;
        match *self {
            DurationDist::Fixed { s } if !finite_nonneg(s) => bad(format!("fixed {s} s")),
            DurationDist::Uniform { min_s, max_s }
                if !(finite_nonneg(min_s) && finite_nonneg(max_s) && min_s <= max_s) =>
            {
                bad(format!("uniform [{min_s}, {max_s}] s"))
            }
            DurationDist::Exponential { mean_s } if !(mean_s.is_finite() && mean_s > 0.0) => {
                bad(format!("exponential mean {mean_s} s"))
            }
            DurationDist::LogNormal { mean_s, cv }
                if !(mean_s.is_finite() && mean_s > 0.0 && cv.is_finite() && cv > 0.0) =>
            {
                bad(format!("log-normal mean {mean_s} s, cv {cv}"))
            }
            _ => Ok(()),
        }
    }

    /// Draws one duration (s).
    pub fn sample(&self, rng: &mut SplitMix64) -> f64 {
        let s = match *self {
            DurationDist::Fixed { s } => s,
            DurationDist::Uniform { min_s, max_s } => min_s + (max_s - min_s) * rng.next_f64(),
            DurationDist::Exponential { mean_s } => -mean_s * (1.0 - rng.next_f64()).ln(),
            DurationDist::LogNormal { mean_s, cv } => {
                let sigma2 = (1.0 + cv * cv).ln();
                let mu = mean_s.ln() - 0.5 * sigma2;
                (mu + sigma2.sqrt() * rng.next_standard_normal()).exp()
            }
        };
        s.max(0.0)
    }
}

/// SplitMix64: a small, fast, seedable generator (Steele, Lea and Flood 2014), enough for a
/// reproducible simulation (not for cryptography).
#[derive(Debug, Clone)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// A generator from a seed.
    pub fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// The next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform on `[0, 1)` with 53 random bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A standard normal sample (Box–Muller).
    pub fn next_standard_normal(&mut self) -> f64 {
        let u1 = 1.0 - self.next_f64(); // (0, 1]: keeps ln finite
        let u2 = self.next_f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
}

/// One simulation's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct SimConfig {
    /// Fleet size `N`.
    pub robots: u32,
    /// Duration of each TAMP segment (before each human segment).
    pub tamp_segment: DurationDist,
    /// Duration of each human segment (operator busy, robot controlled by the human).
    pub human_segment: DurationDist,
    /// Operator time to take over a robot before its human segment starts (busy, not productive).
    pub handoff: DurationDist,
    /// Robot time after a completed demo before the next TAMP segment (scene reset).
    pub reset: DurationDist,
    /// Human segments per demonstration (Square 1, Tool Hang 2, Coffee Preparation 4).
    pub human_segments_per_demo: u32,
    /// Simulated time (s).
    pub horizon_s: f64,
    /// Seed of the generator.
    pub seed: u64,
    /// Operator breaks: `None` for an operator who is always present.
    pub shift: Option<Shift>,
}

/// An operator who works `on_s`, then rests `off_s`, repeatedly from time 0 (duty cycle
/// `X = 100 · on / (on + off)`). A segment under way when a break starts is finished first.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shift {
    /// Working time per cycle (s).
    pub on_s: f64,
    /// Resting time per cycle (s).
    pub off_s: f64,
}

impl Shift {
    /// The duty cycle in percent.
    pub fn duty_percent(&self) -> f64 {
        100.0 * self.on_s / (self.on_s + self.off_s)
    }
}

impl SimConfig {
    /// A configuration with fixed TAMP and human segment durations, no hand-off or reset time, one
    /// human segment per demo.
    pub fn fixed(robots: u32, tamp_s: f64, human_s: f64, horizon_s: f64) -> Self {
        Self {
            robots,
            tamp_segment: DurationDist::Fixed { s: tamp_s },
            human_segment: DurationDist::Fixed { s: human_s },
            handoff: DurationDist::Fixed { s: 0.0 },
            reset: DurationDist::Fixed { s: 0.0 },
            human_segments_per_demo: 1,
            horizon_s,
            seed: 0,
            shift: None,
        }
    }

    /// Checks every parameter.
    pub fn validate(&self) -> Result<(), SimError> {
        if self.robots == 0 {
            return Err(SimError::NoRobots);
        }
        if self.human_segments_per_demo == 0 {
            return Err(SimError::NoHumanSegments);
        }
        if !(self.horizon_s.is_finite() && self.horizon_s > 0.0) {
            return Err(SimError::BadHorizon {
                horizon_s: self.horizon_s,
            });
        }
        self.tamp_segment.validate("tamp_segment")?;
        self.human_segment.validate("human_segment")?;
        self.handoff.validate("handoff")?;
        self.reset.validate("reset")?;
        if let Some(shift) = self.shift {
            let ok = shift.on_s.is_finite() && shift.off_s.is_finite() && shift.on_s > 0.0;
            if !ok || shift.off_s < 0.0 {
                return Err(SimError::BadShift {
                    on_s: shift.on_s,
                    off_s: shift.off_s,
                });
            }
        }
        Ok(())
    }

    /// Mean operator time per human segment (hand-off + segment), `1 / R_H` (s).
    pub fn mean_operator_s_per_segment(&self) -> f64 {
        self.handoff.mean_s() + self.human_segment.mean_s()
    }

    /// Mean robot time between two human segments (TAMP segment + its share of the reset),
    /// `1 / R_T` (s).
    pub fn mean_robot_s_per_segment(&self) -> f64 {
        self.tamp_segment.mean_s() + self.reset.mean_s() / f64::from(self.human_segments_per_demo)
    }

    /// The paper's rule for these durations and the shift's duty cycle (100% without a shift):
    /// `R_H = 1 / mean_operator_s_per_segment`, `R_T = 1 / mean_robot_s_per_segment`.
    pub fn fleet_rule(&self) -> Result<FleetSize, SimError> {
        Ok(min_fleet_size(
            1.0 / self.mean_operator_s_per_segment(),
            1.0 / self.mean_robot_s_per_segment(),
            self.shift.map_or(100.0, |s| s.duty_percent()),
        )?)
    }
}

/// What one simulation measured.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimResult {
    /// Fleet size `N`.
    pub robots: u32,
    /// Simulated time (s).
    pub horizon_s: f64,
    /// Operator busy fraction (hand-off and human segments) over the time the operator was
    /// present (the whole horizon without a shift).
    pub busy_fraction: f64,
    /// Time the operator was away on breaks and not finishing a segment (s).
    pub operator_away_s: f64,
    /// Operator busy time (s).
    pub operator_busy_s: f64,
    /// Demos completed within the horizon.
    pub demos_completed: u64,
    /// Human segments completed within the horizon.
    pub segments_completed: u64,
    /// Demos per minute of operator (shift) time: `demos / (horizon / 60)`.
    pub demos_per_operator_min: f64,
    /// Demos per robot-hour.
    pub demos_per_robot_hour: f64,
    /// Mean time a robot waited in the queue (s).
    pub mean_queue_wait_s: f64,
    /// 99th percentile of the queue wait (s).
    pub p99_queue_wait_s: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum EventKind {
    TampDone,
    HumanDone,
    OperatorAway,
    OperatorBack,
}

#[derive(Debug, Clone, Copy)]
struct Event {
    at_s: f64,
    seq: u64,
    robot: usize,
    kind: EventKind,
}

impl PartialEq for Event {
    fn eq(&self, other: &Self) -> bool {
        self.cmp(other) == Ordering::Equal
    }
}
impl Eq for Event {}
impl PartialOrd for Event {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Event {
    /// Reversed so that `BinaryHeap` pops the earliest event; ties go by scheduling order.
    fn cmp(&self, other: &Self) -> Ordering {
        other
            .at_s
            .total_cmp(&self.at_s)
            .then(other.seq.cmp(&self.seq))
    }
}

struct Sim<'a> {
    cfg: &'a SimConfig,
    rng: SplitMix64,
    queue: FleetQueue,
    events: BinaryHeap<Event>,
    next_seq: u64,
    names: Vec<String>,
    segments_done: Vec<u32>,
}

impl Sim<'_> {
    fn schedule(&mut self, at_s: f64, robot: usize, kind: EventKind) {
        self.events.push(Event {
            at_s,
            seq: self.next_seq,
            robot,
            kind,
        });
        self.next_seq += 1;
    }

    fn start_human(&mut self, robot: usize, now_s: f64) {
        let d =
            self.cfg.handoff.sample(&mut self.rng) + self.cfg.human_segment.sample(&mut self.rng);
        self.schedule(now_s + d, robot, EventKind::HumanDone);
    }

    fn index_of(&self, name: &str) -> usize {
        self.names
            .iter()
            .position(|n| n == name)
            .expect("simulated robot names are known")
    }

    fn handle(&mut self, ev: Event) -> Result<(), SimError> {
        let now_s = ev.at_s;
        match ev.kind {
            EventKind::TampDone => {
                let name = self.names[ev.robot].clone();
                if self.queue.enqueue(&name, "human segment", now_s)? == EnqueueOutcome::Activated {
                    self.start_human(ev.robot, now_s);
                }
            }
            EventKind::HumanDone => {
                self.segments_done[ev.robot] += 1;
                let demo_done =
                    self.segments_done[ev.robot].is_multiple_of(self.cfg.human_segments_per_demo);
                let outcome = if demo_done {
                    ReleaseOutcome::DemoCompleted
                } else {
                    ReleaseOutcome::SegmentCompleted
                };
                let name = self.names[ev.robot].clone();
                if let ReleaseEffect::Released { next: Some(next) } =
                    self.queue.release(&name, outcome, now_s)?
                {
                    let next = self.index_of(&next);
                    self.start_human(next, now_s);
                }
                let mut robot_s = self.cfg.tamp_segment.sample(&mut self.rng);
                if demo_done {
                    robot_s += self.cfg.reset.sample(&mut self.rng);
                }
                self.schedule(now_s + robot_s, ev.robot, EventKind::TampDone);
            }
            EventKind::OperatorAway => {
                self.queue.set_operator_present(false, now_s)?;
                if let Some(shift) = self.cfg.shift {
                    self.schedule(now_s + shift.off_s, 0, EventKind::OperatorBack);
                }
            }
            EventKind::OperatorBack => {
                if let Some(next) = self.queue.set_operator_present(true, now_s)? {
                    let next = self.index_of(&next);
                    self.start_human(next, now_s);
                }
                if let Some(shift) = self.cfg.shift {
                    self.schedule(now_s + shift.on_s, 0, EventKind::OperatorAway);
                }
            }
        }
        Ok(())
    }
}

/// Runs one simulation. All robots start their first TAMP segment at time 0.
pub fn simulate(cfg: &SimConfig) -> Result<SimResult, SimError> {
    cfg.validate()?;
    // Robots never go silent in the simulation; the timeout only has to be valid and unreachable.
    let queue = FleetQueue::new(0.0, 2.0 * cfg.horizon_s + 1.0)?;
    let n = cfg.robots as usize;
    let mut sim = Sim {
        cfg,
        rng: SplitMix64::new(cfg.seed),
        queue,
        events: BinaryHeap::new(),
        next_seq: 0,
        names: (0..n).map(|i| format!("robot_{i}")).collect(),
        segments_done: vec![0; n],
    };
    for robot in 0..n {
        let d = cfg.tamp_segment.sample(&mut sim.rng);
        sim.schedule(d, robot, EventKind::TampDone);
    }
    if let Some(shift) = cfg.shift.filter(|s| s.off_s > 0.0) {
        sim.schedule(shift.on_s, 0, EventKind::OperatorAway);
    }
    while let Some(ev) = sim.events.pop() {
        if ev.at_s > cfg.horizon_s {
            break;
        }
        sim.handle(ev)?;
    }
    sim.queue.advance(cfg.horizon_s)?;
    let m = sim.queue.metrics();
    Ok(SimResult {
        robots: cfg.robots,
        horizon_s: cfg.horizon_s,
        busy_fraction: m.busy_fraction,
        operator_away_s: m.operator_away_s,
        operator_busy_s: m.operator_busy_s,
        demos_completed: m.demos_completed,
        segments_completed: m.segments_completed,
        demos_per_operator_min: m.demos_completed as f64 / (cfg.horizon_s / 60.0),
        demos_per_robot_hour: m.demos_completed as f64
            / (f64::from(cfg.robots) * cfg.horizon_s / 3600.0),
        mean_queue_wait_s: m.queue_wait.mean_s,
        p99_queue_wait_s: m.queue_wait.p99_s,
    })
}

/// Runs [`simulate`] for every fleet size in `robots` (the rest of `base` unchanged, including the
/// seed).
pub fn sweep(
    base: &SimConfig,
    robots: impl IntoIterator<Item = u32>,
) -> Result<Vec<SimResult>, SimError> {
    robots
        .into_iter()
        .map(|n| {
            simulate(&SimConfig {
                robots: n,
                ..base.clone()
            })
        })
        .collect()
}

/// Closed-form utilisation of the exponential case (the finite-source "machine repairman" queue,
/// M/M/1//N): `N` robots with exponential TAMP time of mean `tamp_s` and one operator with
/// exponential service of mean `human_s`. Utilisation is `1 − P0` with
/// `P0 = 1 / Σ_{k=0..N} N!/(N−k)! · (human_s/tamp_s)^k`.
pub fn machine_repairman_utilisation(robots: u32, tamp_s: f64, human_s: f64) -> f64 {
    let rho = human_s / tamp_s;
    let mut term = 1.0;
    let mut sum = 1.0;
    for k in 1..=robots {
        term *= f64::from(robots - k + 1) * rho;
        sum += term;
    }
    1.0 - 1.0 / sum
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn one_robot_fixed_durations_is_h_over_h_plus_t() {
        // 100 whole cycles of T + H = 20 s.
        let cfg = SimConfig::fixed(1, 16.0, 4.0, 2000.0);
        let r = simulate(&cfg).unwrap();
        assert!(
            close(r.busy_fraction, 4.0 / 20.0, 1e-9),
            "{}",
            r.busy_fraction
        );
        assert_eq!(r.demos_completed, 100);
        assert!(close(r.demos_per_operator_min, 3.0, 1e-9));
        assert_eq!(r.mean_queue_wait_s, 0.0);
    }

    #[test]
    fn one_robot_random_durations_converges_to_mean_ratio() {
        let cfg = SimConfig {
            tamp_segment: DurationDist::Exponential { mean_s: 12.0 },
            human_segment: DurationDist::LogNormal {
                mean_s: 3.0,
                cv: 0.5,
            },
            seed: 7,
            ..SimConfig::fixed(1, 0.0, 0.0, 2.0e6)
        };
        let r = simulate(&cfg).unwrap();
        assert!(
            close(r.busy_fraction, 3.0 / 15.0, 0.005),
            "{}",
            r.busy_fraction
        );
    }

    #[test]
    fn fixed_durations_follow_min_of_n_h_over_cycle_and_one() {
        // T = 16, H = 4: the rule says N ≥ 5. Utilisation N·H/(T+H) below, ~1 at and above.
        let rule = SimConfig::fixed(1, 16.0, 4.0, 1.0).fleet_rule().unwrap();
        assert_eq!(rule.robots, 5);
        for r in sweep(&SimConfig::fixed(1, 16.0, 4.0, 20_000.0), 1..=8).unwrap() {
            let n = f64::from(r.robots);
            // The operator idles through the first TAMP segment (16 s of 20 000 s).
            let expected =
                (n * 4.0 / 20.0).min(1.0) - if r.robots >= 5 { 16.0 / 20_000.0 } else { 0.0 };
            assert!(
                close(r.busy_fraction, expected, 2e-3),
                "N={} {} vs {}",
                r.robots,
                r.busy_fraction,
                expected
            );
            let expected_rate = 60.0 * (n / 20.0).min(1.0 / 4.0);
            assert!(close(
                r.demos_per_operator_min,
                expected_rate,
                0.02 * expected_rate
            ));
        }
    }

    #[test]
    fn exponential_case_matches_machine_repairman() {
        for n in [1, 2, 4, 6] {
            let cfg = SimConfig {
                tamp_segment: DurationDist::Exponential { mean_s: 10.0 },
                human_segment: DurationDist::Exponential { mean_s: 2.5 },
                seed: 11 + u64::from(n),
                ..SimConfig::fixed(n, 0.0, 0.0, 1.0e6)
            };
            let r = simulate(&cfg).unwrap();
            let expected = machine_repairman_utilisation(n, 10.0, 2.5);
            assert!(
                close(r.busy_fraction, expected, 0.01),
                "N={n}: {} vs {expected}",
                r.busy_fraction
            );
        }
        // Sanity of the formula itself: N = 1 is H/(H+T).
        assert!(close(
            machine_repairman_utilisation(1, 10.0, 2.5),
            0.2,
            1e-12
        ));
    }

    #[test]
    fn utilisation_saturates_near_the_fleet_rule() {
        // Moderate randomness (log-normal, cv 0.3), a hand-off and a reset, two human segments per
        // demo: the rule uses the effective rates.
        let base = SimConfig {
            robots: 1,
            tamp_segment: DurationDist::LogNormal {
                mean_s: 14.0,
                cv: 0.3,
            },
            human_segment: DurationDist::LogNormal {
                mean_s: 3.5,
                cv: 0.3,
            },
            handoff: DurationDist::Fixed { s: 0.5 },
            reset: DurationDist::Uniform {
                min_s: 2.0,
                max_s: 6.0,
            },
            human_segments_per_demo: 2,
            horizon_s: 200_000.0,
            seed: 3,
            shift: None,
        };
        let rule = base.fleet_rule().unwrap();
        // 1/R_T = 14 + 4/2 = 16, 1/R_H = 4: N ≥ 5.
        assert!(close(rule.exact, 5.0, 1e-9));
        let results = sweep(&base, 1..=8).unwrap();
        let util = |n: u32| results[(n - 1) as usize].busy_fraction;
        // Below the rule the operator idles roughly in proportion; at the rule it is mostly busy;
        // beyond it extra robots add little.
        assert!(util(2) < 0.45, "{}", util(2));
        assert!(util(rule.robots) > 0.85, "{}", util(rule.robots));
        assert!(util(rule.robots + 2) > 0.97, "{}", util(rule.robots + 2));
        assert!(util(rule.robots + 3) - util(rule.robots + 2) < 0.02);
        for w in results.windows(2) {
            assert!(w[1].busy_fraction >= w[0].busy_fraction - 1e-3);
        }
        // Saturated throughput: one demo per 2 × 4 s of operator time = 7.5 demos/min.
        let top = results[7].demos_per_operator_min;
        assert!(close(top, 7.5, 0.2), "{top}");
    }

    #[test]
    fn breaks_with_blocking_robots_need_the_full_rule() {
        // T = 16, H = 4, the operator works 60 s and rests 60 s (X = 50). The paper's fluid
        // argument gives N >= 1 + 4 · 0.5 = 3, but a waiting robot cannot produce another segment,
        // so after a break the queue holds at most N items; the operator stays busy through its
        // working time only with the no-break fleet N >= 1 + T/H = 5.
        let base = SimConfig {
            shift: Some(Shift {
                on_s: 60.0,
                off_s: 60.0,
            }),
            ..SimConfig::fixed(1, 16.0, 4.0, 120_000.0)
        };
        assert_eq!(base.fleet_rule().unwrap().robots, 3);
        let results = sweep(&base, [3, 5]).unwrap();
        let (three, five) = (results[0], results[1]);
        assert!(three.busy_fraction < 0.9, "{}", three.busy_fraction);
        assert!(five.busy_fraction > 0.99, "{}", five.busy_fraction);
        // Away time is the breaks (60 s per 120 s) less the segments finished after a break
        // began; never more than half the horizon.
        assert!(five.operator_away_s <= 60_000.0 + 1e-6 && five.operator_away_s > 55_000.0);
        // Throughput at N = 5: the operator is busy about half of the time, 4 s per demo.
        assert!(
            close(five.demos_per_operator_min, 0.5 * 15.0, 0.3),
            "{}",
            five.demos_per_operator_min
        );
        assert!(matches!(
            simulate(&SimConfig {
                shift: Some(Shift {
                    on_s: 0.0,
                    off_s: 1.0
                }),
                ..base
            }),
            Err(SimError::BadShift { .. })
        ));
    }

    #[test]
    fn runs_are_reproducible_and_seed_dependent() {
        let cfg = SimConfig {
            tamp_segment: DurationDist::Exponential { mean_s: 10.0 },
            human_segment: DurationDist::Exponential { mean_s: 3.0 },
            seed: 42,
            ..SimConfig::fixed(3, 0.0, 0.0, 5_000.0)
        };
        assert_eq!(simulate(&cfg).unwrap(), simulate(&cfg).unwrap());
        let other = simulate(&SimConfig {
            seed: 43,
            ..cfg.clone()
        })
        .unwrap();
        assert_ne!(
            simulate(&cfg).unwrap().operator_busy_s,
            other.operator_busy_s
        );
    }

    #[test]
    fn bad_configs_are_rejected() {
        let ok = SimConfig::fixed(2, 10.0, 2.0, 100.0);
        assert_eq!(
            simulate(&SimConfig {
                robots: 0,
                ..ok.clone()
            }),
            Err(SimError::NoRobots)
        );
        assert_eq!(
            simulate(&SimConfig {
                human_segments_per_demo: 0,
                ..ok.clone()
            }),
            Err(SimError::NoHumanSegments)
        );
        assert!(matches!(
            simulate(&SimConfig {
                horizon_s: f64::INFINITY,
                ..ok.clone()
            }),
            Err(SimError::BadHorizon { .. })
        ));
        assert!(matches!(
            simulate(&SimConfig {
                human_segment: DurationDist::Exponential { mean_s: -1.0 },
                ..ok.clone()
            }),
            Err(SimError::BadDistribution {
                which: "human_segment",
                ..
            })
        ));
        assert!(matches!(
            simulate(&SimConfig {
                tamp_segment: DurationDist::Uniform {
                    min_s: 3.0,
                    max_s: 1.0
                },
                ..ok
            }),
            Err(SimError::BadDistribution {
                which: "tamp_segment",
                ..
            })
        ));
    }

    #[test]
    fn distributions_have_their_means() {
        let mut rng = SplitMix64::new(5);
        for d in [
            DurationDist::Fixed { s: 2.0 },
            DurationDist::Uniform {
                min_s: 1.0,
                max_s: 5.0,
            },
            DurationDist::Exponential { mean_s: 4.0 },
            DurationDist::LogNormal {
                mean_s: 6.0,
                cv: 0.4,
            },
        ] {
            let n = 200_000;
            let mean = (0..n).map(|_| d.sample(&mut rng)).sum::<f64>() / f64::from(n);
            assert!(close(mean, d.mean_s(), 0.02 * d.mean_s()), "{d:?}: {mean}");
        }
    }
}
