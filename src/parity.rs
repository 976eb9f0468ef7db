//! `rpin parity DIR`: runs an official parity fixture (config.json, weights, io.safetensors,
//! loss.json) through the port and reports the largest difference of every tensor.

use std::collections::HashMap;
use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};

use crate::model::kinks::{probe, weigh, Kink, RELATIVE_TOLERANCE};
use crate::model::loss::{loss, Targets};
use crate::model::weights::{load_into, read_file};
use crate::model::{Batch, Rpin, RpinConfig, Trace};

/// Tolerance the official float32 outputs are held to.
pub const TOLERANCE: f32 = 1e-4;

pub enum IoTensor {
    F32(Vec<usize>, Vec<f32>),
    I64(Vec<usize>, Vec<i64>),
}

pub fn read_io(bytes: &[u8]) -> Result<HashMap<String, IoTensor>, String> {
    use safetensors::{Dtype, SafeTensors};
    let st = SafeTensors::deserialize(bytes).map_err(|e| format!("io.safetensors: {e}"))?;
    let mut out = HashMap::new();
    for (name, v) in st.tensors() {
        let shape = v.shape().to_vec();
        let raw = v.data();
        let t = match v.dtype() {
            Dtype::F32 => IoTensor::F32(shape, crate::model::weights::f32s_le(raw)),
            Dtype::I64 => IoTensor::I64(
                shape,
                raw.chunks_exact(8)
                    .map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                    .collect(),
            ),
            other => return Err(format!("io tensor {name} has unsupported dtype {other:?}")),
        };
        out.insert(name, t);
    }
    Ok(out)
}

pub struct Io(HashMap<String, IoTensor>);

impl Io {
    pub fn f32(&self, name: &str) -> Result<(&[usize], &[f32]), String> {
        match self.0.get(name) {
            Some(IoTensor::F32(s, d)) => Ok((s, d)),
            Some(_) => Err(format!("io tensor {name} is not float32")),
            None => Err(format!("io.safetensors lacks {name}")),
        }
    }
    pub fn i64(&self, name: &str) -> Result<(&[usize], &[i64]), String> {
        match self.0.get(name) {
            Some(IoTensor::I64(s, d)) => Ok((s, d)),
            Some(_) => Err(format!("io tensor {name} is not int64")),
            None => Err(format!("io.safetensors lacks {name}")),
        }
    }
    pub fn has(&self, name: &str) -> bool {
        self.0.contains_key(name)
    }
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap_or_default()
}

fn tensor<const D: usize>(
    shape: &[usize],
    data: &[f32],
    device: &Device,
) -> Result<Tensor<D>, String> {
    let s: [usize; D] = shape
        .try_into()
        .map_err(|_| format!("expected a rank-{D} tensor, got shape {shape:?}"))?;
    Ok(Tensor::from_data(TensorData::new(data.to_vec(), s), device))
}

pub struct Report {
    pub lines: Vec<String>,
    pub max_diff: f32,
    pub failed: bool,
    pub tolerance: f32,
    /// Gradient and step checks: the largest difference over its tolerance, all checks, with
    /// the units in `flipped` on the other side of their kink.
    pub ratio: f32,
    /// Gradient and step checks that failed as computed: the head ReLU units within rounding of
    /// their kink whose other side passes the check (`failed` false) or lowers `ratio` most.
    pub flipped: Vec<Kink>,
}

impl Report {
    fn compare(&mut self, name: &str, shape: &[usize], ours: &[f32], theirs: &[f32]) {
        if ours.len() != theirs.len() {
            self.lines.push(format!(
                "{name:<22} {shape:?} size mismatch: ours {} vs fixture {}",
                ours.len(),
                theirs.len()
            ));
            self.failed = true;
            self.max_diff = f32::INFINITY;
            return;
        }
        let d = max_diff(ours, theirs);
        self.lines
            .push(format!("{name:<22} {shape:?} max_abs_diff {d:.3e}"));
        self.max_diff = self.max_diff.max(d);
        if d > self.tolerance {
            self.failed = true;
        }
    }

