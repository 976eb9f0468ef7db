//! Agreement of this sandbox with PHYRE's Box2D labels
//! (`labels_dev.json` format: `{"tasks": {task_id: [1|-1|0 per action]}}`,
//! action i = default action i).

use std::collections::BTreeMap;
use std::fmt::Write as _;

use super::tasks::{default_actions, TaskSet};
use super::world::{simulate_with, SimParams, Status};
use crate::sim::SimError;

/// Labels: per task, PHYRE's status of default actions 0..n.
#[derive(Debug, Clone, PartialEq)]
pub struct Labels {
    pub tasks: BTreeMap<String, Vec<Status>>,
}

/// Parse a labels JSON (`{"tasks": {id: [codes]}}`; other keys ignored).
pub fn parse_labels(json: &str) -> Result<Labels, SimError> {
    let v: serde_json::Value = serde_json::from_str(json)
        .map_err(|e| SimError::BadArgument(format!("labels file is not JSON: {e}")))?;
    let t = v
        .get("tasks")
        .and_then(|t| t.as_object())
        .ok_or_else(|| SimError::BadArgument("labels file has no \"tasks\" object".into()))?;
    let mut tasks = BTreeMap::new();
    for (id, codes) in t {
        let arr = codes
            .as_array()
            .ok_or_else(|| SimError::BadArgument(format!("labels for {id} are not a list")))?;
        let mut st = Vec::with_capacity(arr.len());
        for c in arr {
            let s = c
                .as_i64()
                .and_then(Status::from_code)
                .ok_or_else(|| SimError::BadArgument(format!("bad status code {c} for {id}")))?;
            st.push(s);
        }
        if st.len() > default_actions().len() {
            return Err(SimError::BadArgument(format!(
                "{id}: more labels than the 10k shipped actions"
            )));
        }
        tasks.insert(id.clone(), st);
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
    /// SOLVED precision (ours solved that Box2D solved).
    pub fn solved_precision(&self) -> f64 {
        ratio(self.m[0][0], self.m[0][0] + self.m[1][0] + self.m[2][0])
    }
    /// SOLVED recall.
    pub fn solved_recall(&self) -> f64 {
        ratio(self.m[0][0], self.m[0][0] + self.m[0][1] + self.m[0][2])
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

/// The report: per-template table and, as the last line,
/// `agreement A solved_f1 F invalid I (n=N)`.
pub fn report(results: &[TaskAgreement]) -> String {
    let mut by_t: BTreeMap<String, Confusion> = BTreeMap::new();
    let mut total = Confusion::default();
    for r in results {
        let t = r.task_id.split(':').next().unwrap_or("").to_string();
        by_t.entry(t).or_default().merge(&r.confusion);
        total.merge(&r.confusion);
    }
    let mut s = String::new();
    let _ = writeln!(
        s,
        "template     n  agree  | ref\\ours  S/N/I: solved          not_solved            invalid        | P_solved R_solved"
    );
    for (t, c) in &by_t {
        let _ = writeln!(
            s,
            "{t}  {:>5} {:.4} | S {:>5} {:>5} {:>5} | N {:>5} {:>5} {:>5} | I {:>5} {:>5} {:>5} | {:.3} {:.3}",
            c.n(),
            c.agreement(),
            c.m[0][0],
            c.m[0][1],
            c.m[0][2],
            c.m[1][0],
            c.m[1][1],
            c.m[1][2],
            c.m[2][0],
            c.m[2][1],
            c.m[2][2],
            c.solved_precision(),
            c.solved_recall()
        );
    }
    let _ = writeln!(
        s,
        "confusion (rows Box2D S/N/I, cols ours S/N/I): {:?}; solved precision {:.4} recall {:.4}",
        total.m,
        total.solved_precision(),
        total.solved_recall()
    );
    let _ = write!(
        s,
        "agreement {:.5} solved_f1 {:.4} invalid {:.5} (n={})",
        total.agreement(),
        total.solved_f1(),
        total.invalid_agreement(),
        total.n()
    );
    s
}
