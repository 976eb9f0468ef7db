//! The page's wasm surface: checks what JavaScript passes, calls [`crate::sim`],
//! [`crate::render`], [`crate::data`], [`crate::model`] and [`crate::plan`], and returns
//! serde-derived results (through serde-wasm-bindgen) or flat `Float32Array`s. Every failure
//! comes back as an `Error` with a message, so nothing below can panic on the page's input.
//!
//! Flat layouts (all `f32`, pixels of the 64x64 table, `[x, y]` per ball):
//! * a state is `[x0, y0, x1, y1, ...]` (one pair per ball);
//! * a video is `frames` states back to back;
//! * a SimB prediction is `steps` states back to back (box centres).

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::rc::Rc;

use burn::tensor::{Device, Tensor};
use js_sys::{Float32Array, Promise, Uint8ClampedArray};
use serde::Serialize;
use wasm_bindgen::prelude::*;

use crate::data::phyre::{catalogue, placement, rollout, ScenePrediction, SceneView};
use crate::data::simb::table_scene;
use crate::model::{weights, Rpin, RpinConfig};
use crate::plan::{Attempt, ShotGoal, ShotPlanner, TaskSolver};
use crate::render::render_simb;
use crate::sim::phyre::{self as phyre, Action, PhyreTask};
use crate::sim::simb::{self, SimbConfig};

/// Fewest and most balls the page's SimB table takes.
pub const MIN_BALLS: usize = 2;
pub const MAX_BALLS: usize = 8;
/// Most frames one call simulates, and most steps one prediction rolls out.
pub const MAX_FRAMES: usize = 1000;
pub const MAX_STEPS: usize = 200;

fn err(msg: impl std::fmt::Display) -> JsValue {
    js_sys::Error::new(&msg.to_string()).into()
}

fn to_js<T: Serialize>(value: &T) -> Result<JsValue, JsValue> {
    value
        .serialize(&serde_wasm_bindgen::Serializer::json_compatible())
        .map_err(err)
}

thread_local! {
    static PANIC_LISTENER: RefCell<Option<js_sys::Function>> = const { RefCell::new(None) };
}

/// Runs when the module is instantiated: panics go to the console and to the listener.
#[wasm_bindgen(start)]
pub fn start() {
    std::panic::set_hook(Box::new(|info| {
        console_error_panic_hook::hook(info);
        let msg = info.to_string();
        PANIC_LISTENER.with(|l| {
            if let Some(f) = l.borrow().as_ref() {
                let _ = f.call1(&JsValue::NULL, &JsValue::from_str(&msg));
            }
        });
    }));
}

/// Registers `f(message)`, called on any panic (the module is unusable afterwards).
#[wasm_bindgen(js_name = setPanicListener)]
pub fn set_panic_listener(f: js_sys::Function) {
    PANIC_LISTENER.with(|l| *l.borrow_mut() = Some(f));
}

/// Crate version.
#[wasm_bindgen]
pub fn version() -> String {
    env!("CARGO_PKG_VERSION").into()
}

/// Whether this build uses wasm SIMD128.
#[wasm_bindgen(js_name = simdEnabled)]
pub fn simd_enabled() -> bool {
    cfg!(target_feature = "simd128")
}

/// Whether this build carries the CPU backend (the WebGPU package does not).
#[wasm_bindgen(js_name = hasCpu)]
pub fn has_cpu() -> bool {
    cfg!(feature = "web")
}

#[cfg(feature = "web")]
fn cpu_device() -> Result<Device, JsValue> {
    Ok(Device::flex())
}

#[cfg(not(feature = "web"))]
fn cpu_device() -> Result<Device, JsValue> {
    Err(err(
        "this package has no CPU backend (the page loads it from pkg/)",
    ))
}

/// Whether this build carries the WebGPU backend.
#[wasm_bindgen(js_name = hasWebgpu)]
pub fn has_webgpu() -> bool {
    cfg!(feature = "webgpu")
}

// ---------------------------------------------------------------------------------------------
// SimB.

