//! Agreement of the PHYRE sandbox with PHYRE's own Box2D simulator (`rpin phyre-agree`):
//! outcomes against Box2D labels (`labels_dev.json` format: `{"tasks": {task_id: [1|-1|0 per
//! action]}}`, action i = default action i), per template, and body positions against Box2D
//! trajectories (`trajectories.json` format: poses every 60 steps).

use std::collections::BTreeMap;
use std::fmt::{self, Write as _};

use serde::Deserialize;

use crate::sim::phyre::{default_actions, simulate_with, Action, SimParams, Status, TaskSet};
use crate::sim::SimError;

/// Labels: per task, PHYRE's status of default actions 0..n.
#[derive(Debug, Clone, PartialEq)]
pub struct Labels {
    pub tasks: BTreeMap<String, Vec<Status>>,
}

impl Labels {
    /// Keep the tasks of even-numbered (or odd-numbered) templates: held-out checks.
    pub fn retain_templates(&mut self, even: bool) {
        self.tasks.retain(|id, _| {
            id.get(..5)
                .and_then(|t| t.parse::<u32>().ok())
                .is_some_and(|t| t.is_multiple_of(2) == even)
        });
    }
}

/// The file as written (`meta` and other keys ignored).
#[derive(Deserialize)]
struct LabelsFile {
    tasks: BTreeMap<String, Vec<i64>>,
}

