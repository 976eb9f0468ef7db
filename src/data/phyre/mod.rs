//! PHYRE samples as `tools/gen_phyre.py` builds them: simulations of candidate actions on a
//! fold's tasks, balanced between solved and unsolved, at 1 fps. The network sees the first
//! frame (128x128) and learns the boxes and 21x21 masks of the dynamic objects over the next T
//! seconds, and whether the action solves the task.
//!
//! The on-disk cache keeps only what simulation costs: each sample's action, verdict and body
//! poses per second (about 1 KB). Images, boxes and masks are rendered from the poses when a
//! batch is built, off the training thread.

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::HostBatch;
use crate::render::phyre::{
    model_box_to_scene, model_input, predicted_box_to_scene, rpin_inputs, rpin_objects, MASK_SIZE,
    MODEL_SIZE,
};
use crate::sim::phyre::{
    default_actions, load_tasks, place_ball, pose_bodies, scene_with_ball, simulate, Action,
    BodyState, Color, Frame, PhyreTask, Status, TaskSet, UserBall, FPS, SCENE_SIZE,
};
use crate::sim::SimError;

/// Solved training samples per task unless a run asks for more.
pub const DEFAULT_SOLVED_PER_TASK: usize = 4;

/// Valid candidates searched per solved sample wanted.
const ATTEMPTS_PER_SAMPLE: usize = 25;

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
    /// The sandbox's [`SANDBOX_REVISION`](crate::sim::phyre::world::SANDBOX_REVISION): samples
    /// simulated by an older sandbox are simulated again.
    pub sandbox: u32,
}

impl GenSettings {
    /// The cache file's name for these settings (sets with other sample counts per task live
    /// beside the default ones rather than replacing them).
    pub fn file_name(&self) -> String {
        let per_task = match self.solved_per_task {
            DEFAULT_SOLVED_PER_TASK => String::new(),
            n => format!("-{n}pt"),
        };
        format!(
            "phyre-{}-{}-{}t-{}s{per_task}.bin",
            self.setup, self.split, self.max_tasks, self.frames
        )
    }

    /// Up to `n` solved and `n` unsolved samples per task, searched among `25 n` valid
    /// candidates (the default 4 among 100).
    pub fn set_samples_per_task(&mut self, n: usize) {
        self.solved_per_task = n;
        self.attempts = ATTEMPTS_PER_SAMPLE * n;
    }

    pub fn new(setup: &str, split: &str, frames: usize) -> Self {
        GenSettings {
            setup: setup.into(),
            split: split.into(),
            max_tasks: 0,
            frames,
            solved_per_task: DEFAULT_SOLVED_PER_TASK,
            attempts: ATTEMPTS_PER_SAMPLE * DEFAULT_SOLVED_PER_TASK,
            seed: 0,
            sandbox: crate::sim::phyre::world::SANDBOX_REVISION,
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
    let folds: Folds = serde_json::from_str(include_str!("../../../assets/phyre/folds_fold0.json"))
        .map_err(bad)?;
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

#[cfg(feature = "native")]
mod cache;

impl PhyreSet {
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

/// One template of the task catalogue.
#[derive(Serialize)]
pub struct TemplateInfo<'a> {
    pub id: &'a str,
    pub description: &'a str,
    pub tasks: Vec<&'a str>,
}

/// Every task of `set` by template, and the scene size, for choosing one.
#[derive(Serialize)]
pub struct Catalogue<'a> {
    pub templates: Vec<TemplateInfo<'a>>,
    pub size: usize,
}

pub fn catalogue(set: &TaskSet) -> Catalogue<'_> {
    let templates = set
        .templates
        .iter()
        .map(|t| TemplateInfo {
            id: &t.id,
            description: &t.description,
            tasks: set
                .template_tasks(&t.id)
                .map(|x| x.task_id.as_str())
                .collect(),
        })
        .collect();
    Catalogue {
        templates,
        size: SCENE_SIZE,
    }
}

/// One task for drawing: its bodies (shapes in body coordinates) and goal, the scene size and
/// the red ball's colour.
#[derive(Serialize)]
pub struct SceneView<'a> {
    #[serde(flatten)]
    pub task: &'a PhyreTask,
    pub size: usize,
    pub red: Color,
}

impl<'a> SceneView<'a> {
    pub fn of(task: &'a PhyreTask) -> Self {
        SceneView {
            task,
            size: SCENE_SIZE,
            red: Color::Red,
        }
    }
}

