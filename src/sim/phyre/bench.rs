//! Single-core simulation throughput (`rpin bench sim`).

use std::time::Instant;

use super::tasks::{default_actions, load_tasks};
use super::world::{simulate_with, SimParams, Status};
use crate::sim::SimError;

/// Result of [`bench_sim`].
#[derive(Debug, Clone, PartialEq)]
pub struct BenchResult {
    pub actions: usize,
    pub invalid: usize,
    pub solved: usize,
    /// Wall-clock seconds.
    pub seconds: f64,
    /// CPU seconds of the benchmarking thread (Linux `/proc/thread-self/schedstat`),
    /// when available: the per-core figure on a shared machine.
    pub cpu_seconds: Option<f64>,
    pub steps_computed: u64,
}

impl BenchResult {
    /// Actions per second of one core: CPU time when known, else wall time.
    pub fn actions_per_s(&self) -> f64 {
        self.actions as f64 / self.cpu_seconds.unwrap_or(self.seconds)
    }
}

/// CPU time of the calling thread in seconds (Linux), if readable.
pub fn thread_cpu_seconds() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/thread-self/schedstat").ok()?;
    let ns: f64 = s.split_whitespace().next()?.parse().ok()?;
    Some(ns * 1e-9)
}

impl std::fmt::Display for BenchResult {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let t = self.cpu_seconds.unwrap_or(self.seconds);
        writeln!(
            f,
            "actions {} (invalid {}, solved {}): wall {:.3} s ({:.1} actions/s), cpu {}; {} world steps ({:.0} steps/s)",
            self.actions,
            self.invalid,
            self.solved,
            self.seconds,
            self.actions as f64 / self.seconds,
            self.cpu_seconds.map_or("n/a".to_string(), |c| format!("{c:.3} s")),
            self.steps_computed,
            self.steps_computed as f64 / t
        )?;
        write!(f, "phyre_actions_per_s {:.1}", self.actions_per_s())
    }
}

/// Simulate `n` (task, action) pairs on the calling thread (one core): action i of the
/// default set on task `(i % 25) * 100 + (i / 25) % 100` (every template in
/// turn), each run to its verdict; invalid actions included.
pub fn bench_sim(n: usize, params: &SimParams) -> Result<BenchResult, SimError> {
    let tasks = load_tasks()?;
    let acts = default_actions();
    let c0 = thread_cpu_seconds();
    let t0 = Instant::now();
    let (mut invalid, mut solved, mut steps) = (0, 0, 0u64);
    for i in 0..n {
        let task = &tasks.tasks[((i % 25) * 100 + (i / 25) % 100) % tasks.len()];
        let o = simulate_with(task, Some(acts[i % acts.len()]), 1, false, params)?;
        steps += o.steps_computed as u64;
        match o.status {
            Status::InvalidInput => invalid += 1,
            Status::Solved => solved += 1,
            Status::NotSolved => {}
        }
    }
    let seconds = t0.elapsed().as_secs_f64();
    let cpu_seconds = match (c0, thread_cpu_seconds()) {
        (Some(a), Some(b)) if b > a => Some(b - a),
        _ => None,
    };
    Ok(BenchResult {
        actions: n,
        invalid,
        solved,
        seconds,
        cpu_seconds,
        steps_computed: steps,
    })
}