fn simb_cfg(balls: usize, frames: usize) -> Result<SimbConfig, JsValue> {
    if !(MIN_BALLS..=MAX_BALLS).contains(&balls) {
        return Err(err(format!(
            "the table takes {MIN_BALLS} to {MAX_BALLS} balls, {balls} asked for"
        )));
    }
    if frames == 0 || frames > MAX_FRAMES {
        return Err(err(format!(
            "frames must be in 1..={MAX_FRAMES}, got {frames}"
        )));
    }
    let mut cfg = SimbConfig::with_balls(balls);
    cfg.frames = frames;
    Ok(cfg)
}

fn check_steps(steps: usize) -> Result<(), JsValue> {
    if steps == 0 || steps > MAX_STEPS {
        return Err(err(format!(
            "steps must be in 1..={MAX_STEPS}, got {steps}"
        )));
    }
    Ok(())
}

fn pairs(flat: &[f32], balls: usize, what: &str) -> Result<Vec<[f32; 2]>, JsValue> {
    simb::ball_pairs(flat, balls, what).map_err(err)
}

/// A random SimB table as the paper draws it (`data::simb::TableScene`).
#[wasm_bindgen(js_name = simbScene)]
pub fn simb_scene(balls: usize, seed: u32) -> Result<JsValue, JsValue> {
    to_js(&table_scene(&simb_cfg(balls, 1)?, seed as u64).map_err(err)?)
}

/// Simulates `frames` frames (frame 0 = the start) from flat positions and velocities; returns
/// the flat video.
#[wasm_bindgen(js_name = simbSimulate)]
pub fn simb_simulate(
    positions: &[f32],
    velocities: &[f32],
    frames: usize,
) -> Result<Float32Array, JsValue> {
    let balls = positions.len() / 2;
    let cfg = simb_cfg(balls, frames)?;
    let p = pairs(positions, balls, "positions")?;
    let v = pairs(velocities, balls, "velocities")?;
    let video = simb::simulate(&cfg, &p, &v).map_err(err)?;
    Ok(Float32Array::from(video.flat_positions().as_slice()))
}

/// The model's view of one state: the 64x64 frame as RGBA bytes (for an `ImageData`).
#[wasm_bindgen(js_name = simbFrameRgba)]
pub fn simb_frame_rgba(positions: &[f32]) -> Result<Uint8ClampedArray, JsValue> {
    let balls = positions.len() / 2;
    let cfg = simb_cfg(balls, 1)?;
    let rgb = render_simb(&cfg, &pairs(positions, balls, "positions")?);
    Ok(Uint8ClampedArray::from(
        crate::render::rgb_to_rgba(&rgb).as_slice(),
    ))
}

/// FNV-1a hash (hex) of the video generated from `seed` with `balls` balls and the paper's
/// 100 frames: equal on every platform.
#[wasm_bindgen(js_name = simbTrajectoryHash)]
pub fn simb_trajectory_hash(balls: usize, seed: u32) -> Result<String, JsValue> {
    let cfg = simb_cfg(balls, 100)?;
    let video = simb::generate(&cfg, seed as u64).map_err(err)?;
    Ok(format!("{:016x}", simb::trajectory_hash(&video)))
}

// ---------------------------------------------------------------------------------------------
// PHYRE (ball tier). Scene coordinates: pixels of the 256x256 scene, y up, as the sandbox.

fn phyre_task(task_id: &str) -> Result<&'static PhyreTask, JsValue> {
    phyre::load_tasks().map_err(err)?.get(task_id).map_err(err)
}

fn phyre_action(x: f32, y: f32, r: f32) -> Result<Action, JsValue> {
    if !(x.is_finite() && y.is_finite() && r.is_finite()) {
        return Err(err(format!("action ({x}, {y}, {r}) is not finite")));
    }
    Ok(Action::new(x, y, r))
}