/// Where an action puts the red ball, or why PHYRE refuses it.
#[derive(Serialize)]
pub struct Placement {
    pub valid: bool,
    pub ball: Option<UserBall>,
    pub reason: Option<String>,
}

pub fn placement(task: &PhyreTask, action: Action) -> Result<Placement, SimError> {
    let placed = place_ball(task, action)?;
    Ok(Placement {
        valid: placed.is_ok(),
        ball: placed.as_ref().ok().copied(),
        reason: placed.err().map(|why| why.to_string()),
    })
}

/// An action's simulation for drawing beside the model's prediction.
#[derive(Debug, Default, Serialize)]
pub struct Rollout {
    pub status: String,
    /// Why PHYRE refuses the action, when it does.
    pub reason: Option<String>,
    pub ball: Option<UserBall>,
    pub steps: usize,
    pub stride: usize,
    /// `[x, y, angle]` per body, one frame per `stride` steps (frame 0: after one step).
    pub frames: Vec<Vec<f64>>,
    /// Body index of each RPIN object.
    pub objects: Vec<usize>,
    /// RPIN's boxes `[x1, y1, x2, y2]` per object in scene pixels at 1 fps.
    pub boxes: Vec<Vec<[f32; 4]>>,
}

/// Simulates `action`, recording a frame every `stride` steps (`stride` divides [`FPS`]).
pub fn rollout(task: &PhyreTask, action: Action, stride: usize) -> Result<Rollout, SimError> {
    if stride == 0 || !FPS.is_multiple_of(stride) {
        return Err(SimError::BadArgument(format!(
            "stride must divide {FPS}, got {stride}"
        )));
    }
    if let Err(why) = place_ball(task, action)? {
        return Ok(Rollout {
            status: Status::InvalidInput.to_string(),
            reason: Some(why.to_string()),
            stride,
            ..Default::default()
        });
    }
    let out = simulate(task, Some(action), stride, true)?;
    let (mut objects, mut boxes) = (Vec::new(), Vec::new());
    for k in (0..out.frames.len()).step_by(FPS / stride) {
        let objs = rpin_objects(&out.posed_bodies(task, k)?);
        objects = objs.iter().map(|o| o.body_index).collect();
        boxes.push(
            objs.iter()
                .map(|o| model_box_to_scene(o.box_xyxy))
                .collect(),
        );
    }
    let frames = out
        .frames
        .iter()
        .map(|f| f.bodies.iter().flat_map(|b| [b.x, b.y, b.angle]).collect())
        .collect();
    Ok(Rollout {
        status: out.status.to_string(),
        reason: None,
        ball: out.user_ball,
        steps: out.steps_simulated,
        stride,
        frames,
        objects,
        boxes,
    })
}

/// A PHYRE prediction for drawing, its padding removed.
#[derive(Debug, Serialize)]
pub struct ScenePrediction {
    /// The success probability, or NaN without a classifier.
    pub score: f32,
    pub objects: usize,
    /// Side of each object's predicted mask (0: the model predicts none).
    pub mask_size: usize,
    /// `steps` x objects x `[x1, y1, x2, y2]` in scene pixels, y up.
    #[serde(skip)]
    pub boxes: Vec<f32>,
    /// `steps` x objects x `mask_size`^2 probabilities, row 0 at the box's bottom.
    #[serde(skip)]
    pub masks: Vec<f32>,
}

impl ScenePrediction {
    /// From the model's flat outputs for one sample: `boxes` `[T, O, 4]` normalised
    /// `(xc, yc, w, h)`, `masks` `[T, O, M, M]` if predicted, and its score if classified.
    pub fn new(
        boxes: &[f32],
        masks: Option<&[f32]>,
        score: Option<f32>,
        steps: usize,
        objects: usize,
        mask_size: usize,
    ) -> Self {
        let boxes = crate::data::unpad_objects(boxes, steps, objects, 4)
            .chunks_exact(4)
            .flat_map(|b| predicted_box_to_scene([b[0], b[1], b[2], b[3]]))
            .collect();
        let per = mask_size * mask_size;
        let masks = masks.map_or_else(Vec::new, |m| {
            crate::data::unpad_objects(m, steps, objects, per)
        });
        let mask_size = if masks.is_empty() { 0 } else { mask_size };
        ScenePrediction {
            score: score.unwrap_or(f32::NAN),
            objects,
            mask_size,
            boxes,
            masks,
        }
    }
}