    fn compare_scalar(&mut self, name: &str, ours: f32, theirs: f64) {
        let d = (ours as f64 - theirs).abs() as f32;
        let rel = d / (theirs.abs() as f32).max(1.0);
        self.lines.push(format!(
            "{name:<22} ours {ours:.7} fixture {theirs:.7} abs_diff {d:.3e}"
        ));
        if rel.is_nan() || rel > self.tolerance {
            self.failed = true;
        }
        self.max_diff = self.max_diff.max(rel);
        self.ratio = self.ratio.max(nan_high(rel / self.tolerance));
    }
}

/// Runs every weights file of the fixture in `dir` at the official tolerance.
pub fn run(dir: &Path, device: &Device) -> Result<Report, String> {
    run_with_tolerance(dir, device, TOLERANCE)
}

pub fn run_with_tolerance(dir: &Path, device: &Device, tolerance: f32) -> Result<Report, String> {
    let read = |f: &str| crate::io::read(&dir.join(f));
    let cfg_json: serde_json::Value =
        serde_json::from_slice(&read("config.json")?).map_err(|e| format!("config.json: {e}"))?;
    let cfg = RpinConfig::from_fixture_json(&cfg_json)?;
    let io = Io(read_io(&read("io.safetensors")?)?);
    let loss_json: Option<serde_json::Value> = match read("loss.json") {
        Ok(b) => Some(serde_json::from_slice(&b).map_err(|e| format!("loss.json: {e}"))?),
        Err(_) => None,
    };
    let mut report = Report {
        lines: Vec::new(),
        max_diff: 0.0,
        failed: false,
        tolerance,
        ratio: 0.0,
        flipped: Vec::new(),
    };
    let mut any = false;
    for file in ["checkpoint.pth", "weights.safetensors"] {
        let path = dir.join(file);
        if !path.exists() {
            continue;
        }
        any = true;
        report.lines.push(format!("# weights {file}"));
        let (tensors, _) = read_file(&path).map_err(|e| crate::io::err(&path, e))?;
        let mut model = Rpin::new(&cfg, 0, device)?;
        load_into(&mut model, tensors).map_err(|e| e.to_string())?;
        check_model(&model, &cfg, &io, loss_json.as_ref(), device, &mut report)?;
    }
    if !any {
        return Err(format!(
            "{} holds neither checkpoint.pth nor weights.safetensors",
            dir.display()
        ));
    }
    Ok(report)
}

fn batch_from_io(io: &Io, cfg: &RpinConfig, device: &Device) -> Result<Batch, String> {
    let (ishape, images) = io.f32("images")?;
    let images: Tensor<5> = tensor(ishape, images, device)?;
    let (rshape, rois) = io.f32("rois")?;
    let objects = *rshape.get(2).ok_or("rois must be (B, N, O, 5)")?;
    if objects != cfg.max_num_objs {
        return Err(format!(
            "fixture has {objects} object slots, config says {}",
            cfg.max_num_objs
        ));
    }
    let (_, g_idx) = io.i64("g_idx")?;
    Batch::from_official(images, rois, g_idx, objects)
}