/// Every ball-tier task, by template.
#[wasm_bindgen(js_name = phyreTasks)]
pub fn phyre_tasks() -> Result<JsValue, JsValue> {
    to_js(&catalogue(phyre::load_tasks().map_err(err)?))
}

/// One task for drawing (`data::phyre::SceneView`).
#[wasm_bindgen(js_name = phyreScene)]
pub fn phyre_scene(task_id: &str) -> Result<JsValue, JsValue> {
    to_js(&SceneView::of(phyre_task(task_id)?))
}

/// A task's initial scene as PHYRE draws it (256x256, upright), RGBA bytes for an `ImageData`.
#[wasm_bindgen(js_name = phyreThumbnail)]
pub fn phyre_thumbnail(task_id: &str) -> Result<Uint8ClampedArray, JsValue> {
    let t = phyre_task(task_id)?;
    let rgb = crate::render::phyre::render_scene(&phyre::scene_with_ball(t, None));
    Ok(Uint8ClampedArray::from(
        crate::render::rgb_to_rgba(&rgb).as_slice(),
    ))
}

/// Where an action (`x`, `y`, `r` in [0, 1]) puts the red ball, or why it cannot go there.
#[wasm_bindgen(js_name = phyreBall)]
pub fn phyre_ball(task_id: &str, x: f32, y: f32, r: f32) -> Result<JsValue, JsValue> {
    let t = phyre_task(task_id)?;
    to_js(&placement(t, phyre_action(x, y, r)?).map_err(err)?)
}

/// Simulates an action, recording a frame every `stride` steps (`data::phyre::Rollout`).
#[wasm_bindgen(js_name = phyreSimulate)]
pub fn phyre_simulate(
    task_id: &str,
    x: f32,
    y: f32,
    r: f32,
    stride: usize,
) -> Result<JsValue, JsValue> {
    let t = phyre_task(task_id)?;
    to_js(&rollout(t, phyre_action(x, y, r)?, stride).map_err(err)?)
}

// ---------------------------------------------------------------------------------------------
// Models.

struct Inner {
    model: Rpin,
    backend: &'static str,
}

/// A loaded RPIN model on one backend.
#[wasm_bindgen]
pub struct Model {
    inner: Rc<Inner>,
}

fn load(bytes: &[u8], preset: &str, device: &Device) -> Result<Rpin, JsValue> {
    let want = match preset {
        "" => None,
        name => Some(RpinConfig::preset(name).map_err(err)?),
    };
    if bytes.is_empty() {
        return Err(err("the weights file is empty"));
    }
    weights::load_bytes(bytes, want.as_ref(), device).map_err(err)
}

thread_local! {
    #[cfg(feature = "webgpu")]
    static WEBGPU: RefCell<Option<Device>> = const { RefCell::new(None) };
}

#[cfg(feature = "webgpu")]
async fn webgpu_device() -> Result<Device, JsValue> {
    if let Some(d) = WEBGPU.with(|w| w.borrow().clone()) {
        return Ok(d);
    }
    // wgpu expects `navigator.gpu`; ask for it only where it exists (not in Node, say).
    let global = js_sys::global();
    let gpu = js_sys::Reflect::get(&global, &"navigator".into())
        .ok()
        .filter(|n| n.is_object())
        .and_then(|n| js_sys::Reflect::get(&n, &"gpu".into()).ok())
        .filter(|g| g.is_object());
    if gpu.is_none() {
        return Err(err(
            "this browser offers no WebGPU (navigator.gpu is missing)",
        ));
    }
    let device = Device::wgpu_options()
        .init_async()
        .await
        .map_err(|e| err(format!("WebGPU: {e}")))?;
    WEBGPU.with(|w| *w.borrow_mut() = Some(device.clone()));
    Ok(device)
}

/// A tensor's values on the host, read without blocking (WebGPU maps its buffers
/// asynchronously).
async fn host<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>, JsValue> {
    let v = t
        .into_data_async()
        .await
        .map_err(|e| err(format!("reading the prediction failed: {e:?}")))?
        .convert::<f32>()
        .try_into_vec::<f32>()
        .map_err(|e| err(format!("the prediction has an unexpected type: {e:?}")))?;
    match v.iter().find(|x| !x.is_finite()) {
        Some(bad) => Err(err(format!("the model produced {bad}"))),
        None => Ok(v),
    }
}

