//! PHYRE samples as `tools/gen_phyre.py` builds them: simulations of candidate actions on a
//! fold's tasks, balanced between solved and unsolved, at 1 fps. The network sees the first
//! frame (128x128) and learns the boxes and 21x21 masks of the dynamic objects over the next T
//! seconds, and whether the action solves the task.
//!
//! The on-disk cache keeps only what simulation costs: each sample's action, verdict and body
//! poses per second (about 1 KB). Images, boxes and masks are rendered from the poses when a
//! batch is built, off the training thread.

use std::io::{Read, Write};
use std::path::Path;

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::HostBatch;
use crate::render::phyre::{model_input, rpin_inputs, rpin_objects, MASK_SIZE, MODEL_SIZE};
use crate::sim::phyre::{
    default_actions, load_tasks, place_ball, pose_bodies, scene_with_ball, simulate, Action,
    BodyState, Frame, PhyreTask, Status, FPS,
};
use crate::sim::SimError;

/// How a sample set is drawn. Stored in the cache, which is regenerated when they differ.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct GenSettings {
    /// `ball_within_template` (PHYRE-W) or `ball_cross_template` (PHYRE-C).
    pub setup: String,
    /// `train`, `dev` or `test` tasks of fold 0.
    pub split: String,
    /// Use only the first `max_tasks` tasks of the split (0: all).
    pub max_tasks: usize,
    /// Seconds recorded per sample: the input frame plus T targets.
    pub frames: usize,
    /// At most this many solved samples per task, with as many unsolved ones.
    pub solved_per_task: usize,
    /// Valid candidate actions simulated per task at most while looking for solved ones.
    pub attempts: usize,
    pub seed: u64,
}

impl GenSettings {
    /// The cache file's name for these settings.
    pub fn file_name(&self) -> String {
        format!(
            "phyre-{}-{}-{}t-{}s.bin",
            self.setup, self.split, self.max_tasks, self.frames
        )
    }

    pub fn new(setup: &str, split: &str, frames: usize) -> Self {
        GenSettings {
            setup: setup.into(),
            split: split.into(),
            max_tasks: 0,
            frames,
            solved_per_task: 4,
            attempts: 100,
            seed: 0,
        }
    }
}

/// One simulated action.
#[derive(Clone, Debug, PartialEq)]
pub struct PhyreSample {
    /// Index into the shipped task set.
    pub task: usize,
    pub action: Action,
    pub solved: bool,
    /// One frame per second from the first, padded with the last when the world came to rest
    /// or the goal was reached earlier.
    pub frames: Vec<Vec<[f32; 3]>>,
}

pub struct PhyreSet {
    pub settings: GenSettings,
    pub samples: Vec<PhyreSample>,
}

/// Task indices of the split, in fold order.
/// Train/dev/test task ids of one fold.
#[derive(Debug, Clone, PartialEq, Eq, Deserialize)]
pub struct Fold {
    pub train: Vec<String>,
    pub dev: Vec<String>,
    pub test: Vec<String>,
}

/// Fold 0 of an eval setup: `"ball_within_template"` or `"ball_cross_template"` (PHYRE's
/// folds, shipped in `assets/phyre/`).
pub fn fold0(setup: &str) -> Result<Fold, SimError> {
    #[derive(Deserialize)]
    struct Folds {
        ball_within_template: Fold,
        ball_cross_template: Fold,
    }
    let bad = |e: serde_json::Error| SimError::BadTaskFile(format!("folds_fold0.json: {e}"));
    let folds: Folds =
        serde_json::from_str(include_str!("../../assets/phyre/folds_fold0.json")).map_err(bad)?;
    match setup {
        "ball_within_template" => Ok(folds.ball_within_template),
        "ball_cross_template" => Ok(folds.ball_cross_template),
        _ => Err(SimError::BadArgument(format!(
            "unknown eval setup {setup:?}"
        ))),
    }
}

/// The paper's name of a setup: PHYRE-W (within-template) or PHYRE-C (cross-template).
pub fn setup_label(setup: &str) -> &'static str {
    if setup.contains("cross") {
        "PHYRE-C"
    } else {
        "PHYRE-W"
    }
}