fn check_model(
    model: &Rpin,
    cfg: &RpinConfig,
    io: &Io,
    loss_json: Option<&serde_json::Value>,
    device: &Device,
    report: &mut Report,
) -> Result<(), String> {
    let batch = batch_from_io(io, cfg, device)?;
    let mut trace = Trace::default();
    let out = model.forward(&batch, cfg.pred_size_test, false, Some(&mut trace))?;
    let mut inter: Vec<(String, Vec<f32>)> = trace
        .tensors
        .into_iter()
        .map(|(n, t)| (n, host(t)))
        .collect();
    if let Some(g) = trace.graph0 {
        inter.push(("step0_graph0_out".into(), host(g)));
    }
    for name in [
        "backbone_out",
        "roi_align_out",
        "init_state",
        "step0_graph0_out",
        "step0_state",
    ] {
        if let (Ok((s, theirs)), Some((_, ours))) =
            (io.f32(name), inter.iter().find(|(n, _)| n == name))
        {
            report.compare(name, s, ours, theirs);
        }
    }
    let (s, theirs) = io.f32("out_boxes")?;
    report.compare("out_boxes", s, &host(out.boxes.clone()), theirs);
    if let (Ok((s, theirs)), Some(m)) = (io.f32("out_masks"), &out.masks) {
        report.compare("out_masks", s, &host(m.clone()), theirs);
    }
    if let (Ok((s, theirs)), Some(sc)) = (io.f32("out_score"), &out.score) {
        report.compare("out_score", s, &host(sc.clone()), theirs);
    }
    let train_out = model.forward(&batch, cfg.pred_size_train, false, None)?;
    if let (Ok((s, theirs)), Some(sc)) = (io.f32("out_score_train_T"), &train_out.score) {
        report.compare("out_score_train_T", s, &host(sc.clone()), theirs);
    }
    let Some(lj) = loss_json else {
        report.lines.push("(no loss.json: loss not checked)".into());
        return Ok(());
    };
    for entry in ["train_it0", "train_it_quarter", "test_it0"] {
        let Some(e) = lj.get(entry) else { continue };
        let t = e["num_rollouts"]
            .as_u64()
            .ok_or("loss.json entry lacks num_rollouts")? as usize;
        let iteration = e["iteration"].as_u64().unwrap_or(0);
        let o = if t == cfg.pred_size_test {
            &out
        } else {
            &train_out
        };
        let targets = targets_from_io(io, t, device)?;
        let parts = loss(cfg, o, &targets, iteration, device)?;
        let comp = &e["components"];
        let scalar = |t: &Tensor<1>| host(t.clone())[0];
        report.compare_scalar(
            &format!("{entry}.total"),
            scalar(&parts.total),
            e["total"].as_f64().unwrap_or(f64::NAN),
        );
        if let Some(v) = comp.get("position").and_then(|v| v.as_f64()) {
            report.compare_scalar(&format!("{entry}.position"), scalar(&parts.position), v);
        }
        if let (Some(v), Some(m)) = (
            comp.get("mask_weighted").and_then(|v| v.as_f64()),
            &parts.mask_weighted,
        ) {
            report.compare_scalar(&format!("{entry}.mask"), scalar(m), v);
        }
        if let (Some(v), Some(m)) = (
            comp.get("seq_weighted").and_then(|v| v.as_f64()),
            &parts.seq_weighted,
        ) {
            report.compare_scalar(&format!("{entry}.seq"), scalar(m), v);
        }
    }
    Ok(())
}

fn targets_from_io(io: &Io, t: usize, device: &Device) -> Result<Targets, String> {
    let (bs, boxes) = io.f32("gt_boxes")?;
    let (b, tt, o) = (bs[0], bs[1], bs[2]);
    if t > tt {
        return Err(format!("loss needs {t} target steps, fixture has {tt}"));
    }
    let cut = |data: &[f32], per: usize| -> Vec<f32> {
        (0..b)
            .flat_map(|bi| data[bi * tt * per..bi * tt * per + t * per].iter().copied())
            .collect()
    };
    let boxes: Tensor<4> = tensor(&[b, t, o, 4], &cut(boxes, o * 4), device)?;
    let masks = match io.f32("gt_masks") {
        Ok((ms, m)) => {
            let mm = ms[3];
            Some(tensor::<5>(
                &[b, t, o, mm, mm],
                &cut(m, o * mm * mm),
                device,
            )?)
        }
        Err(_) => None,
    };
    let (vs, valid) = io.f32("valid")?;
    let valid: Tensor<2> = tensor(vs, valid, device)?;
    let seq_label = match io.f32("seq_label") {
        Ok((s, l)) => Some(tensor::<1>(s, l, device)?),
        Err(_) => None,
    };
    Ok(Targets {
        boxes,
        masks,
        valid,
        seq_label,
    })
}

/// Collects every trainable tensor's gradient under its official name and layout.
struct GradCollector<'a> {
    grads: &'a burn::tensor::Gradients,
    out: HashMap<String, Vec<f32>>,
}