impl Model {
    fn on(model: Rpin, backend: &'static str) -> Self {
        Model {
            inner: Rc::new(Inner { model, backend }),
        }
    }
}

#[wasm_bindgen]
impl Model {
    /// Loads an rpin weights file (`preset`, e.g. "simb", must match the stored config; empty
    /// accepts any) onto the CPU backend.
    #[wasm_bindgen(js_name = loadCpu)]
    pub fn load_cpu(bytes: &[u8], preset: &str) -> Result<Model, JsValue> {
        Ok(Model::on(load(bytes, preset, &cpu_device()?)?, "cpu"))
    }

    /// Loads the weights onto the WebGPU backend (the adapter is requested on first use).
    #[wasm_bindgen(js_name = loadWebgpu)]
    pub async fn load_webgpu(bytes: Vec<u8>, preset: String) -> Result<Model, JsValue> {
        #[cfg(feature = "webgpu")]
        {
            let device = webgpu_device().await?;
            Ok(Model::on(load(&bytes, &preset, &device)?, "webgpu"))
        }
        #[cfg(not(feature = "webgpu"))]
        {
            let _ = (bytes, preset);
            Err(err("this build has no WebGPU backend"))
        }
    }

    /// "cpu" or "webgpu".
    #[wasm_bindgen(getter)]
    pub fn backend(&self) -> String {
        self.inner.backend.into()
    }

    /// The model config.
    #[wasm_bindgen(getter)]
    pub fn config(&self) -> Result<JsValue, JsValue> {
        to_js(&self.inner.model.cfg)
    }

    /// History frames the model reads (k).
    #[wasm_bindgen(getter, js_name = historyFrames)]
    pub fn history_frames(&self) -> usize {
        self.inner.model.cfg.input_size
    }

    /// Predicts a SimB rollout. `history` holds k flat states (k = `historyFrames`, each of
    /// `balls` balls); resolves to `steps` flat states of predicted box centres (pixels).
    #[wasm_bindgen(js_name = predictSimb)]
    pub fn predict_simb(&self, history: &[f32], balls: usize, steps: usize) -> Promise {
        let inner = self.inner.clone();
        let queued = simb_forward(&inner.model, history, balls, steps);
        wasm_bindgen_futures::future_to_promise(async move {
            let (boxes, cfg) = queued?;
            let centres = crate::data::simb::box_centres_px(&host(boxes).await?, &cfg);
            drop(inner);
            Ok(Float32Array::from(centres.as_slice()).into())
        })
    }

    /// Predicts a PHYRE rollout for an action; resolves to `{boxes, masks, score, objects,
    /// mask_size}`: `boxes` `steps` x objects x `[x1, y1, x2, y2]` in scene pixels, y up,
    /// objects in `phyreSimulate` order; `masks` `steps` x objects x `mask_size`^2
    /// probabilities, row 0 at the box's bottom (empty without a mask head); `score` the
    /// success probability (NaN without a classifier).
    #[wasm_bindgen(js_name = predictPhyre)]
    pub fn predict_phyre(&self, task_id: &str, x: f32, y: f32, r: f32, steps: usize) -> Promise {
        let inner = self.inner.clone();
        let queued = phyre_forward(&inner.model, task_id, x, y, r, steps);
        wasm_bindgen_futures::future_to_promise(async move {
            let (out, objects) = queued?;
            let boxes = host(out.boxes).await?;
            let masks = match out.masks {
                Some(m) => Some(host(m).await?),
                None => None,
            };
            let score = match out.score {
                Some(s) => host(s).await?.first().copied(),
                None => None,
            };
            let mask_size = inner.model.cfg.mask_size;
            drop(inner);
            let p =
                ScenePrediction::new(&boxes, masks.as_deref(), score, steps, objects, mask_size);
            let result = to_js(&p)?;
            js_sys::Reflect::set(&result, &"boxes".into(), &Float32Array::from(&p.boxes[..]))?;
            js_sys::Reflect::set(&result, &"masks".into(), &Float32Array::from(&p.masks[..]))?;
            Ok(result)
        })
    }
}

