//! Training checkpoints: weights, BatchNorm statistics and Adam moments by name, plus the step
//! and the run settings. Written to a temporary file and renamed, so a checkpoint on disk is
//! always whole.

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::Device;

use super::optim::Adam;
use super::RunSettings;
use crate::io::{err, read, write_atomic};
use crate::model::weights::{export, load_into, read_safetensors, write_safetensors};
use crate::model::Rpin;

/// The `format` metadata entry that marks a training checkpoint.
const FORMAT: &str = "rpin-checkpoint-v1";

/// Whether `path` is a readable training checkpoint (for a hint where weights were expected).
pub fn is_checkpoint(path: &Path) -> bool {
    read(path)
        .ok()
        .and_then(|bytes| read_safetensors(&bytes).ok())
        .is_some_and(|(_, meta)| meta.get("format").map(String::as_str) == Some(FORMAT))
}

pub struct Loaded {
    pub step: u64,
    pub elapsed_secs: f64,
    pub settings: RunSettings,
}

pub fn save(
    path: &Path,
    model: &mut Rpin,
    adam: &Adam,
    settings: &RunSettings,
    step: u64,
    elapsed_secs: f64,
) -> Result<(), String> {
    let mut tensors = export(model);
    tensors.extend(adam.export());
    let mut meta = BTreeMap::new();
    meta.insert("format".into(), FORMAT.into());
    meta.insert("step".into(), step.to_string());
    meta.insert("adam_t".into(), adam.t.to_string());
    meta.insert("elapsed_secs".into(), format!("{elapsed_secs}"));
    meta.insert(
        "settings".into(),
        serde_json::to_string(settings).map_err(|e| e.to_string())?,
    );
    let bytes = write_safetensors(&tensors, meta)?;
    write_atomic(path, &bytes)
}

pub fn load(
    path: &Path,
    model: &mut Rpin,
    adam: &mut Adam,
    inner: &Device,
) -> Result<Loaded, String> {
    let bytes = read(path)?;
    let (mut tensors, meta) = read_safetensors(&bytes).map_err(|e| err(path, e))?;
    if meta.get("format").map(String::as_str) != Some(FORMAT) {
        return Err(format!(
            "{} is not an rpin training checkpoint",
            path.display()
        ));
    }
    let num = |k: &str| -> Result<f64, String> {
        meta.get(k)
            .and_then(|v| v.parse::<f64>().ok())
            .ok_or_else(|| format!("{}: checkpoint lacks {k}", path.display()))
    };
    let settings: RunSettings =
        serde_json::from_str(meta.get("settings").map(String::as_str).unwrap_or(""))
            .map_err(|e| format!("{}: bad settings ({e})", path.display()))?;
    let moments: std::collections::HashMap<_, _> = tensors
        .iter()
        .filter(|(k, _)| k.starts_with("adam_"))
        .map(|(k, v)| (k.clone(), v.clone()))
        .collect();
    tensors.retain(|k, _| !k.starts_with("adam_"));
    load_into(model, tensors).map_err(|e| err(path, e))?;
    adam.import(&moments, inner);
    adam.t = num("adam_t")? as u64;
    Ok(Loaded {
        step: num("step")? as u64,
        elapsed_secs: num("elapsed_secs")?,
        settings,
    })
}

/// Writes the weights of a training checkpoint as an rpin weights file, with the training
/// budget in its metadata. An rpin weights file is rewritten in the current format instead
/// (its tensors and metadata unchanged). With `f16` every tensor is rounded to float16
/// ([`crate::model::weights::to_f16`]). Nothing is written unless the whole file could be made.
pub fn export_weights(checkpoint: &Path, out: &Path, f16: bool) -> Result<String, String> {
    let (bytes, what) = weights_of(checkpoint)?;
    let (bytes, what) = if f16 {
        let half = crate::model::weights::to_f16(&bytes).map_err(|e| err(checkpoint, e))?;
        (half, what + ", as float16")
    } else {
        (bytes, what)
    };
    write_atomic(out, &bytes)?;
    Ok(format!("wrote {} ({what})", out.display()))
}