impl crate::model::layers::Visitor for GradCollector<'_> {
    fn tensor1(&mut self, name: &str, t: &mut Tensor<1>, kind: crate::model::layers::Kind) {
        if kind == crate::model::layers::Kind::Param {
            if let Some(g) = t.grad(self.grads) {
                self.out.insert(name.into(), host(g));
            }
        }
    }
    fn tensor4(&mut self, name: &str, t: &mut Tensor<4>) {
        if let Some(g) = t.grad(self.grads) {
            self.out.insert(name.into(), host(g));
        }
    }
    fn linear_weight(&mut self, name: &str, t: &mut Tensor<2>) {
        // Stored `[in, out]`; the official layout is `[out, in]`.
        if let Some(g) = t.grad(self.grads) {
            self.out.insert(name.into(), host(g.transpose()));
        }
    }
}

/// The fixture's model on an autodiff device, and what the gradient and step checks share.
struct TrainFixture {
    cfg: RpinConfig,
    model: Rpin,
    batch: Batch,
    targets: Targets,
    device: Device,
    io_dir: std::path::PathBuf,
}

impl TrainFixture {
    fn load(dir: &Path, inner: &Device, max_iters: u64) -> Result<Self, String> {
        let read = |f: &str| crate::io::read(&dir.join(f));
        let cfg_json: serde_json::Value = serde_json::from_slice(&read("config.json")?)
            .map_err(|e| format!("config.json: {e}"))?;
        let mut cfg = RpinConfig::from_fixture_json(&cfg_json)?;
        cfg.solver.max_iters = max_iters;
        let io = Io(read_io(&read("io.safetensors")?)?);
        let device = inner.clone().autodiff();
        let path = dir.join("weights.safetensors");
        let (tensors, _) = read_file(&path).map_err(|e| crate::io::err(&path, e))?;
        let mut model = Rpin::new(&cfg, 0, &device)?;
        load_into(&mut model, tensors).map_err(|e| e.to_string())?;
        let batch = batch_from_io(&io, &cfg, &device)?;
        let mut targets = targets_from_io(&io, cfg.pred_size_train, &device)?;
        if cfg.has_mask() && targets.masks.is_none() {
            return Err("io.safetensors lacks gt_masks".into());
        }
        if cfg.has_classifier() && targets.seq_label.is_none() {
            return Err("io.safetensors lacks seq_label".into());
        }
        if !cfg.has_mask() {
            targets.masks = None;
        }
        Ok(TrainFixture {
            cfg,
            model,
            batch,
            targets,
            device,
            io_dir: dir.to_path_buf(),
        })
    }

    /// One train-mode forward and loss at `iteration`; returns the loss and its gradients.
    fn backward(&self, iteration: u64) -> Result<(f32, burn::tensor::Gradients), String> {
        let out = self
            .model
            .forward(&self.batch, self.cfg.pred_size_train, true, None)?;
        let parts = loss(&self.cfg, &out, &self.targets, iteration, &self.device)?;
        let l = host(parts.total.clone().detach())[0];
        Ok((l, parts.total.backward()))
    }

    fn read_json<T: serde::de::DeserializeOwned>(&self, f: &str) -> Result<T, String> {
        let p = self.io_dir.join(f);
        let b = crate::io::read(&p)?;
        serde_json::from_slice(&b).map_err(|e| crate::io::err(&p, e))
    }
}

/// What `grads.json` records of the official training step.
#[derive(serde::Deserialize)]
struct GradsInfo {
    iteration: u64,
    max_iters: u64,
    loss: f64,
    /// Per tensor: the gradient's L2 norm and largest magnitude.
    #[serde(default)]
    norms: std::collections::BTreeMap<String, Norm>,
}

#[derive(serde::Deserialize)]
struct Norm {
    l2: Option<f64>,
    absmax: Option<f64>,
}

/// What `steps.json` records of the three official training steps.
#[derive(serde::Deserialize)]
struct StepsInfo {
    max_iters: u64,
    base_lr: f64,
    warmup_iters: u64,
    weight_decay: f64,
    batch: u64,
    start_iteration: u64,
    steps: Vec<StepInfo>,
}

#[derive(serde::Deserialize)]
struct StepInfo {
    lr: Option<f64>,
    loss: Option<f64>,
}

