//! The paper's fleet-size rule (Appendix "Queueing System Analysis").
//!
//! # Definitions (as in the paper)
//!
//! - `R_H`: the human's average *queue consumption rate*: queue items (human segments; one per
//!   demonstration on single-segment tasks such as Square) the operator completes per unit of time
//!   while working. Measured as `human segments completed / operator busy time`, i.e.
//!   `1 / mean human segment duration`.
//! - `R_T`: the TAMP system's average *queue production rate per robot*: task segments one robot
//!   solves and executes successfully per unit of time, i.e. `1 / mean TAMP segment duration`
//!   (planning, motion and resets included: everything a robot does between two human segments).
//! - `X`: the operator's duty cycle in percent, `X/100 = T_on / (T_on + T_off)`, where the operator
//!   works for `T_on` and rests for `T_off`.
//!
//! # Derivation
//!
//! One robot is being served by the human, so the other `N − 1` produce queue items at
//! `R_T (N − 1)`. For the operator never to wait, production must keep up with consumption:
//! `R_T (N − 1) ≥ R_H`, so `N ≥ 1 + R_H / R_T`. With breaks the operator drains the queue during
//! `T_on` at the net rate `R_H − R_T (N − 1)` and it fills during `T_off` at `R_T (N − 1)`;
//! asking the drain not to exceed the fill, `T_on (R_H − R_T (N − 1)) ≤ T_off R_T (N − 1)`, gives
//! `T_on R_H ≤ (T_on + T_off) R_T (N − 1)`, i.e.
//!
//! `N ≥ 1 + (R_H / R_T) · (X / 100)`.
//!
//! With `R_H = 1/H` and `R_T = 1/T` (mean human and TAMP segment durations) the rule reads
//! `N ≥ 1 + T/H` at `X = 100`: the fleet size at which `N` robots, each cycling `T + H`, ask for
//! the operator as fast as one operator can serve them (`N / (T + H) = 1 / H`). The simulation in
//! [`crate::sim`] checks that utilisation saturates there.

use thiserror::Error;

/// Bad input to the fleet-size rule.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum FleetSizeError {
    /// A rate was not finite and positive.
    #[error("{name} = {value} must be finite and > 0")]
    BadRate {
        /// Which rate (`R_H` or `R_T`).
        name: &'static str,
        /// The value given.
        value: f64,
    },
    /// The duty cycle was not within (0, 100].
    #[error("duty cycle {percent}% must be in (0, 100]")]
    BadDutyCycle {
        /// The value given.
        percent: f64,
    },
    /// A duration or count used to measure a rate was not usable (negative, zero, non-finite).
    #[error("cannot measure a rate from {count} items over {duration_s} s")]
    BadMeasurement {
        /// Items counted.
        count: u64,
        /// Over this time (s).
        duration_s: f64,
    },
}

/// The rule's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FleetSize {
    /// `1 + (R_H / R_T) · (X / 100)`, unrounded.
    pub exact: f64,
    /// The smallest whole fleet that satisfies the rule (`ceil(exact)`, at least 1).
    pub robots: u32,
}

/// A rate (items per second) measured as `count / duration_s`.
pub fn rate_per_s(count: u64, duration_s: f64) -> Result<f64, FleetSizeError> {
    if count == 0 || !(duration_s.is_finite() && duration_s > 0.0) {
        return Err(FleetSizeError::BadMeasurement { count, duration_s });
    }
    Ok(count as f64 / duration_s)
}

/// The duty cycle `X = 100 · T_on / (T_on + T_off)` in percent.
pub fn duty_cycle_percent(t_on_s: f64, t_off_s: f64) -> Result<f64, FleetSizeError> {
    let ok = t_on_s.is_finite() && t_off_s.is_finite() && t_on_s > 0.0 && t_off_s >= 0.0;
    if !ok {
        return Err(FleetSizeError::BadMeasurement {
            count: 0,
            duration_s: t_on_s + t_off_s,
        });
    }
    Ok(100.0 * t_on_s / (t_on_s + t_off_s))
}

/// `N_robot ≥ 1 + (R_H / R_T) · (X / 100)` from the human rate `r_h_per_s`, the per-robot TAMP
/// rate `r_t_per_s` and the duty cycle `duty_percent` (see the module docs for the definitions).
pub fn min_fleet_size(
    r_h_per_s: f64,
    r_t_per_s: f64,
    duty_percent: f64,
) -> Result<FleetSize, FleetSizeError> {
    for (name, value) in [("R_H", r_h_per_s), ("R_T", r_t_per_s)] {
        if !(value.is_finite() && value > 0.0) {
            return Err(FleetSizeError::BadRate { name, value });
        }
    }
    if !(duty_percent.is_finite() && duty_percent > 0.0 && duty_percent <= 100.0) {
        return Err(FleetSizeError::BadDutyCycle {
            percent: duty_percent,
        });
    }
    let exact = 1.0 + (r_h_per_s / r_t_per_s) * (duty_percent / 100.0);
    // Tolerate rounding noise so that e.g. 1 + 4.0000000001 does not ask for a sixth robot.
    let robots = ((exact - 1e-9).ceil() as u32).max(1);
    Ok(FleetSize { exact, robots })
}