/// Parse a labels JSON (`{"tasks": {id: [codes]}}`; other keys ignored).
pub fn parse_labels(json: &str) -> Result<Labels, SimError> {
    let f: LabelsFile = serde_json::from_str(json)
        .map_err(|e| SimError::BadArgument(format!("not a labels file: {e}")))?;
    let mut tasks = BTreeMap::new();
    for (id, codes) in f.tasks {
        let st = codes
            .iter()
            .map(|&c| {
                Status::from_code(c)
                    .ok_or_else(|| SimError::BadArgument(format!("bad status code {c} for {id}")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        if st.len() > default_actions().len() {
            return Err(SimError::BadArgument(format!(
                "{id}: more labels than the 10k shipped actions"
            )));
        }
        tasks.insert(id, st);
    }
    Ok(Labels { tasks })
}

fn idx(s: Status) -> usize {
    match s {
        Status::Solved => 0,
        Status::NotSolved => 1,
        Status::InvalidInput => 2,
    }
}

/// Confusion counts: `m[reference][ours]`, index 0 solved, 1 not solved, 2 invalid.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Confusion {
    pub m: [[u64; 3]; 3],
}

impl Confusion {
    pub fn add(&mut self, reference: Status, ours: Status) {
        self.m[idx(reference)][idx(ours)] += 1;
    }
    pub fn merge(&mut self, o: &Confusion) {
        for i in 0..3 {
            for j in 0..3 {
                self.m[i][j] += o.m[i][j];
            }
        }
    }
    pub fn n(&self) -> u64 {
        self.m.iter().flatten().sum()
    }
    pub fn agree(&self) -> u64 {
        (0..3).map(|i| self.m[i][i]).sum()
    }
    /// Exact agreement fraction.
    pub fn agreement(&self) -> f64 {
        ratio(self.agree(), self.n())
    }
    /// Actions Box2D solves.
    pub fn box2d_solved(&self) -> u64 {
        self.m[0].iter().sum()
    }
    /// Actions we solve.
    pub fn ours_solved(&self) -> u64 {
        (0..3).map(|i| self.m[i][0]).sum()
    }
    /// SOLVED precision (ours solved that Box2D solved); 1 when we solve nothing.
    pub fn solved_precision(&self) -> f64 {
        ratio(self.m[0][0], self.ours_solved())
    }
    /// SOLVED recall; 1 when Box2D solves nothing.
    pub fn solved_recall(&self) -> f64 {
        ratio(self.m[0][0], self.box2d_solved())
    }
    /// F1 of SOLVED vs Box2D (1 when neither side has any SOLVED).
    pub fn solved_f1(&self) -> f64 {
        let tp = self.m[0][0];
        let fp = self.m[1][0] + self.m[2][0];
        let fneg = self.m[0][1] + self.m[0][2];
        if tp + fp + fneg == 0 {
            1.0
        } else {
            2.0 * tp as f64 / (2 * tp + fp + fneg) as f64
        }
    }
    /// Agreement on INVALID_INPUT vs valid.
    pub fn invalid_agreement(&self) -> f64 {
        let inv_inv = self.m[2][2];
        let val_val: u64 = (0..2)
            .flat_map(|i| (0..2).map(move |j| (i, j)))
            .map(|(i, j)| self.m[i][j])
            .sum();
        ratio(inv_inv + val_val, self.n())
    }
}

fn ratio(a: u64, b: u64) -> f64 {
    if b == 0 {
        1.0
    } else {
        a as f64 / b as f64
    }
}

/// Per-task result of an agreement run.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskAgreement {
    pub task_id: String,
    pub confusion: Confusion,
    /// Indices of actions where we disagree.
    pub disagreements: Vec<usize>,
    /// Our status per evaluated action: (action index, status).
    pub ours: Vec<(usize, Status)>,
    /// World steps actually computed (work done).
    pub steps_computed: u64,
}

/// Simulate the labelled actions `(action index, Box2D status)` of one task.
pub fn agree_task(
    tasks: &TaskSet,
    task_id: &str,
    labels: &[(usize, Status)],
    params: &SimParams,
) -> Result<TaskAgreement, SimError> {
    let task = tasks.get(task_id)?;
    let acts = default_actions();
    let mut c = Confusion::default();
    let mut dis = Vec::new();
    let mut ours = Vec::with_capacity(labels.len());
    let mut steps = 0;
    for &(i, reference) in labels {
        let a = *acts.get(i).ok_or_else(|| {
            SimError::BadArgument(format!("action index {i} beyond the shipped 10k"))
        })?;
        let out = simulate_with(task, Some(a), 1, false, params)?;
        steps += out.steps_computed as u64;
        c.add(reference, out.status);
        ours.push((i, out.status));
        if reference != out.status {
            dis.push(i);
        }
    }
    Ok(TaskAgreement {
        task_id: task_id.to_string(),
        confusion: c,
        disagreements: dis,
        ours,
        steps_computed: steps,
    })
}

/// Run every labelled task (in parallel with rayon when the `native` feature is on).
pub fn agree_all(
    tasks: &TaskSet,
    labels: &Labels,
    params: &SimParams,
) -> Result<Vec<TaskAgreement>, SimError> {
    let items: Vec<(&String, Vec<(usize, Status)>)> = labels
        .tasks
        .iter()
        .map(|(id, l)| (id, l.iter().copied().enumerate().collect()))
        .collect();
    agree_pairs(tasks, &items, params)
}

/// Like [`agree_all`] on explicit `(task, [(action index, status)])` lists.
pub fn agree_pairs(
    tasks: &TaskSet,
    items: &[(&String, Vec<(usize, Status)>)],
    params: &SimParams,
) -> Result<Vec<TaskAgreement>, SimError> {
    #[cfg(feature = "native")]
    {
        use rayon::prelude::*;
        // Split big tasks so that both cores stay busy until the end.
        let chunks: Vec<(&String, &[(usize, Status)])> = items
            .iter()
            .flat_map(|(id, l)| l.chunks(64).map(move |c| (*id, c)))
            .collect();
        let parts: Vec<TaskAgreement> = chunks
            .par_iter()
            .map(|(id, l)| agree_task(tasks, id, l, params))
            .collect::<Result<_, _>>()?;
        let mut merged: Vec<TaskAgreement> = Vec::new();
        for p in parts {
            match merged.last_mut() {
                Some(m) if m.task_id == p.task_id => {
                    m.confusion.merge(&p.confusion);
                    m.disagreements.extend(p.disagreements);
                    m.ours.extend(p.ours);
                    m.steps_computed += p.steps_computed;
                }
                _ => merged.push(p),
            }
        }
        Ok(merged)
    }
    #[cfg(not(feature = "native"))]
    {
        items
            .iter()
            .map(|(id, l)| agree_task(tasks, id, l, params))
            .collect()
    }
}

/// Confusion per template (`"00013"`, ...), in template order.
pub fn by_template(results: &[TaskAgreement]) -> BTreeMap<String, Confusion> {
    let mut by_t: BTreeMap<String, Confusion> = BTreeMap::new();
    for r in results {
        let t = r.task_id.split(':').next().unwrap_or("").to_string();
        by_t.entry(t).or_default().merge(&r.confusion);
    }
    by_t
}

/// All results merged.
pub fn total(results: &[TaskAgreement]) -> Confusion {
    let mut t = Confusion::default();
    for r in results {
        t.merge(&r.confusion);
    }
    t
}

/// The report: per-template table (S->S, S->N, N->S, solved precision, recall, F1), the
/// confusion matrix and, as the last line, `agreement A solved_f1 F invalid I (n=N)`.
pub fn report(results: &[TaskAgreement]) -> String {
    let all = total(results);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "template     n   agree  S->S  S->N  N->S  I-err  P_solved R_solved F1_solved"
    );
    for (t, c) in &by_template(results) {
        // Disagreements on validity (never expected: the placement rule is exact).
        let invalid_err = c.n() - (c.m[2][2] + (0..2).map(|i| c.m[i][0] + c.m[i][1]).sum::<u64>());
        let _ = writeln!(
            s,
            "{t}  {:>6} {:.4} {:>5} {:>5} {:>5} {:>6}    {:.3}    {:.3}     {:.3}",
            c.n(),
            c.agreement(),
            c.m[0][0],
            c.m[0][1],
            c.m[1][0],
            invalid_err,
            c.solved_precision(),
            c.solved_recall(),
            c.solved_f1()
        );
    }
    let _ = writeln!(
        s,
        "confusion (rows Box2D S/N/I, cols ours S/N/I): {:?}; solved precision {:.4} recall {:.4}",
        all.m,
        all.solved_precision(),
        all.solved_recall()
    );
    let _ = write!(
        s,
        "agreement {:.5} solved_f1 {:.4} invalid {:.5} (n={})",
        all.agreement(),
        all.solved_f1(),
        all.invalid_agreement(),
        all.n()
    );
    s
}

/// Box2D trajectories (`trajectories.json`, `trajectories_extra.json`; other keys ignored).
#[derive(Debug, Clone, Deserialize)]
pub struct Trajectories {
    pub trajectories: Vec<Trajectory>,
}

/// One Box2D run: poses of every body (scene order, walls included, user ball last) every 60
/// steps; frame k is the state after `60 k + 1` steps.
#[derive(Debug, Clone, Deserialize)]
pub struct Trajectory {
    pub task_id: String,
    pub action: [f32; 3],
    #[serde(default)]
    pub kind: String,
    pub frames_stride60: Vec<TrajectoryFrame>,
}

#[derive(Debug, Clone, Deserialize)]
pub struct TrajectoryFrame {
    pub step_index: usize,
    /// `[x_px, y_px, angle_rad]` of each body origin.
    pub bodies: Vec<[f64; 3]>,
}

/// Parse a trajectories JSON.
pub fn parse_trajectories(json: &str) -> Result<Trajectories, SimError> {
    serde_json::from_str(json)
        .map_err(|e| SimError::BadArgument(format!("not a trajectories file: {e}")))
}

/// Check that every trajectory names a known task and poses all its bodies (walls and the user
/// ball included), so that a bad file is refused before any simulation.
pub fn check_trajectories(tasks: &TaskSet, traj: &Trajectories) -> Result<(), SimError> {
    for t in &traj.trajectories {
        let n = tasks.get(&t.task_id)?.bodies.len() + 1;
        if let Some(f) = t.frames_stride60.iter().find(|f| f.bodies.len() != n) {
            return Err(SimError::BadArgument(format!(
                "{}: step {} poses {} bodies, the task with its ball has {n}",
                t.task_id,
                f.step_index,
                f.bodies.len()
            )));
        }
    }
    Ok(())
}

/// Seconds at which positions are compared: frame `60 s` (after `60 s + 1` steps).
pub const TRAJECTORY_SECONDS: [usize; 3] = [1, 3, 10];

/// Position errors of one run against Box2D.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryError {
    pub task_id: String,
    pub kind: String,
    /// Per [`TRAJECTORY_SECONDS`]: mean and largest distance (px) between our and Box2D's
    /// origins over the dynamic bodies (user ball included); `None` when either run had
    /// already ended (solved) before that frame.
    pub at: [Option<(f64, f64)>; 3],
}