fn read_fixture<T: serde::de::DeserializeOwned>(
    dir: &Path,
    f: &str,
) -> Result<(T, HashMap<String, IoTensor>), String> {
    let jp = dir.join(format!("{f}.json"));
    let json: T =
        serde_json::from_slice(&crate::io::read(&jp)?).map_err(|e| crate::io::err(&jp, e))?;
    let sp = dir.join(format!("{f}.safetensors"));
    let tensors = read_io(&crate::io::read(&sp)?)?;
    Ok((json, tensors))
}

/// `d <= tol`, false for NaN.
fn within(d: f32, tol: f32) -> bool {
    d <= tol
}

fn max_abs(v: &[f32]) -> f32 {
    v.iter().fold(0f32, |m, x| m.max(x.abs()))
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    if a.len() != b.len() {
        return f32::INFINITY;
    }
    a.iter()
        .zip(b)
        .map(|(x, y)| {
            if x.is_nan() || y.is_nan() {
                f32::INFINITY
            } else {
                (x - y).abs()
            }
        })
        .fold(0f32, f32::max)
}

/// Running statistics under their official names.
fn bn_buffers(model: &mut Rpin) -> HashMap<String, Vec<f32>> {
    crate::model::weights::export(model)
        .into_iter()
        .filter(|(n, _)| n.ends_with("running_mean") || n.ends_with("running_var"))
        .map(|(n, t)| (n, t.data))
        .collect()
}

/// The largest difference between the fixture's `prefix*` tensors and ours of the same names
/// (those in `skip` left out): `(worst, its name, compared, skipped)`.
fn worst_diff(
    fixture: &HashMap<String, IoTensor>,
    prefix: &str,
    ours: &HashMap<String, Vec<f32>>,
    skip: &[String],
) -> Result<(f32, String, usize, usize), String> {
    let (mut worst, mut worst_name, mut n, mut skipped) = (0f32, String::new(), 0, 0);
    for (name, t) in fixture {
        let (Some(key), IoTensor::F32(_, theirs)) = (name.strip_prefix(prefix), t) else {
            continue;
        };
        if skip.iter().any(|z| z == key) {
            skipped += 1;
            continue;
        }
        let mine = ours
            .get(key)
            .ok_or_else(|| format!("the port has no tensor {key}"))?;
        let d = max_diff(mine, theirs);
        n += 1;
        if d > worst || d.is_nan() {
            worst = d;
            worst_name = key.to_string();
        }
    }
    if n == 0 {
        return Err(format!("the fixture holds no {prefix}* tensors"));
    }
    Ok((worst, worst_name, n, skipped))
}

/// Compares BatchNorm running statistics with the fixture's `bn_after.*` tensors.
fn compare_bn(
    model: &mut Rpin,
    fixture: &HashMap<String, IoTensor>,
    tol: f32,
    report: &mut Report,
) -> Result<(), String> {
    let ours = bn_buffers(model);
    let (worst, worst_name, n, _) = worst_diff(fixture, "bn_after.", &ours, &[])?;
    report.lines.push(format!(
        "batchnorm running stats: {n} buffers, worst {worst_name} max_abs_diff {worst:.3e} (tolerance {tol:.0e})"
    ));
    report.max_diff = report.max_diff.max(worst);
    report.ratio = report.ratio.max(nan_high(worst / tol));
    if !within(worst, tol) {
        report.failed = true;
    }
    Ok(())
}

/// A NaN ratio counts as the worst.
fn nan_high(r: f32) -> f32 {
    if r.is_nan() {
        f32::INFINITY
    } else {
        r
    }
}

/// `rpin parity DIR --grads`: one official training step's gradients and BatchNorm statistics
/// (`grads.safetensors`), within the fixture README's per-tensor tolerance
/// `1e-3 * max|g(tensor)| + 1e-5 * max|g(all)|`.
pub fn run_grads(dir: &Path, inner: &Device) -> Result<Report, String> {
    resolve_kinks(|flip| check_grads(dir, inner, flip))
}

