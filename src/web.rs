//! The page's wasm surface: thin wrappers over [`crate::sim`], [`crate::render`] and
//! [`crate::model`]. Every failure comes back to JavaScript as an `Error` with a message; inputs
//! are checked here so that nothing below can panic on them.
//!
//! Flat layouts (all `f32`, pixels of the 64x64 table, `[x, y]` per ball):
//! * a state is `[x0, y0, x1, y1, ...]` (one pair per ball);
//! * a video is `frames` states back to back;
//! * a SimB prediction is `steps` states back to back (box centres).

use std::cell::RefCell;
use std::collections::BTreeMap;
use std::rc::Rc;

use burn::tensor::{Device, Tensor, TensorData};
use js_sys::{Float32Array, Promise, Uint8ClampedArray};
use wasm_bindgen::prelude::*;

use crate::data::simb::norm_centre_to_px;
use crate::model::{weights, Batch, Rpin, RpinConfig};
use crate::render::{ball_colour, render_simb, render_simb_f32, simb_boxes};
use crate::sim::simb::{self, SimbConfig, SimbVideo};

/// Fewest and most balls the page's SimB table takes.
pub const MIN_BALLS: usize = 2;
pub const MAX_BALLS: usize = 8;
/// Most frames one call simulates, and most steps one prediction rolls out.
pub const MAX_FRAMES: usize = 1000;
pub const MAX_STEPS: usize = 200;