impl fmt::Display for TrajectoryError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} {}", self.task_id, self.kind)?;
        for (e, s) in self.at.iter().zip(&TRAJECTORY_SECONDS) {
            match e {
                Some((m, w)) => write!(f, " | {s}s mean {m:.2} worst {w:.2}")?,
                None => write!(f, " | {s}s ended")?,
            }
        }
        Ok(())
    }
}

/// Simulate every trajectory's action and measure the dynamic bodies' position errors.
pub fn trajectory_errors(
    tasks: &TaskSet,
    traj: &Trajectories,
    params: &SimParams,
) -> Result<Vec<TrajectoryError>, SimError> {
    traj.trajectories
        .iter()
        .map(|t| {
            let task = tasks.get(&t.task_id)?;
            let [x, y, r] = t.action;
            let out = simulate_with(task, Some(Action { x, y, r }), 60, true, params)?;
            if out.status == Status::InvalidInput {
                return Err(SimError::BadArgument(format!(
                    "{}: action {:?} is invalid here but has a Box2D trajectory",
                    t.task_id, t.action
                )));
            }
            let n = task.bodies.len() + 1;
            let dynamic: Vec<usize> = (0..n)
                .filter(|&i| task.bodies.get(i).is_none_or(|b| b.dynamic))
                .collect();
            let mut at = [None; 3];
            for (slot, &sec) in at.iter_mut().zip(&TRAJECTORY_SECONDS) {
                let (Some(theirs), Some(ours)) = (t.frames_stride60.get(sec), out.frames.get(sec))
                else {
                    continue;
                };
                if theirs.step_index != 60 * sec || theirs.bodies.len() != n {
                    return Err(SimError::BadArgument(format!(
                        "{}: frame {sec} is step {} with {} bodies (want step {} with {n})",
                        t.task_id,
                        theirs.step_index,
                        theirs.bodies.len(),
                        60 * sec
                    )));
                }
                let d: Vec<f64> = dynamic
                    .iter()
                    .map(|&i| {
                        let (b, o) = (theirs.bodies[i], &ours.bodies[i]);
                        (b[0] - o.x).hypot(b[1] - o.y)
                    })
                    .collect();
                let mean = d.iter().sum::<f64>() / d.len() as f64;
                *slot = Some((mean, d.iter().copied().fold(0.0, f64::max)));
            }
            Ok(TrajectoryError {
                task_id: t.task_id.clone(),
                kind: t.kind.clone(),
                at,
            })
        })
        .collect()
}