/// The rule from mean segment durations: `R_H = 1 / mean_human_s`, `R_T = 1 / mean_tamp_s`.
pub fn min_fleet_size_from_durations(
    mean_human_s: f64,
    mean_tamp_s: f64,
    duty_percent: f64,
) -> Result<FleetSize, FleetSizeError> {
    min_fleet_size(1.0 / mean_human_s, 1.0 / mean_tamp_s, duty_percent)
}

/// The rule from what a run measured: `human_segments` completed in `operator_busy_s` of operator
/// time (`R_H`), `tamp_segments` executed successfully in `robot_tamp_s` of robot time summed over
/// the robots (`R_T`, per robot), and the operator's working time `t_on_s` and resting time
/// `t_off_s` (`X`).
pub fn min_fleet_size_from_counts(
    human_segments: u64,
    operator_busy_s: f64,
    tamp_segments: u64,
    robot_tamp_s: f64,
    t_on_s: f64,
    t_off_s: f64,
) -> Result<FleetSize, FleetSizeError> {
    min_fleet_size(
        rate_per_s(human_segments, operator_busy_s)?,
        rate_per_s(tamp_segments, robot_tamp_s)?,
        duty_cycle_percent(t_on_s, t_off_s)?,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rule_matches_hand_computation() {
        // R_H = 1 segment / 4 s, R_T = 1 segment / 16 s: N ≥ 1 + 4 = 5.
        let n = min_fleet_size(0.25, 1.0 / 16.0, 100.0).unwrap();
        assert!((n.exact - 5.0).abs() < 1e-12);
        assert_eq!(n.robots, 5);
        // Half duty cycle halves the ratio term.
        let n = min_fleet_size(0.25, 1.0 / 16.0, 50.0).unwrap();
        assert!((n.exact - 3.0).abs() < 1e-12);
        assert_eq!(n.robots, 3);
        let n = min_fleet_size_from_durations(4.0, 10.0, 100.0).unwrap();
        assert!((n.exact - 3.5).abs() < 1e-12);
        assert_eq!(n.robots, 4);
    }

    #[test]
    fn rates_and_duty_cycle_from_measurements() {
        assert!((rate_per_s(200, 810.0).unwrap() - 200.0 / 810.0).abs() < 1e-12);
        assert!((duty_cycle_percent(45.0, 15.0).unwrap() - 75.0).abs() < 1e-12);
        assert_eq!(duty_cycle_percent(10.0, 0.0).unwrap(), 100.0);
        assert!(rate_per_s(0, 10.0).is_err());
        assert!(rate_per_s(3, 0.0).is_err());
        assert!(duty_cycle_percent(0.0, 5.0).is_err());
    }

    #[test]
    fn rule_from_run_counts() {
        // The paper's Square figure: 200 demos (one human segment each) in 13.5 operator-minutes;
        // suppose 6 robots ran 200 TAMP segments in 6 × 13.5 min with 15 s each: 1/R_T = 15 s.
        let n =
            min_fleet_size_from_counts(200, 13.5 * 60.0, 200, 200.0 * 15.0, 3600.0, 0.0).unwrap();
        assert!((n.exact - (1.0 + 15.0 / 4.05)).abs() < 1e-9, "{}", n.exact);
        assert_eq!(n.robots, 5);
        assert!(min_fleet_size_from_counts(0, 10.0, 1, 1.0, 1.0, 0.0).is_err());
    }

    #[test]
    fn bad_inputs_are_rejected() {
        assert!(matches!(
            min_fleet_size(f64::NAN, 1.0, 100.0),
            Err(FleetSizeError::BadRate { name: "R_H", .. })
        ));
        assert!(matches!(
            min_fleet_size(1.0, 0.0, 100.0),
            Err(FleetSizeError::BadRate { name: "R_T", .. })
        ));
        assert!(matches!(
            min_fleet_size(1.0, 1.0, 0.0),
            Err(FleetSizeError::BadDutyCycle { .. })
        ));
        assert!(matches!(
            min_fleet_size(1.0, 1.0, 101.0),
            Err(FleetSizeError::BadDutyCycle { .. })
        ));
    }
}