pub fn split_tasks(setup: &str, split: &str) -> Result<Vec<usize>, SimError> {
    let fold = fold0(setup)?;
    let ids = match split {
        "train" => fold.train,
        "dev" => fold.dev,
        "test" => fold.test,
        other => {
            return Err(SimError::BadArgument(format!(
                "unknown split {other:?} (train, dev or test)"
            )))
        }
    };
    let tasks = load_tasks()?;
    ids.iter()
        .map(|id| {
            tasks.get(id)?;
            Ok(tasks.iter().position(|t| &t.task_id == id).unwrap_or(0))
        })
        .collect()
}

/// The candidate actions of one task, in a seeded order.
fn candidate_order(seed: u64, task: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..default_actions().len()).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ (task as u64).wrapping_mul(0x9E37_79B9_7F4A));
    order.shuffle(&mut rng);
    order
}

/// Simulates one action and keeps a frame per second; `None` for an invalid action.
pub fn simulate_sample(
    task_index: usize,
    task: &PhyreTask,
    action: Action,
    frames: usize,
) -> Result<Option<PhyreSample>, SimError> {
    let out = simulate(task, Some(action), FPS, true)?;
    if out.status == Status::InvalidInput || out.frames.is_empty() {
        return Ok(None);
    }
    let mut kept: Vec<Vec<[f32; 3]>> = out
        .frames
        .iter()
        .take(frames)
        .map(|f| {
            f.bodies
                .iter()
                .map(|b| [b.x as f32, b.y as f32, b.angle as f32])
                .collect()
        })
        .collect();
    while kept.len() < frames {
        let last = kept[kept.len() - 1].clone();
        kept.push(last);
    }
    Ok(Some(PhyreSample {
        task: task_index,
        action,
        solved: out.status == Status::Solved,
        frames: kept,
    }))
}

/// The samples of one task: up to `solved_per_task` solved actions among the first `attempts`
/// valid candidates, and as many unsolved ones (at least one, so every task is seen).
pub fn task_samples(s: &GenSettings, task_index: usize) -> Result<Vec<PhyreSample>, SimError> {
    let tasks = load_tasks()?;
    let task = &tasks.tasks[task_index];
    let actions = default_actions();
    let (mut solved, mut unsolved) = (Vec::new(), Vec::new());
    let mut tried = 0;
    for i in candidate_order(s.seed, task_index) {
        if tried >= s.attempts || solved.len() >= s.solved_per_task {
            break;
        }
        if place_ball(task, actions[i])?.is_err() {
            continue;
        }
        tried += 1;
        if let Some(x) = simulate_sample(task_index, task, actions[i], s.frames)? {
            if x.solved {
                solved.push(x);
            } else if unsolved.len() < s.solved_per_task {
                unsolved.push(x);
            }
        }
    }
    unsolved.truncate(solved.len().max(1));
    solved.extend(unsolved);
    Ok(solved)
}

const MAGIC: &[u8; 8] = b"RPINPHY1";
const END: u32 = u32::MAX;

fn encode_block(task: usize, samples: &[PhyreSample]) -> Vec<u8> {
    let mut p = Vec::new();
    for x in samples {
        for v in [x.action.x, x.action.y, x.action.r] {
            p.extend(v.to_le_bytes());
        }
        p.push(x.solved as u8);
        p.extend((x.frames.len() as u16).to_le_bytes());
        p.extend((x.frames[0].len() as u16).to_le_bytes());
        for f in &x.frames {
            for b in f {
                for v in b {
                    p.extend(v.to_le_bytes());
                }
            }
        }
    }
    let mut out = Vec::with_capacity(p.len() + 20);
    out.extend((task as u32).to_le_bytes());
    out.extend((samples.len() as u32).to_le_bytes());
    out.extend((p.len() as u32).to_le_bytes());
    out.extend(crate::hash::fnv1a64(&p).to_le_bytes());
    out.extend(p);
    out
}

fn decode_payload(task: usize, n: usize, p: &[u8]) -> Option<Vec<PhyreSample>> {
    let mut r = crate::bytes::Reader::new(p);
    let mut out = Vec::with_capacity(n);
    for _ in 0..n {
        let action = Action::new(r.f32()?, r.f32()?, r.f32()?);
        let solved = r.take(1)?[0] != 0;
        let (nf, nb) = (r.u16()? as usize, r.u16()? as usize);
        let mut frames = Vec::with_capacity(nf);
        for _ in 0..nf {
            let mut f = Vec::with_capacity(nb);
            for _ in 0..nb {
                f.push([r.f32()?, r.f32()?, r.f32()?]);
            }
            frames.push(f);
        }
        out.push(PhyreSample {
            task,
            action,
            solved,
            frames,
        });
    }
    (r.pos() == p.len()).then_some(out)
}

