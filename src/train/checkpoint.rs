//! Training checkpoints: weights, BatchNorm statistics and Adam moments by name, plus the step
//! and the run settings. Written to a temporary file and renamed, so a checkpoint on disk is
//! always whole.

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::Device;

use super::optim::Adam;
use super::RunSettings;
use crate::model::weights::{export, load_into, read_safetensors, write_safetensors};
use crate::model::Rpin;

pub struct Loaded {
    pub step: u64,
    pub elapsed_secs: f64,
    pub settings: RunSettings,
}

pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), String> {
    use std::io::Write;
    let tmp = path.with_extension("tmp");
    let mut f = std::fs::File::create(&tmp).map_err(|e| format!("{}: {e}", tmp.display()))?;
    f.write_all(bytes)
        .and_then(|_| f.sync_all())
        .map_err(|e| format!("{}: {e}", tmp.display()))?;
    std::fs::rename(&tmp, path).map_err(|e| format!("{}: {e}", path.display()))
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
    meta.insert("format".into(), "rpin-checkpoint-v1".into());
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
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let (mut tensors, meta) =
        read_safetensors(&bytes).map_err(|e| format!("{}: {e}", path.display()))?;
    if meta.get("format").map(String::as_str) != Some("rpin-checkpoint-v1") {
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
    load_into(model, tensors).map_err(|e| format!("{}: {e}", path.display()))?;
    adam.import(&moments, inner);
    adam.t = num("adam_t")? as u64;
    Ok(Loaded {
        step: num("step")? as u64,
        elapsed_secs: num("elapsed_secs")?,
        settings,
    })
}

/// Writes the weights of a training checkpoint as an rpin weights file, with the training
/// budget in its metadata.
pub fn export_weights(checkpoint: &Path, out: &Path) -> Result<String, String> {
    let bytes = std::fs::read(checkpoint).map_err(|e| format!("{}: {e}", checkpoint.display()))?;
    let (_, meta) =
        read_safetensors(&bytes).map_err(|e| format!("{}: {e}", checkpoint.display()))?;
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
    let mut m = BTreeMap::new();
    m.insert("steps".into(), c.step.to_string());
    m.insert(
        "samples".into(),
        (c.step * settings.batch as u64).to_string(),
    );
    m.insert("batch".into(), settings.batch.to_string());
    m.insert("train_secs".into(), format!("{:.0}", c.elapsed_secs));
    let bytes = crate::model::weights::save_bytes(&mut model, m)?;
    write_atomic(out, &bytes)?;
    Ok(format!(
        "wrote {} ({} steps, {} samples, {:.0} s of training)",
        out.display(),
        c.step,
        c.step * settings.batch as u64,
        c.elapsed_secs
    ))
}
