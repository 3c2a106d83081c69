//! `--minutes M` (the soak): each process's memory and CPU at the start and the end of the run,
//! from `/proc/<pid>/status` (VmRSS) and `/proc/<pid>/stat` (utime + stime), for RSS growth
//! per hour and CPU share (issue 18).

use std::time::Instant;

/// One process at one moment.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Resident set size, kB.
    pub rss_kb: u64,
    /// User + system CPU time so far, s.
    pub cpu_s: f64,
}

/// `VmRSS` of a `/proc/<pid>/status` text, kB.
pub fn rss_kb(status: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// utime + stime of a `/proc/<pid>/stat` text, clock ticks (fields 14 and 15, counted after
/// the command name, which may hold spaces and parentheses).
pub fn cpu_ticks(stat: &str) -> Option<u64> {
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    // After ')': state is field 3, so utime (14) and stime (15) are at 11 and 12.
    let utime: u64 = fields.get(11)?.parse().ok()?;
    let stime: u64 = fields.get(12)?.parse().ok()?;
    Some(utime + stime)
}

/// The kernel's clock ticks per second.
fn ticks_per_s() -> f64 {
    match nix::unistd::sysconf(nix::unistd::SysconfVar::CLK_TCK) {
        Ok(Some(t)) if t > 0 => t as f64,
        _ => 100.0,
    }
}

/// Process `pid` now, or `None` if it is gone.
pub fn sample(pid: u32) -> Option<Sample> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    Some(Sample {
        rss_kb: rss_kb(&status)?,
        cpu_s: cpu_ticks(&stat)? as f64 / ticks_per_s(),
    })
}

/// A process's start and end of the soak.
#[derive(Debug, Clone)]
pub struct Tracked {
    /// `robot_0/sim_robot`, `harness`.
    pub name: String,
    /// Its pid at the start.
    pub pid: u32,
    /// Its sample at the start.
    pub start: Sample,
    /// When.
    pub at: Instant,
}

impl Tracked {
    /// The end of the soak for this process, as JSON: RSS at start and end (kB), growth per
    /// hour (kB/h), mean CPU share over the run (% of one core); `restarted` when the pid
    /// changed (`end_pid`, figures of the new process over its own life are not comparable).
    pub fn report(&self, end_pid: Option<u32>) -> serde_json::Value {
        let hours = self.at.elapsed().as_secs_f64() / 3600.0;
        let same = end_pid == Some(self.pid);
        let end = if same { sample(self.pid) } else { None };
        let mut v = serde_json::json!({
            "name": self.name,
            "pid": self.pid,
            "rss_start_kb": self.start.rss_kb,
            "hours": hours,
        });
        match end {
            Some(e) => {
                v["rss_end_kb"] = e.rss_kb.into();
                v["rss_growth_kb_per_h"] =
                    ((e.rss_kb as f64 - self.start.rss_kb as f64) / hours.max(1e-9)).into();
                v["cpu_percent"] =
                    (100.0 * (e.cpu_s - self.start.cpu_s) / (hours * 3600.0).max(1e-9)).into();
            }
            None => {
                v["restarted"] = true.into();
                v["end_pid"] = end_pid.into();
            }
        }
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_rss_and_cpu_from_proc_texts() {
        let status = "Name:\tsim_robot\nVmPeak:\t  900000 kB\nVmRSS:\t  123456 kB\nThreads:\t12\n";
        assert_eq!(rss_kb(status), Some(123_456));
        assert_eq!(rss_kb("Name: x\n"), None);
        // A command name with a space and a parenthesis.
        let stat = "4242 (spin (gate) x) S 1 4242 4242 0 -1 4194560 1000 0 0 0 250 75 0 0 20 0 12 0 100 0 0";
        assert_eq!(cpu_ticks(stat), Some(325));
        let me = sample(std::process::id()).unwrap();
        assert!(me.rss_kb > 0 && me.cpu_s >= 0.0);
    }
}