/// What a cache file holds: its settings, the complete task blocks, where the valid part ends,
/// and whether generation finished.
struct Parsed {
    settings: Option<GenSettings>,
    samples: Vec<PhyreSample>,
    done_tasks: usize,
    valid_len: usize,
    complete: bool,
}

fn parse(bytes: &[u8]) -> Parsed {
    let mut p = Parsed {
        settings: None,
        samples: Vec::new(),
        done_tasks: 0,
        valid_len: 0,
        complete: false,
    };
    let mut r = crate::bytes::Reader::new(bytes);
    if r.take(8) != Some(&MAGIC[..]) {
        return p;
    }
    let Some(n) = r.u32() else { return p };
    let Some(json) = r.take(n as usize) else {
        return p;
    };
    let Ok(s) = serde_json::from_slice::<GenSettings>(json) else {
        return p;
    };
    p.settings = Some(s);
    p.valid_len = r.pos();
    while let Some(task) = r.u32() {
        if task == END {
            p.complete = r.pos() == bytes.len();
            if p.complete {
                p.valid_len = r.pos();
            }
            break;
        }
        let (Some(n), Some(len), Some(sum)) = (r.u32(), r.u32(), r.u64()) else {
            break;
        };
        let Some(payload) = r.take(len as usize) else {
            break;
        };
        if crate::hash::fnv1a64(payload) != sum {
            break;
        }
        let Some(samples) = decode_payload(task as usize, n as usize, payload) else {
            break;
        };
        p.samples.extend(samples);
        p.done_tasks += 1;
        p.valid_len = r.pos();
    }
    p
}

impl PhyreSet {
    /// Loads the cache at `path`, generating what is missing. A cache written with other
    /// settings is regenerated; a truncated or corrupt one is cut back to its last intact task
    /// and generation resumes from there. `progress(done, total)` is called after each task.
    pub fn load_or_generate(
        path: &Path,
        s: &GenSettings,
        mut progress: impl FnMut(usize, usize),
    ) -> Result<Self, SimError> {
        let io = |e: std::io::Error| SimError::BadArgument(format!("{}: {e}", path.display()));
        let tasks = split_tasks(&s.setup, &s.split)?;
        let tasks: Vec<usize> = if s.max_tasks > 0 {
            tasks.into_iter().take(s.max_tasks).collect()
        } else {
            tasks
        };
        let mut bytes = Vec::new();
        if path.exists() {
            std::fs::File::open(path)
                .and_then(|mut f| f.read_to_end(&mut bytes))
                .map_err(io)?;
        }
        let mut parsed = parse(&bytes);
        if parsed.settings.as_ref() != Some(s) {
            let json = serde_json::to_vec(s).map_err(|e| SimError::BadArgument(e.to_string()))?;
            bytes = MAGIC.to_vec();
            bytes.extend((json.len() as u32).to_le_bytes());
            bytes.extend(json);
            std::fs::write(path, &bytes).map_err(io)?;
            parsed = parse(&bytes);
        } else if !parsed.complete && parsed.valid_len < bytes.len() {
            let f = std::fs::OpenOptions::new()
                .write(true)
                .open(path)
                .map_err(io)?;
            f.set_len(parsed.valid_len as u64).map_err(io)?;
        }
        if !parsed.complete {
            let mut f = std::fs::OpenOptions::new()
                .append(true)
                .open(path)
                .map_err(io)?;
            let start = parsed.done_tasks.min(tasks.len());
            // A few tasks at a time across the cores; blocks are written in task order.
            for chunk in tasks[start..].chunks(8) {
                let blocks: Vec<Result<Vec<PhyreSample>, SimError>> = {
                    use rayon::prelude::*;
                    chunk.par_iter().map(|&t| task_samples(s, t)).collect()
                };
                for (&t, b) in chunk.iter().zip(blocks) {
                    let b = b?;
                    f.write_all(&encode_block(t, &b)).map_err(io)?;
                    parsed.samples.extend(b);
                    parsed.done_tasks += 1;
                }
                f.flush().map_err(io)?;
                progress(parsed.done_tasks, tasks.len());
            }
            f.write_all(&END.to_le_bytes()).map_err(io)?;
            f.sync_all().map_err(io)?;
        }
        Ok(PhyreSet {
            settings: s.clone(),
            samples: parsed.samples,
        })
    }