fn err(msg: impl std::fmt::Display) -> JsValue {
    js_sys::Error::new(&msg.to_string()).into()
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

/// Whether this build carries the WebGPU backend.
#[wasm_bindgen(js_name = hasWebgpu)]
pub fn has_webgpu() -> bool {
    cfg!(feature = "webgpu")
}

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

fn pairs(flat: &[f32], balls: usize, what: &str) -> Result<Vec<[f32; 2]>, JsValue> {
    if flat.len() != 2 * balls {
        return Err(err(format!(
            "{what}: {} numbers for {balls} balls, expected {}",
            flat.len(),
            2 * balls
        )));
    }
    if let Some(v) = flat.iter().find(|v| !v.is_finite()) {
        return Err(err(format!("{what}: {v} is not a finite number")));
    }
    Ok(flat.chunks_exact(2).map(|c| [c[0], c[1]]).collect())
}

fn flatten(video: &SimbVideo) -> Vec<f32> {
    video
        .positions
        .iter()
        .flatten()
        .flatten()
        .copied()
        .collect()
}

/// A random SimB table as the paper draws it, as JSON:
/// `{"balls", "seed", "width", "height", "radius": [..], "positions": [[x, y], ..],
///   "cue": k, "velocity": [vx, vy], "colours": [[r, g, b], ..], "max_speed"}`.
/// `velocity` is the paper's random strike of ball `cue`.
#[wasm_bindgen(js_name = simbScene)]
pub fn simb_scene(balls: usize, seed: u32) -> Result<String, JsValue> {
    let cfg = simb_cfg(balls, 1)?;
    let (pos, vel) = simb::initial_state(&cfg, seed as u64).map_err(err)?;
    let cue = vel
        .iter()
        .position(|v| v[0] != 0.0 || v[1] != 0.0)
        .unwrap_or(0);
    let colours: Vec<[f32; 3]> = (0..balls).map(ball_colour).collect();
    Ok(serde_json::json!({
        "balls": balls,
        "seed": seed,
        "width": cfg.width,
        "height": cfg.height,
        "radius": cfg.radius,
        "positions": pos,
        "cue": cue,
        "velocity": vel[cue],
        "colours": colours,
        "speeds": cfg.speeds,
        "max_speed": cfg.max_speed(),
    })
    .to_string())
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
    Ok(Float32Array::from(flatten(&video).as_slice()))
}

/// The model's view of one state: the 64x64 frame as RGBA bytes (for an `ImageData`).
#[wasm_bindgen(js_name = simbFrameRgba)]
pub fn simb_frame_rgba(positions: &[f32]) -> Result<Uint8ClampedArray, JsValue> {
    let balls = positions.len() / 2;
    let cfg = simb_cfg(balls, 1)?;
    let p = pairs(positions, balls, "positions")?;
    let rgb = render_simb(&cfg, &p);
    let mut rgba = Vec::with_capacity(rgb.len() / 3 * 4);
    for px in rgb.chunks_exact(3) {
        rgba.extend_from_slice(&[px[0], px[1], px[2], 255]);
    }
    Ok(Uint8ClampedArray::from(rgba.as_slice()))
}

/// FNV-1a hash (hex) of the video generated from `seed` with `balls` balls and the paper's
/// 100 frames: equal on every platform.
#[wasm_bindgen(js_name = simbTrajectoryHash)]
pub fn simb_trajectory_hash(balls: usize, seed: u32) -> Result<String, JsValue> {
    let cfg = simb_cfg(balls, 100)?;
    let video = simb::generate(&cfg, seed as u64).map_err(err)?;
    Ok(format!("{:016x}", simb::trajectory_hash(&video)))
}

fn preset(name: &str) -> Result<RpinConfig, JsValue> {
    RpinConfig::preset(name).map_err(err)
}

struct Inner {
    model: Rpin,
    backend: &'static str,
}

/// A loaded RPIN model on one backend.
#[wasm_bindgen]
pub struct Model {
    inner: Rc<Inner>,
}

fn load(bytes: &[u8], preset_name: &str, device: &Device) -> Result<Rpin, JsValue> {
    let want = if preset_name.is_empty() {
        None
    } else {
        Some(preset(preset_name)?)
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

#[wasm_bindgen]
impl Model {
    /// Loads an rpin weights file (`preset`, e.g. "simb", must match the stored config; empty
    /// accepts any) onto the CPU backend.
    #[wasm_bindgen(js_name = loadCpu)]
    pub fn load_cpu(bytes: &[u8], preset: &str) -> Result<Model, JsValue> {
        let model = load(bytes, preset, &Device::flex())?;
        Ok(Model {
            inner: Rc::new(Inner {
                model,
                backend: "cpu",
            }),
        })
    }

    /// Loads the weights onto the WebGPU backend (the adapter is requested on first use).
    #[wasm_bindgen(js_name = loadWebgpu)]
    pub async fn load_webgpu(bytes: Vec<u8>, preset: String) -> Result<Model, JsValue> {
        #[cfg(feature = "webgpu")]
        {
            let device = webgpu_device().await?;
            let model = load(&bytes, &preset, &device)?;
            Ok(Model {
                inner: Rc::new(Inner {
                    model,
                    backend: "webgpu",
                }),
            })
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

    /// The model config as JSON.
    #[wasm_bindgen(js_name = configJson)]
    pub fn config_json(&self) -> String {
        serde_json::to_string(&self.inner.model.cfg).unwrap_or_default()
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
        let prepared = simb_outputs(&inner.model, history, balls, steps);
        wasm_bindgen_futures::future_to_promise(async move {
            let (boxes, w, h) = prepared?;
            let data = boxes
                .into_data_async()
                .await
                .map_err(|e| err(format!("reading the prediction failed: {e:?}")))?;
            let v = data
                .convert::<f32>()
                .try_into_vec::<f32>()
                .map_err(|e| err(format!("prediction has an unexpected type: {e:?}")))?;
            let mut out = Vec::with_capacity(v.len() / 2);
            for b in v.chunks_exact(4) {
                out.extend(norm_centre_to_px([b[0], b[1], b[2], b[3]], w, h));
            }
            if let Some(bad) = out.iter().find(|x| !x.is_finite()) {
                return Err(err(format!("the model produced {bad}")));
            }
            drop(inner);
            Ok(Float32Array::from(out.as_slice()).into())
        })
    }
}

/// Checks the inputs and queues the forward pass: `([1, T, O, 4] boxes, width, height)`.
fn simb_outputs(
    model: &Rpin,
    history: &[f32],
    balls: usize,
    steps: usize,
) -> Result<(Tensor<4>, f32, f32), JsValue> {
    let mcfg = &model.cfg;
    let k = mcfg.input_size;
    let sim = simb_cfg(balls, 1)?;
    let (w, h) = (sim.width as usize, sim.height as usize);
    if mcfg.image_channels != 3 || mcfg.input_width != w || mcfg.input_height != h {
        return Err(err(format!(
            "the model takes {}x{}x{} images, not a SimB table ({w}x{h}x3)",
            mcfg.input_width, mcfg.input_height, mcfg.image_channels
        )));
    }
    if steps == 0 || steps > MAX_STEPS {
        return Err(err(format!(
            "steps must be in 1..={MAX_STEPS}, got {steps}"
        )));
    }
    if history.len() != k * balls * 2 {
        return Err(err(format!(
            "history has {} numbers, expected {k} frames x {balls} balls x 2 = {}",
            history.len(),
            k * balls * 2
        )));
    }
    let mut images = Vec::with_capacity(k * 3 * w * h);
    let mut boxes = Vec::with_capacity(k * balls * 4);
    for t in 0..k {
        let p = pairs(
            &history[t * balls * 2..(t + 1) * balls * 2],
            balls,
            &format!("history frame {t}"),
        )?;
        if let Some(q) = p
            .iter()
            .find(|q| q[0] < -8.0 || q[1] < -8.0 || q[0] > w as f32 + 8.0 || q[1] > h as f32 + 8.0)
        {
            return Err(err(format!(
                "history frame {t}: ball at {q:?} is off the table"
            )));
        }
        images.extend(render_simb_f32(&sim, &p));
        boxes.extend(simb_boxes(&sim, &p).into_iter().flatten());
    }
    let device = model.device();
    let images = Tensor::<5>::from_data(TensorData::new(images, [1, k, 3, h, w]), &device);
    let valid = vec![1.0f32; balls];
    let batch = Batch::new(images, &boxes, &valid, balls);
    let out = model.forward(&batch, steps, false, None).map_err(err)?;
    Ok((out.boxes, w as f32, h as f32))
}

// ---------------------------------------------------------------------------------------------
// PHYRE (ball tier). Scene coordinates: pixels of the 256x256 scene, y up, as the sandbox.

use crate::render::phyre::{rpin_objects, MODEL_SIZE};
use crate::sim::phyre::{self as phyre, Action, Invalid, PhyreTask, Shape, Status};

fn phyre_task(task_id: &str) -> Result<&'static PhyreTask, JsValue> {
    phyre::load_tasks().map_err(err)?.get(task_id).map_err(err)
}

fn phyre_action(x: f32, y: f32, r: f32) -> Result<Action, JsValue> {
    if !(x.is_finite() && y.is_finite() && r.is_finite()) {
        return Err(err(format!("action ({x}, {y}, {r}) is not finite")));
    }
    Ok(Action::new(x, y, r))
}

/// 128-px model box (y up) to scene pixels (y up).
fn model_box_to_scene(b: [f32; 4]) -> [f32; 4] {
    let k = (phyre::SCENE_SIZE - 1) as f32 / (MODEL_SIZE - 1) as f32;
    [b[0] * k, b[1] * k, b[2] * k, b[3] * k]
}

/// Every ball-tier task, as JSON `{"templates": [{"id", "description", "tasks": [id, ..]}]}`.
#[wasm_bindgen(js_name = phyreTasks)]
pub fn phyre_tasks() -> Result<String, JsValue> {
    let set = phyre::load_tasks().map_err(err)?;
    let templates: Vec<serde_json::Value> = set
        .templates
        .iter()
        .map(|t| {
            let ids: Vec<&str> = set
                .template_tasks(&t.id)
                .map(|x| x.task_id.as_str())
                .collect();
            serde_json::json!({"id": t.id, "description": t.description, "tasks": ids})
        })
        .collect();
    Ok(serde_json::json!({ "templates": templates, "size": phyre::SCENE_SIZE }).to_string())
}

/// One task for drawing, as JSON: `{"id", "description", "goal": [b1, b2], "solvable",
/// "bodies": [{"color": [r, g, b], "dynamic", "wall", "position", "angle",
/// "shapes": [{"circle": r} | {"polygon": [[x, y], ..]}]}]}`.
#[wasm_bindgen(js_name = phyreScene)]
pub fn phyre_scene(task_id: &str) -> Result<String, JsValue> {
    let t = phyre_task(task_id)?;
    let bodies: Vec<serde_json::Value> = t
        .bodies
        .iter()
        .map(|b| {
            let shapes: Vec<serde_json::Value> = b
                .shapes
                .iter()
                .map(|s| match s {
                    Shape::Circle { radius } => serde_json::json!({ "circle": radius }),
                    Shape::Polygon { vertices } => serde_json::json!({ "polygon": vertices }),
                })
                .collect();
            serde_json::json!({
                "color": b.color.rgb(), "dynamic": b.dynamic, "wall": b.is_wall,
                "position": b.position, "angle": b.angle, "shapes": shapes,
            })
        })
        .collect();
    Ok(serde_json::json!({
        "id": t.task_id, "template": t.template_id, "description": t.description,
        "goal": [t.goal.body1, t.goal.body2], "solvable": t.has_solutions,
        "bodies": bodies, "size": phyre::SCENE_SIZE, "red": phyre::Color::Red.rgb(),
    })
    .to_string())
}

fn invalid_reason(i: Invalid) -> String {
    match i {
        Invalid::OutOfRange => "the action is outside [0, 1]".into(),
        Invalid::OutsideScene => "the ball does not fit inside the scene".into(),
        Invalid::Occludes(k) => format!("the ball overlaps body {k}"),
    }
}

/// Where an action (`x`, `y`, `r` in [0, 1]) puts the red ball, as JSON
/// `{"valid": true, "ball": {"x", "y", "radius"}}` or `{"valid": false, "reason"}`.
#[wasm_bindgen(js_name = phyreBall)]
pub fn phyre_ball(task_id: &str, x: f32, y: f32, r: f32) -> Result<String, JsValue> {
    let t = phyre_task(task_id)?;
    Ok(
        match phyre::place_ball(t, phyre_action(x, y, r)?).map_err(err)? {
            Ok(b) => {
                serde_json::json!({"valid": true, "ball": {"x": b.x, "y": b.y, "radius": b.radius}})
            }
            Err(i) => serde_json::json!({"valid": false, "reason": invalid_reason(i)}),
        }
        .to_string(),
    )
}

/// Simulates an action, as JSON: `{"status": "solved" | "not solved" | "invalid", "reason"?,
/// "ball", "steps", "stride", "frames": [[x, y, angle, ..] per body, one per `stride` steps],
/// "objects": [body index, ..], "boxes": [[[x1, y1, x2, y2] per object] at 1 fps]}`; frame 0 is
/// the state after one step, boxes are RPIN's (frame 0, then every 60 steps) in scene pixels.
#[wasm_bindgen(js_name = phyreSimulate)]
pub fn phyre_simulate(
    task_id: &str,
    x: f32,
    y: f32,
    r: f32,
    stride: usize,
) -> Result<String, JsValue> {
    let t = phyre_task(task_id)?;
    let a = phyre_action(x, y, r)?;
    if stride == 0 || 60 % stride != 0 {
        return Err(err(format!("stride must divide 60, got {stride}")));
    }
    if let Err(i) = phyre::place_ball(t, a).map_err(err)? {
        return Ok(
            serde_json::json!({"status": "invalid", "reason": invalid_reason(i)}).to_string(),
        );
    }
    let out = phyre::simulate(t, Some(a), stride, true).map_err(err)?;
    let frames: Vec<Vec<f64>> = out
        .frames
        .iter()
        .map(|f| f.bodies.iter().flat_map(|b| [b.x, b.y, b.angle]).collect())
        .collect();
    let per_second = 60 / stride;
    let mut boxes = Vec::new();
    let mut objects = Vec::new();
    for k in (0..out.frames.len()).step_by(per_second) {
        let posed = out.posed_bodies(t, k).map_err(err)?;
        let objs = rpin_objects(&posed);
        objects = objs.iter().map(|o| o.body_index).collect();
        boxes.push(
            objs.iter()
                .map(|o| model_box_to_scene(o.box_xyxy))
                .collect::<Vec<_>>(),
        );
    }
    let status = match out.status {
        Status::Solved => "solved",
        Status::NotSolved => "not solved",
        Status::InvalidInput => "invalid",
    };
    Ok(serde_json::json!({
        "status": status, "steps": out.steps_simulated, "stride": stride,
        "ball": out.user_ball.map(|b| serde_json::json!({"x": b.x, "y": b.y, "radius": b.radius})),
        "frames": frames, "objects": objects, "boxes": boxes,
    })
    .to_string())
}

/// Checks a PHYRE input and queues the forward pass: `(boxes [1, T, O, 4], score, objects)`.
fn phyre_outputs(
    model: &Rpin,
    task_id: &str,
    a: Action,
    steps: usize,
) -> Result<(Tensor<4>, Option<Tensor<1>>, usize), JsValue> {
    let c = &model.cfg;
    if c.image_channels != 3
        || c.input_width != MODEL_SIZE
        || c.input_height != MODEL_SIZE
        || c.input_size != 1
    {
        return Err(err(format!(
            "the model ({}) is not a PHYRE model (128x128 input, one history frame)",
            c.name
        )));
    }
    if steps == 0 || steps > MAX_STEPS {
        return Err(err(format!(
            "steps must be in 1..={MAX_STEPS}, got {steps}"
        )));
    }
    let t = phyre_task(task_id)?;
    let ball = match phyre::place_ball(t, a).map_err(err)? {
        Ok(b) => b,
        Err(i) => return Err(err(format!("invalid action: {}", invalid_reason(i)))),
    };
    let objects = rpin_objects(&phyre::scene_with_ball(t, Some(ball))).len();
    if objects == 0 {
        return Err(err("the scene has no object to predict"));
    }
    // Padded to the model's object count, as in training.
    let batch = crate::plan::phyre_inputs(t, &[ball], c.max_num_objs, &model.device());
    let out = model.forward(&batch, steps, false, None).map_err(err)?;
    Ok((out.boxes, out.score, objects.min(c.max_num_objs)))
}

#[wasm_bindgen]
impl Model {
    /// Predicts a PHYRE rollout for an action; resolves to `{boxes: Float32Array}` (`steps` x
    /// objects x `[x1, y1, x2, y2]` in scene pixels, y up, objects in `phyreSimulate` order)
    /// and `score` (the success probability, or NaN without a classifier).
    #[wasm_bindgen(js_name = predictPhyre)]
    pub fn predict_phyre(&self, task_id: &str, x: f32, y: f32, r: f32, steps: usize) -> Promise {
        let inner = self.inner.clone();
        let prepared =
            phyre_action(x, y, r).and_then(|a| phyre_outputs(&inner.model, task_id, a, steps));
        wasm_bindgen_futures::future_to_promise(async move {
            let (boxes, score, objects) = prepared?;
            let read = |e: burn::tensor::ExecutionError| {
                err(format!("reading the prediction failed: {e:?}"))
            };
            let v = boxes
                .into_data_async()
                .await
                .map_err(read)?
                .convert::<f32>()
                .try_into_vec::<f32>()
                .map_err(|e| err(format!("{e:?}")))?;
            let o = v.len() / (4 * steps.max(1));
            let mut out = Vec::with_capacity(steps * objects * 4);
            for t in 0..steps {
                for i in 0..objects {
                    let b = &v[(t * o + i) * 4..(t * o + i) * 4 + 4];
                    // Normalised (xc, yc, w, h) in the 128-px model frame -> scene xyxy.
                    let s = MODEL_SIZE as f32;
                    let (xc, yc, w, h) = (b[0] * s, b[1] * s, b[2] * s, b[3] * s);
                    out.extend(model_box_to_scene([
                        xc - 0.5 * (w - 1.0),
                        yc - 0.5 * (h - 1.0),
                        xc + 0.5 * (w - 1.0),
                        yc + 0.5 * (h - 1.0),
                    ]));
                }
            }
            if let Some(bad) = out.iter().find(|x| !x.is_finite()) {
                return Err(err(format!("the model produced {bad}")));
            }
            let score = match score {
                Some(s) => s
                    .into_data_async()
                    .await
                    .map_err(read)?
                    .convert::<f32>()
                    .try_into_vec::<f32>()
                    .map_err(|e| err(format!("{e:?}")))?
                    .first()
                    .copied()
                    .unwrap_or(f32::NAN),
                None => f32::NAN,
            };
            let result = js_sys::Object::new();
            js_sys::Reflect::set(
                &result,
                &"boxes".into(),
                &Float32Array::from(out.as_slice()),
            )?;
            js_sys::Reflect::set(&result, &"score".into(), &JsValue::from_f64(score as f64))?;
            js_sys::Reflect::set(
                &result,
                &"objects".into(),
                &JsValue::from_f64(objects as f64),
            )?;
            drop(inner);
            Ok(result.into())
        })
    }
}

/// The first `n` valid candidate actions of PHYRE's default set on a task, flat
/// `[x, y, r, ball x, ball y, ball radius]` per action (the action in [0, 1], the ball in scene
/// pixels).
#[wasm_bindgen(js_name = phyreCandidates)]
pub fn phyre_candidates(task_id: &str, n: usize) -> Result<Float32Array, JsValue> {
    let t = phyre_task(task_id)?;
    let out: Vec<f32> = crate::plan::valid_candidates(t, n)
        .map_err(err)?
        .into_iter()
        .flat_map(|(a, b)| [a.x, a.y, a.r, b.x as f32, b.y as f32, b.radius as f32])
        .collect();
    Ok(Float32Array::from(out.as_slice()))
}

/// PHYRE's verdict on an action, without recording frames: `"solved"`, `"not solved"` or
/// `"invalid"`.
#[wasm_bindgen(js_name = phyreStatus)]
pub fn phyre_status(task_id: &str, x: f32, y: f32, r: f32) -> Result<String, JsValue> {
    let t = phyre_task(task_id)?;
    let out = phyre::simulate(t, Some(phyre_action(x, y, r)?), 60, false).map_err(err)?;
    Ok(match out.status {
        Status::Solved => "solved",
        Status::NotSolved => "not solved",
        Status::InvalidInput => "invalid",
    }
    .into())
}

#[wasm_bindgen]
impl Model {
    /// The success classifier's probability for each action of `actions` (flat `[x, y, r]`
    /// triples, all valid on the task), in one batch.
    #[wasm_bindgen(js_name = scorePhyre)]
    pub fn score_phyre(&self, task_id: &str, actions: &[f32]) -> Result<Float32Array, JsValue> {
        let t = phyre_task(task_id)?;
        if actions.len() % 3 != 0 {
            return Err(err("actions must be [x, y, r] triples"));
        }
        let mut balls = Vec::with_capacity(actions.len() / 3);
        for c in actions.chunks_exact(3) {
            match phyre::place_ball(t, phyre_action(c[0], c[1], c[2])?).map_err(err)? {
                Ok(b) => balls.push(b),
                Err(i) => return Err(err(format!("invalid action: {}", invalid_reason(i)))),
            }
        }
        let model = &self.inner.model;
        let scores =
            crate::plan::score_balls(model, t, &balls, balls.len(), &model.device(), |_| {})
                .map_err(err)?;
        Ok(Float32Array::from(scores.as_slice()))
    }
}

/// Batch-1 timings of an untrained `preset` model on the CPU backend, as `rpin bench model`
/// measures them natively: JSON `{"backbone_ms", "step_ms", "rollout_ms", "steps"}`.
#[wasm_bindgen(js_name = benchModel)]
pub fn bench_model(preset_name: &str, steps: usize, reps: usize) -> Result<String, JsValue> {
    if steps == 0 || steps > MAX_STEPS || reps == 0 {
        return Err(err(format!(
            "steps must be in 1..={MAX_STEPS} and reps positive"
        )));
    }
    let t = crate::bench::model_times(&preset(preset_name)?, steps, reps, &Device::flex())
        .map_err(err)?;
    Ok(serde_json::json!({
        "backbone_ms": t.backbone_ms, "step_ms": t.step_ms, "rollout_ms": t.rollout_ms, "steps": steps,
    })
    .to_string())
}

/// The weights of a freshly initialised, untrained model of `preset` in rpin's format (for
/// tests and placeholders).
#[wasm_bindgen(js_name = untrainedWeights)]
pub fn untrained_weights(preset_name: &str, seed: u32) -> Result<Vec<u8>, JsValue> {
    let cfg = preset(preset_name)?;
    let mut m = Rpin::new(&cfg, seed as u64, &Device::flex()).map_err(err)?;
    weights::save_bytes(&mut m, BTreeMap::new()).map_err(err)
}