/// Checks a SimB input and queues the forward pass: `[1, T, O, 4]` boxes and the table.
fn simb_forward(
    model: &Rpin,
    history: &[f32],
    balls: usize,
    steps: usize,
) -> Result<(Tensor<4>, SimbConfig), JsValue> {
    let k = model.cfg.input_size;
    let cfg = simb_cfg(balls, 1)?;
    model
        .cfg
        .check_simb_input(cfg.width as usize, cfg.height as usize)
        .map_err(err)?;
    check_steps(steps)?;
    let states = crate::data::simb::flat_history(history, k, balls).map_err(err)?;
    let batch = crate::data::simb::history_batch(&cfg, states, &model.device()).map_err(err)?;
    let out = model.forward(&batch, steps, false, None).map_err(err)?;
    Ok((out.boxes, cfg))
}

/// Checks a PHYRE input and queues the forward pass: `(boxes [1, T, O, 4], score, objects)`.
fn phyre_forward(
    model: &Rpin,
    task_id: &str,
    x: f32,
    y: f32,
    r: f32,
    steps: usize,
) -> Result<(crate::model::Outputs, usize), JsValue> {
    check_steps(steps)?;
    let t = phyre_task(task_id)?;
    let (batch, objects) =
        crate::plan::action_inputs(model, t, phyre_action(x, y, r)?).map_err(err)?;
    let out = model.forward(&batch, steps, false, None).map_err(err)?;
    Ok((out, objects))
}

/// "Solve with the model" on one task, a step at a time so that the page can show progress and
/// stop between calls: the library's planning loop ([`TaskSolver`]).
#[wasm_bindgen]
pub struct PhyreSolver {
    model: Rc<Inner>,
    solver: TaskSolver,
}

#[wasm_bindgen]
impl PhyreSolver {
    /// The first `candidates` valid actions of PHYRE's default set on the task, to be scored by
    /// `model`'s success classifier.
    #[wasm_bindgen(constructor)]
    pub fn new(model: &Model, task_id: &str, candidates: usize) -> Result<PhyreSolver, JsValue> {
        model.inner.model.cfg.check_classifier().map_err(err)?;
        let solver = TaskSolver::new(phyre_task(task_id)?, candidates).map_err(err)?;
        Ok(PhyreSolver {
            model: model.inner.clone(),
            solver,
        })
    }

    /// The candidates, flat `[x, y, r, ball x, ball y, ball radius]` (the action in [0, 1], the
    /// ball in scene pixels).
    pub fn candidates(&self) -> Float32Array {
        Float32Array::from(self.solver.candidate_rows().as_slice())
    }

    /// Scores the next `batch` candidates; returns every score so far, in candidate order.
    #[wasm_bindgen(js_name = scoreNext)]
    pub fn score_next(&mut self, batch: usize) -> Result<Float32Array, JsValue> {
        let m = &self.model.model;
        self.solver.score_next(m, batch, &m.device()).map_err(err)?;
        Ok(Float32Array::from(self.solver.scores()))
    }

    /// Tries the next candidate in the classifier's ranking in the simulator: `{attempt,
    /// candidate, action, score, solved, auccess}`, or `undefined` once `attempts` are spent.
    #[wasm_bindgen(js_name = attemptNext)]
    pub fn attempt_next(&mut self, attempts: usize) -> Result<JsValue, JsValue> {
        match self.solver.attempt_next(attempts).map_err(err)? {
            Some(a) => to_js::<Attempt>(&a),
            None => Ok(JsValue::UNDEFINED),
        }
    }
}