    pub fn solved_fraction(&self) -> f64 {
        let n = self.samples.iter().filter(|x| x.solved).count();
        n as f64 / self.samples.len().max(1) as f64
    }
}

/// The bodies of `sample` posed as in its second `k`.
fn posed(
    task: &PhyreTask,
    sample: &PhyreSample,
    k: usize,
) -> Result<Vec<crate::sim::phyre::Body>, SimError> {
    let ball = place_ball(task, sample.action)?.ok();
    let frame = Frame {
        step_index: k * FPS,
        bodies: sample.frames[k]
            .iter()
            .map(|p| BodyState {
                x: p[0] as f64,
                y: p[1] as f64,
                angle: p[2] as f64,
            })
            .collect(),
    };
    Ok(pose_bodies(&scene_with_ball(task, ball), &frame))
}

/// A batch of samples: the first second as input, the next `t` as box, mask and label targets.
/// Objects beyond `objects` are dropped; missing ones are padded and marked invalid.
pub fn fill_batch(
    samples: &[&PhyreSample],
    t: usize,
    objects: usize,
) -> Result<HostBatch, SimError> {
    let tasks = load_tasks()?;
    let m2 = MASK_SIZE * MASK_SIZE;
    let mut b = HostBatch {
        batch: samples.len(),
        k: 1,
        t,
        objects,
        height: MODEL_SIZE,
        width: MODEL_SIZE,
        ..Default::default()
    };
    for x in samples {
        if x.frames.len() < t + 1 {
            return Err(SimError::BadArgument(format!(
                "a sample has {} seconds, {} needed",
                x.frames.len(),
                t + 1
            )));
        }
        let task = &tasks.tasks[x.task];
        for k in 0..=t {
            let bodies = posed(task, x, k)?;
            let objs = rpin_objects(&bodies);
            if k == 0 {
                b.images.extend(model_input(&bodies));
                let (boxes, valid) = rpin_inputs(&objs, objects);
                b.boxes.extend(boxes);
                b.valid.extend(valid);
                continue;
            }
            for o in 0..objects {
                let obj = objs.get(o);
                b.targets
                    .extend(obj.map_or([0.0; 4], |o| o.box_xcycwh_normalised()));
                match obj {
                    Some(o) => b.masks.extend(o.mask.iter().map(|&v| v as f32)),
                    None => b.masks.extend(std::iter::repeat_n(0.0, m2)),
                }
            }
        }
        b.labels.push(if x.solved { 1.0 } else { 0.0 });
    }
    Ok(b)
}

/// The bodies of a task as `rpin render phyre` draws them: the initial scene (with the red ball
/// of `action`, if any), or the scene at 1 fps frame `frame` of the action's simulation.
pub fn task_frame_bodies(
    task_id: &str,
    action: Option<crate::sim::phyre::Action>,
    frame: Option<usize>,
) -> Result<Vec<crate::sim::phyre::Body>, crate::sim::SimError> {
    use crate::sim::phyre as ph;
    let tasks = ph::load_tasks()?;
    let task = tasks.get(task_id)?;
    let bodies = match frame {
        None => {
            let ball = match action {
                None => None,
                Some(a) => match ph::place_ball(task, a)? {
                    Ok(b) => Some(b),
                    Err(why) => {
                        return Err(crate::sim::SimError::InvalidAction(format!(
                            "action is INVALID_INPUT for {task_id}: {why}"
                        )))
                    }
                },
            };
            ph::scene_with_ball(task, ball)
        }
        Some(k) => {
            let o = ph::simulate(task, action, 60, true)?;
            if o.status == ph::Status::InvalidInput {
                return Err(crate::sim::SimError::InvalidAction(format!(
                    "action is INVALID_INPUT for {task_id}"
                )));
            }
            o.posed_bodies(task, k)?
        }
    };
    Ok(bodies)
}
