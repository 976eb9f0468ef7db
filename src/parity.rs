//! `rpin parity DIR`: runs an official parity fixture (config.json, weights, io.safetensors,
//! loss.json) through the port and reports the largest difference of every tensor.

use std::collections::HashMap;
use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};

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
        let d = ours
            .iter()
            .zip(theirs)
            .map(|(a, b)| {
                if a.is_nan() || b.is_nan() {
                    f32::INFINITY
                } else {
                    (a - b).abs()
                }
            })
            .fold(0f32, f32::max);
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
    }
}

/// Runs every weights file of the fixture in `dir` at the official tolerance.
pub fn run(dir: &Path, device: &Device) -> Result<Report, String> {
    run_with_tolerance(dir, device, TOLERANCE)
}

pub fn run_with_tolerance(dir: &Path, device: &Device, tolerance: f32) -> Result<Report, String> {
    let read =
        |f: &str| std::fs::read(dir.join(f)).map_err(|e| format!("{}: {e}", dir.join(f).display()));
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
    };
    let mut any = false;
    for file in ["checkpoint.pth", "weights.safetensors"] {
        let path = dir.join(file);
        if !path.exists() {
            continue;
        }
        any = true;
        report.lines.push(format!("# weights {file}"));
        let (tensors, _) = read_file(&path).map_err(|e| e.to_string())?;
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