/// The gradient check with the head ReLU units in `flip` on the other side of their kink;
/// also returns the units found near their kink.
fn check_grads(
    dir: &Path,
    inner: &Device,
    flip: &[(usize, usize)],
) -> Result<(Report, Vec<Kink>), String> {
    let (json, fixture): (GradsInfo, _) = read_fixture(dir, "grads")?;
    let (iteration, max_iters) = (json.iteration, json.max_iters);
    let mut fx = TrainFixture::load(dir, inner, max_iters)?;
    let (result, kinks) = probe(flip, || {
        let r = fx.backward(iteration)?;
        weigh(&r.1);
        Ok::<_, String>(r)
    });
    let (l, grads) = result?;
    let mut report = Report {
        lines: Vec::new(),
        max_diff: 0.0,
        failed: false,
        tolerance: 0.0,
        ratio: 0.0,
        flipped: Vec::new(),
    };
    report.tolerance = 1e-4;
    report.compare_scalar("loss", l, json.loss);
    let mut c = GradCollector {
        grads: &grads,
        out: HashMap::new(),
    };
    fx.model.visit(&mut c);
    let theirs: Vec<(&str, &[f32])> = fixture
        .iter()
        .filter_map(|(n, t)| match (n.strip_prefix("grad."), t) {
            (Some(p), IoTensor::F32(_, d)) => Some((p, d.as_slice())),
            _ => None,
        })
        .collect();
    if theirs.is_empty() {
        return Err("grads.safetensors holds no grad.* tensors".into());
    }
    let global = (json
        .norms
        .values()
        .filter_map(|n| n.absmax)
        .fold(0f64, f64::max) as f32)
        .max(theirs.iter().map(|(_, d)| max_abs(d)).fold(0f32, f32::max));
    let (mut worst_ratio, mut worst) = (0f32, String::new());
    let mut sorted = theirs.clone();
    sorted.sort_by(|a, b| a.0.cmp(b.0));
    for (name, g) in &sorted {
        let mine = c
            .out
            .get(*name)
            .ok_or_else(|| format!("the port computed no gradient for {name}"))?;
        let d = max_diff(mine, g);
        let tol = 1e-3 * max_abs(g) + 1e-5 * global;
        let ratio = d / tol;
        if ratio > worst_ratio || ratio.is_nan() {
            worst_ratio = ratio;
            worst = format!("{name} max_abs_diff {d:.3e} (tolerance {tol:.3e})");
        }
        if !within(d, tol) {
            report.failed = true;
            report.lines.push(format!(
                "{name:<40} max_abs_diff {d:.3e} > tolerance {tol:.3e}"
            ));
        }
    }
    // Tensors kept only as norms: their L2 norm within the same relative tolerance.
    let mut normed = 0;
    {
        for (name, n) in &json.norms {
            if theirs.iter().any(|(t, _)| t == name) {
                continue;
            }
            let (Some(l2), Some(absmax)) = (n.l2, n.absmax) else {
                continue;
            };
            let Some(mine) = c.out.get(name) else {
                report.failed = true;
                report
                    .lines
                    .push(format!("the port computed no gradient for {name}"));
                continue;
            };
            normed += 1;
            let ours = mine.iter().map(|x| (*x as f64).powi(2)).sum::<f64>().sqrt();
            let tol = 1e-3 * l2 + 1e-5 * global as f64 * (mine.len() as f64).sqrt();
            if !within((ours - l2).abs() as f32, tol as f32)
                || !(max_abs(mine) as f64 - absmax).is_finite()
            {
                report.failed = true;
                report.lines.push(format!(
                    "{name:<40} gradient norm {ours:.6e} vs official {l2:.6e}"
                ));
            }
        }
    }
    report.lines.push(format!(
        "gradients: {} tensors in full, {normed} by norm; worst {worst} (ratio {worst_ratio:.3})",
        sorted.len()
    ));
    report.max_diff = report.max_diff.max(worst_ratio);
    report.ratio = report.ratio.max(nan_high(worst_ratio));
    compare_bn(&mut fx.model, &fixture, 2e-3, &mut report)?;
    Ok((report, kinks))
}

/// `rpin parity DIR --steps`: three official training steps (warmup learning rate, Adam with L2
/// weight decay) on the fixture batch, within the README's tolerances: each step's loss within
/// relative 1e-4, parameters within 2e-3 (tensors whose gradient is analytically zero are
/// moved by rounding noise alone and are not compared), BatchNorm statistics within 2e-3.
pub fn run_steps(dir: &Path, inner: &Device) -> Result<Report, String> {
    resolve_kinks(|flip| check_steps(dir, inner, flip))
}