/// Summary over runs at one time: the mean over runs of the per-run mean error, the worst
/// body error of any run, and how many runs were still going.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectorySummary {
    pub seconds: usize,
    pub runs: usize,
    pub mean_px: f64,
    pub worst_px: f64,
}

/// One [`TrajectorySummary`] per [`TRAJECTORY_SECONDS`].
pub fn summarize(errors: &[TrajectoryError]) -> Vec<TrajectorySummary> {
    TRAJECTORY_SECONDS
        .iter()
        .enumerate()
        .map(|(k, &seconds)| {
            let v: Vec<(f64, f64)> = errors.iter().filter_map(|e| e.at[k]).collect();
            TrajectorySummary {
                seconds,
                runs: v.len(),
                mean_px: if v.is_empty() {
                    0.0
                } else {
                    v.iter().map(|p| p.0).sum::<f64>() / v.len() as f64
                },
                worst_px: v.iter().map(|p| p.1).fold(0.0, f64::max),
            }
        })
        .collect()
}

impl fmt::Display for TrajectorySummary {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}s mean {:.2} worst {:.2} (runs {})",
            self.seconds, self.mean_px, self.worst_px, self.runs
        )
    }
}

/// `trajectory_error_px 1s mean M worst W (runs N) | 3s ... | 10s ...`.
pub fn trajectory_line(summary: &[TrajectorySummary]) -> String {
    let parts: Vec<String> = summary.iter().map(|s| s.to_string()).collect();
    format!("trajectory_error_px {}", parts.join(" | "))
}