/// The weights file for [`export_weights`] and what it holds, in words.
fn weights_of(checkpoint: &Path) -> Result<(Vec<u8>, String), String> {
    let bytes = read(checkpoint)?;
    if let Some(rewritten) =
        crate::model::weights::rewrite(&bytes).map_err(|e| err(checkpoint, e))?
    {
        let what = format!(
            "the weights of {}, with their checksum",
            checkpoint.display()
        );
        return Ok((rewritten, what));
    }
    let (_, meta) = read_safetensors(&bytes).map_err(|e| err(checkpoint, e))?;
    let settings: RunSettings = serde_json::from_str(
        meta.get("settings").map(String::as_str).unwrap_or(""),
    )
    .map_err(|e| {
        format!(
            "{}: not an rpin training checkpoint ({e})",
            checkpoint.display()
        )
    })?;
    let inner = Device::flex();
    let mut model = Rpin::new(&settings.model, 0, &inner)?;
    let mut adam = Adam::new(0.0);
    let c = load(checkpoint, &mut model, &mut adam, &inner)?;
    let samples = c.step * settings.batch as u64;
    let mut m = BTreeMap::new();
    m.insert("steps".into(), c.step.to_string());
    m.insert("samples".into(), samples.to_string());
    m.insert("batch".into(), settings.batch.to_string());
    m.insert("train_secs".into(), format!("{:.0}", c.elapsed_secs));
    let bytes = crate::model::weights::save_bytes(&mut model, m)?;
    let what = format!(
        "{} steps, {samples} samples, {:.0} s of training",
        c.step, c.elapsed_secs
    );
    Ok((bytes, what))
}

/// Checks a run's inputs before any data is made or any file is written, so bad input is an
/// error up front: an `--out` that is not a folder, a `--resume` without a readable checkpoint
/// of these settings, or `--init` weights that do not fit the model.
pub fn preflight(settings: &RunSettings, out: &Path, resume: bool) -> Result<(), String> {
    if out.exists() && !out.is_dir() {
        return Err(err(out, "exists and is not a folder"));
    }
    let cfg = &settings.model;
    if !cfg.is_phyre() {
        let frames = crate::sim::simb::SimbConfig::with_balls(cfg.max_num_objs).frames;
        if cfg.input_size + cfg.pred_size_train > frames {
            return Err(format!(
                "{} input and {} predicted frames do not fit a {frames}-frame SimB video (lower --pred-size-train)",
                cfg.input_size, cfg.pred_size_train
            ));
        }
    }
    let inner = Device::flex();
    let mut model = Rpin::new(&settings.model, 0, &inner)?;
    if resume {
        load_for_resume(out, settings, &mut model, &mut Adam::new(0.0), &inner)?;
    } else if let Some(init) = &settings.init {
        load_init(init, &mut model)?;
    }
    Ok(())
}

/// Loads the checkpoint of the run in `out` for `--resume`: it must be there and hold a run
/// with exactly these settings.
pub fn load_for_resume(
    out: &Path,
    settings: &RunSettings,
    model: &mut Rpin,
    adam: &mut Adam,
    inner: &Device,
) -> Result<Loaded, String> {
    let path = out.join("checkpoint.safetensors");
    if !path.exists() {
        return Err(format!(
            "--resume: {} holds no checkpoint.safetensors",
            out.display()
        ));
    }
    let c = load(&path, model, adam, inner)?;
    if c.settings != *settings {
        return Err(format!(
            "{} was written by a run with other settings; start a new --out or pass the same flags",
            path.display()
        ));
    }
    Ok(c)
}

/// Loads `--init` weights (rpin or official, `.safetensors` or `.pth`) into `model`.
pub fn load_init(init: &Path, model: &mut Rpin) -> Result<(), String> {
    use crate::model::weights::{config_of, read_file, same_architecture};
    let (tensors, meta) = read_file(init).map_err(|e| err(init, e))?;
    if let Ok(c) = config_of(&meta) {
        if !same_architecture(&c, &model.cfg) {
            return Err(format!(
                "{} holds a '{}' model, this run trains '{}'",
                init.display(),
                c.name,
                model.cfg.name
            ));
        }
    }
    load_into(model, tensors).map_err(|e| err(init, e))
}