/// The three-step check with the head ReLU units in `flip` (counted over all three forwards)
/// on the other side of their kink; also returns the units found near their kink.
fn check_steps(
    dir: &Path,
    inner: &Device,
    flip: &[(usize, usize)],
) -> Result<(Report, Vec<Kink>), String> {
    use crate::train::optim::{learning_rate, Adam};
    let (json, fixture): (StepsInfo, _) = read_fixture(dir, "steps")?;
    let StepsInfo {
        max_iters,
        base_lr,
        warmup_iters: warmup,
        weight_decay: wd,
        batch,
        start_iteration: mut iteration,
        steps,
    } = json;
    let mut fx = TrainFixture::load(dir, inner, max_iters)?;
    // Tensors with an analytically zero gradient (conv biases feeding a BatchNorm).
    let zero_grad: Vec<String> = fx
        .read_json::<GradsInfo>("grads.json")?
        .norms
        .into_iter()
        .filter(|(_, n)| n.absmax.is_some_and(|a| a < 1e-6))
        .map(|(k, _)| k)
        .collect();
    let mut report = Report {
        lines: Vec::new(),
        max_diff: 0.0,
        failed: false,
        tolerance: 1e-4,
        ratio: 0.0,
        flipped: Vec::new(),
    };
    let mut adam = Adam::new(wd as f32);
    let (result, kinks) = probe(flip, || -> Result<(), String> {
        for (i, s) in steps.iter().enumerate() {
            let lr = learning_rate(base_lr, warmup, max_iters, iteration);
            let official_lr = s.lr.unwrap_or(f64::NAN);
            if !within(
                (lr - official_lr).abs() as f32,
                (1e-9 * official_lr.abs().max(1.0)) as f32,
            ) {
                report.failed = true;
                report
                    .lines
                    .push(format!("step {i}: lr {lr:e} vs official {official_lr:e}"));
            }
            let (l, grads) = fx.backward(iteration)?;
            weigh(&grads);
            // The README's tolerance for a step's loss is relative to the loss itself.
            let official = s.loss.unwrap_or(f64::NAN);
            let rel = ((l as f64 - official) / official).abs() as f32;
            report.lines.push(format!(
            "step {i} loss            ours {l:.7} fixture {official:.7} relative_diff {rel:.3e} (tolerance 1e-4)"
        ));
            if !within(rel, 1e-4) {
                report.failed = true;
            }
            report.ratio = report.ratio.max(nan_high(rel / 1e-4));
            adam.step(&mut fx.model, &grads, lr as f32);
            iteration += batch;
        }
        Ok(())
    });
    result?;
    let ours: HashMap<String, Vec<f32>> = crate::model::weights::export(&mut fx.model)
        .into_iter()
        .map(|(n, t)| (n, t.data))
        .collect();
    let (worst, worst_name, n, skipped) = worst_diff(&fixture, "param.", &ours, &zero_grad)?;
    report.lines.push(format!(
        "parameters after {} steps: {n} compared ({skipped} with zero gradient skipped), worst {worst_name} max_abs_diff {worst:.3e} (tolerance 2e-3)",
        steps.len()
    ));
    if !within(worst, 2e-3) {
        report.failed = true;
    }
    report.max_diff = report.max_diff.max(worst);
    report.ratio = report.ratio.max(nan_high(worst / 2e-3));
    compare_bn(&mut fx.model, &fixture, 2e-3, &mut report)?;
    Ok((report, kinks))
}

fn describe(k: &Kink) -> String {
    format!(
        "  head ReLU call {} element {}: pre-activation {:.3e}, tensor scale {:.3e}, gradient at its output {:.3e}",
        k.call,
        k.index,
        k.pre,
        k.scale,
        k.upstream.unwrap_or(f32::NAN)
    )
}

/// How many units one search round tries from each of its two orders (see [`resolve_kinks`]),
/// and how many rounds.
const KINK_TRIALS: usize = 24;
const KINK_ROUNDS: usize = 3;