/// "Plan a shot with the model" on one table, a batch of candidate strikes at a time: the
/// library's planner ([`ShotPlanner`]). Goals are [`ShotGoal`]s as plain objects.
#[wasm_bindgen]
pub struct SimbPlanner {
    model: Rc<Inner>,
    planner: ShotPlanner,
}

#[wasm_bindgen]
impl SimbPlanner {
    /// The 60 candidate strikes of ball `cue` on the table at flat `positions`.
    #[wasm_bindgen(constructor)]
    pub fn new(model: &Model, positions: &[f32], cue: usize) -> Result<SimbPlanner, JsValue> {
        let balls = positions.len() / 2;
        let cfg = simb_cfg(balls, 1)?;
        let m = &model.inner.model;
        m.cfg
            .check_simb_input(cfg.width as usize, cfg.height as usize)
            .map_err(err)?;
        let start = pairs(positions, balls, "positions")?;
        Ok(SimbPlanner {
            model: model.inner.clone(),
            planner: ShotPlanner::new(&cfg, &start, cue).map_err(err)?,
        })
    }

    /// Predicts the next `batch` candidates' rollouts; returns how many are predicted.
    #[wasm_bindgen(js_name = predictNext)]
    pub fn predict_next(&mut self, batch: usize) -> Result<usize, JsValue> {
        let m = &self.model.model;
        self.planner
            .predict_next(m, batch, &m.device())
            .map_err(err)
    }

    /// The candidate strikes, flat `[vx, vy]` each (px/frame).
    pub fn strikes(&self) -> Float32Array {
        Float32Array::from(self.planner.strikes().as_flattened())
    }

    /// Each predicted candidate's cost for `goal` by its predicted rollout, lower is better.
    pub fn costs(&self, goal: JsValue) -> Result<Float32Array, JsValue> {
        let goal = self.goal(goal)?;
        let costs: Vec<f32> = self
            .planner
            .costs(&goal)
            .map_err(err)?
            .iter()
            .map(|&c| c as f32)
            .collect();
        Ok(Float32Array::from(costs.as_slice()))
    }

    /// The best predicted candidate executed in the simulator: `{candidate, strike, measure,
    /// success}`, or `undefined` before any is predicted.
    pub fn best(&self, goal: JsValue) -> Result<JsValue, JsValue> {
        let goal = self.goal(goal)?;
        match self.planner.best(&goal).map_err(err)? {
            Some(i) => to_js(&self.planner.outcome(i, &goal).map_err(err)?),
            None => Ok(JsValue::UNDEFINED),
        }
    }

    fn goal(&self, goal: JsValue) -> Result<ShotGoal, JsValue> {
        serde_wasm_bindgen::from_value(goal).map_err(|e| err(format!("not a planning goal: {e}")))
    }
}

/// Batch-1 timings of an untrained `preset` model on the CPU backend, as `rpin bench model`
/// measures them natively.
#[wasm_bindgen(js_name = benchModel)]
pub fn bench_model(preset: &str, steps: usize, reps: usize) -> Result<JsValue, JsValue> {
    check_steps(steps)?;
    if reps == 0 {
        return Err(err("reps must be positive"));
    }
    let cfg = RpinConfig::preset(preset).map_err(err)?;
    to_js(&crate::bench::model_times(&cfg, steps, reps, &cpu_device()?).map_err(err)?)
}

/// The weights of a freshly initialised, untrained model of `preset` in rpin's format (for
/// tests and placeholders).
#[wasm_bindgen(js_name = untrainedWeights)]
pub fn untrained_weights(preset: &str, seed: u32) -> Result<Vec<u8>, JsValue> {
    let cfg = RpinConfig::preset(preset).map_err(err)?;
    let mut m = Rpin::new(&cfg, seed as u64, &cpu_device()?).map_err(err)?;
    weights::save_bytes(&mut m, BTreeMap::new()).map_err(err)
}

/// Starts the thread pool of the threaded CPU package (`initThreadPool(n)` from JS).
#[cfg(feature = "web-threads")]
pub use wasm_bindgen_rayon::init_thread_pool;