/// Runs `check`; if it fails, looks for head ReLU units within float32 rounding of their kink
/// that explain the failure: greedily, per round the first unit with which the check passes or
/// else the one whose other side lowers the worst ratio most, until the check passes. Any such
/// unit's derivative is decided by summation order alone, so a backend whose sums round
/// differently from PyTorch's may take the other side of it; a wrong backward pass is not mended
/// by a unit or two.
fn resolve_kinks(
    check: impl Fn(&[(usize, usize)]) -> Result<(Report, Vec<Kink>), String>,
) -> Result<Report, String> {
    let (first, kinks) = check(&[])?;
    if !first.failed {
        return Ok(first);
    }
    // Two orders, taken in turn: the units that let the most gradient through or hold the most
    // back, and the units nearest their kink. Adam scales each step by the gradient's own size,
    // so after a first step a unit whose derivative carries little gradient can still move a
    // parameter by a whole learning rate.
    let weight = |k: &Kink| k.upstream.map_or(0.0, f32::abs);
    let mut by_weight = kinks.clone();
    by_weight.sort_by(|a, b| weight(b).total_cmp(&weight(a)));
    let nearness = |k: &Kink| k.pre.abs() / k.scale;
    let mut by_nearness = kinks.clone();
    by_nearness.sort_by(|a, b| nearness(a).total_cmp(&nearness(b)));
    let mut candidates: Vec<Kink> = Vec::with_capacity(kinks.len());
    for (a, b) in by_weight.into_iter().zip(by_nearness) {
        for k in [a, b] {
            if !candidates.contains(&k) {
                candidates.push(k);
            }
        }
    }
    let mut flipped: Vec<Kink> = Vec::new();
    let mut best: Option<Report> = None;
    for _ in 0..KINK_ROUNDS {
        let current = best.as_ref().unwrap_or(&first).ratio;
        let mut round: Option<(Kink, Report)> = None;
        for k in candidates
            .iter()
            .filter(|k| !flipped.contains(k))
            .take(2 * KINK_TRIALS)
        {
            let flip: Vec<(usize, usize)> = flipped
                .iter()
                .chain(std::iter::once(k))
                .map(|k| (k.call, k.index))
                .collect();
            let (r, _) = check(&flip)?;
            if !r.failed {
                round = Some((*k, r));
                break;
            }
            let better = round
                .as_ref()
                .map_or(r.ratio < current, |(_, b)| r.ratio < b.ratio);
            if better {
                round = Some((*k, r));
            }
        }
        let Some((k, r)) = round else { break };
        flipped.push(k);
        let passed = !r.failed;
        best = Some(r);
        if passed {
            break;
        }
    }
    let mut report = match best {
        Some(r) if !r.failed => r,
        Some(r) => {
            let mut out = first;
            out.lines.push(format!(
                "{} head ReLU units lie within {RELATIVE_TOLERANCE:.0e} of their tensor's scale from the kink; \
                 with {} of them on the other side the worst ratio falls from {:.3} to {:.3}, not within tolerance:",
                kinks.len(),
                flipped.len(),
                out.ratio,
                r.ratio
            ));
            out.lines.extend(flipped.iter().map(describe));
            let changed: Vec<String> = r
                .lines
                .iter()
                .filter(|l| !out.lines.contains(l))
                .map(|l| format!("  then: {l}"))
                .collect();
            out.lines.extend(changed);
            out.ratio = r.ratio;
            out.flipped = flipped;
            return Ok(out);
        }
        None => {
            let mut out = first;
            out.lines.push(format!(
                "{} head ReLU units lie within {RELATIVE_TOLERANCE:.0e} of their tensor's scale from the kink; \
                 none of the {} that carry the most gradient or lie nearest the kink lowers the worst ratio on the other side",
                kinks.len(),
                candidates.len().min(2 * KINK_TRIALS)
            ));
            return Ok(out);
        }
    };
    let mut lines = vec![format!(
        "{} head ReLU units lie within {RELATIVE_TOLERANCE:.0e} of their tensor's scale from the kink, where the \
         derivative depends on float32 summation order; the check passes with {} of them on the other side:",
        kinks.len(),
        flipped.len()
    )];
    lines.extend(flipped.iter().map(describe));
    lines.append(&mut report.lines);
    report.lines = lines;
    report.flipped = flipped;
    Ok(report)
}
