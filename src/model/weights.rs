//! Weights in and out: official `state_dict`s (safetensors, or `.pth` as the official trainer
//! saves them) and rpin's own files (safetensors with the model config inside, so a file can
//! never be loaded into the wrong architecture).

use std::collections::{BTreeMap, HashMap};
use std::fmt;

use burn::tensor::{Device, Tensor, TensorData};

use super::config::RpinConfig;
use super::layers::{Kind, Visitor};
use super::net::Rpin;

/// A tensor on the host, in the official layout.
#[derive(Clone, Debug)]
pub struct HostTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// Everything that is wrong with a weights file, each problem named.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WeightsError {
    /// Not a weights file at all, or cut short.
    #[error("unreadable weights: {0}")]
    Unreadable(String),
    /// Readable, but does not fit the model: every missing, unexpected or mis-shaped tensor
    /// (the message names the first few).
    #[error("weights do not fit the model ({} problems): {}", .0.len(), first_problems(.0))]
    Mismatch(Vec<String>),
    /// An rpin file made for another configuration.
    #[error("weights for another model: {0}")]
    WrongConfig(String),
}

/// The first problems of a mismatch, and how many more.
fn first_problems(problems: &[String]) -> String {
    const SHOWN: usize = 5;
    let mut text = problems[..problems.len().min(SHOWN)].join("; ");
    if problems.len() > SHOWN {
        text += &format!("; and {} more", problems.len() - SHOWN);
    }
    text
}

pub type TensorMap = HashMap<String, HostTensor>;

fn is_counter(name: &str) -> bool {
    name.ends_with("num_batches_tracked")
}

/// Little-endian float32 bytes as values.
pub fn f32s_le(raw: &[u8]) -> Vec<f32> {
    raw.chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

/// Float64 bytes (in the byte order `decode` reads) narrowed to f32.
fn f64s_as_f32(raw: &[u8], decode: fn([u8; 8]) -> f64) -> Vec<f32> {
    raw.chunks_exact(8)
        .map(|c| decode(c.try_into().unwrap_or([0; 8])) as f32)
        .collect()
}

fn not_float(name: &str, dtype: impl fmt::Debug) -> WeightsError {
    WeightsError::Unreadable(format!(
        "tensor {name} has dtype {dtype:?}; a float type expected"
    ))
}

/// Metadata key of the checksum that rpin's files carry: FNV-1a over every tensor (name,
/// dtype, shape, bytes, in name order) and every other metadata entry.
pub const CHECKSUM_KEY: &str = "rpin_checksum";

fn checksum<'a>(
    tensors: impl IntoIterator<Item = (&'a str, String, &'a [usize], &'a [u8])>,
    meta: &BTreeMap<String, String>,
) -> String {
    let mut h = crate::hash::Fnv64::new();
    let mut field = |b: &[u8]| {
        h.update(&(b.len() as u64).to_le_bytes());
        h.update(b);
    };
    let mut tensors: Vec<_> = tensors.into_iter().collect();
    tensors.sort_by(|a, b| a.0.cmp(b.0));
    for (name, dtype, shape, data) in tensors {
        field(name.as_bytes());
        field(dtype.as_bytes());
        let dims: Vec<u8> = shape
            .iter()
            .flat_map(|d| (*d as u64).to_le_bytes())
            .collect();
        field(&dims);
        field(data);
    }
    for (k, v) in meta.iter().filter(|(k, _)| k.as_str() != CHECKSUM_KEY) {
        field(k.as_bytes());
        field(v.as_bytes());
    }
    format!("fnv1a64:{:016x}", h.finish())
}

/// Reads a safetensors file into host tensors. Integer tensors (BatchNorm's
/// `num_batches_tracked`) are skipped; float16, bfloat16 and float64 become f32. An rpin file
/// (weights or checkpoint) must carry its checksum and match it; other files (official state
/// dicts) have none to check.
pub fn read_safetensors(
    bytes: &[u8],
) -> Result<(TensorMap, BTreeMap<String, String>), WeightsError> {
    read_checked(bytes, true)
}

/// [`read_safetensors`]; with `require` false an rpin file may lack its checksum (one that has
/// it must still match).
fn read_checked(
    bytes: &[u8],
    require: bool,
) -> Result<(TensorMap, BTreeMap<String, String>), WeightsError> {
    use safetensors::{Dtype, SafeTensors};
    let (_, header) = SafeTensors::read_metadata(bytes)
        .map_err(|e| WeightsError::Unreadable(format!("not a safetensors file ({e})")))?;
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| WeightsError::Unreadable(format!("corrupt safetensors file ({e})")))?;
    let meta: BTreeMap<String, String> = header
        .metadata()
        .clone()
        .unwrap_or_default()
        .into_iter()
        .collect();
    let views = st.tensors();
    // PyTorch's safetensors files carry `format: pt`; rpin's checkpoints `rpin-checkpoint-v1`.
    let rpin_file = require
        && (meta.contains_key(FORMAT_KEY)
            || meta.get("format").is_some_and(|f| f.starts_with("rpin-")));
    match meta.get(CHECKSUM_KEY) {
        None if rpin_file => {
            return Err(WeightsError::Unreadable(
                "rpin file without its checksum (damaged, or written before rpin kept checksums; `rpin model export --checkpoint FILE --out NEW` rewrites a weights file)".into(),
            ))
        }
        None => {}
        Some(stored) => {
            let actual = checksum(
                views.iter().map(|(n, v)| {
                    (n.as_str(), format!("{:?}", v.dtype()), v.shape(), v.data())
                }),
                &meta,
            );
            if *stored != actual {
                return Err(WeightsError::Unreadable(format!(
                    "checksum mismatch (stored {stored}, data gives {actual}): the file is corrupt"
                )));
            }
        }
    }
    let mut out = TensorMap::new();
    for (name, view) in views {
        let raw = view.data();
        let data: Vec<f32> = match view.dtype() {
            Dtype::F32 => f32s_le(raw),
            Dtype::F64 => f64s_as_f32(raw, f64::from_le_bytes),
            Dtype::F16 => raw
                .chunks_exact(2)
                .map(|c| half::f16::from_le_bytes([c[0], c[1]]).to_f32())
                .collect(),
            Dtype::BF16 => raw
                .chunks_exact(2)
                .map(|c| half::bf16::from_le_bytes([c[0], c[1]]).to_f32())
                .collect(),
            Dtype::I64 | Dtype::I32 if is_counter(&name) => continue,
            other => return Err(not_float(&name, other)),
        };
        let shape = view.shape().to_vec();
        out.insert(name, HostTensor { shape, data });
    }
    Ok((out, meta))
}

/// Reads an official checkpoint (`torch.save({'arch', 'model': state_dict})`), stripping the
/// `module.` prefix that `DataParallel` adds.
#[cfg(feature = "native")]
pub fn read_pth(path: &std::path::Path) -> Result<TensorMap, WeightsError> {
    use pytorch_reader::{DType, PytorchReader};
    let reader = PytorchReader::with_top_level_key(path, "model")
        .or_else(|_| PytorchReader::new(path))
        .map_err(|e| WeightsError::Unreadable(format!("not a PyTorch checkpoint ({e})")))?;
    let mut out = TensorMap::new();
    for (name, t) in reader.tensors() {
        let name = name.strip_prefix("module.").unwrap_or(name).to_string();
        if is_counter(&name) {
            continue;
        }
        let raw = t
            .read()
            .map_err(|e| WeightsError::Unreadable(e.to_string()))?;
        let data = match t.dtype() {
            DType::F32 => raw
                .chunks_exact(4)
                .map(|c| f32::from_ne_bytes([c[0], c[1], c[2], c[3]]))
                .collect(),
            DType::F64 => f64s_as_f32(&raw, f64::from_ne_bytes),
            other => return Err(not_float(&name, other)),
        };
        let shape = t.shape().to_vec();
        out.insert(name, HostTensor { shape, data });
    }
    Ok(out)
}

/// Reads any supported weights file from disk: `.pth` (zip) or safetensors. Errors do not
/// repeat the path: callers name it once.
#[cfg(feature = "native")]
pub fn read_file(
    path: &std::path::Path,
) -> Result<(TensorMap, BTreeMap<String, String>), WeightsError> {
    let bytes = std::fs::read(path).map_err(|e| WeightsError::Unreadable(e.to_string()))?;
    if bytes.starts_with(b"PK\x03\x04") || bytes.first() == Some(&0x80) {
        Ok((read_pth(path)?, BTreeMap::new()))
    } else {
        read_safetensors(&bytes)
    }
}

/// [`load_bytes`] for a file of any supported format (`.pth` or safetensors).
#[cfg(feature = "native")]
pub fn load_file(
    path: &std::path::Path,
    expect: Option<&RpinConfig>,
    device: &Device,
) -> Result<Rpin, WeightsError> {
    let (tensors, meta) = read_file(path)?;
    from_tensors(tensors, &meta, expect, device)
}

/// Weights for `cfg`'s kind of model: SimB weights must be `cfg`; PHYRE weights may be of any
/// size (an rpin file's own config decides, and it must be a PHYRE model; an official state
/// dict, with no rpin config inside, is read as `cfg`).
#[cfg(feature = "native")]
pub fn load_file_for(
    path: &std::path::Path,
    cfg: &RpinConfig,
    device: &Device,
) -> Result<Rpin, WeightsError> {
    if !cfg.is_phyre() {
        return load_file(path, Some(cfg), device);
    }
    let (tensors, meta) = read_file(path)?;
    let expect = (!meta.contains_key(FORMAT_KEY)).then_some(cfg);
    let model = from_tensors(tensors, &meta, expect, device)?;
    if !model.cfg.is_phyre() {
        return Err(WeightsError::WrongConfig(format!(
            "holds a '{}' model, not a PHYRE one",
            model.cfg.name
        )));
    }
    Ok(model)
}

struct Loader<'a> {
    src: &'a mut TensorMap,
    device: Device,
    problems: Vec<String>,
}

impl Loader<'_> {
    fn take(&mut self, name: &str, expected: &[usize]) -> Option<Vec<f32>> {
        match self.src.remove(name) {
            None => {
                self.problems.push(format!(
                    "missing tensor {name} (expected shape {expected:?})"
                ));
                None
            }
            Some(t) if t.shape != expected => {
                self.problems.push(format!(
                    "tensor {name} has shape {:?}, expected {expected:?}",
                    t.shape
                ));
                None
            }
            Some(t) if t.data.len() != expected.iter().product::<usize>() => {
                self.problems
                    .push(format!("tensor {name} holds too few values"));
                None
            }
            Some(t) => Some(t.data),
        }
    }

    fn fresh<const D: usize>(&self, data: Vec<f32>, shape: [usize; D], kind: Kind) -> Tensor<D> {
        let t = Tensor::from_data(TensorData::new(data, shape), &self.device);
        if kind == Kind::Param {
            super::layers::leaf(t)
        } else {
            t
        }
    }
}

impl Visitor for Loader<'_> {
    fn tensor1(&mut self, name: &str, t: &mut Tensor<1>, kind: Kind) {
        let shape = t.dims();
        if let Some(d) = self.take(name, &shape) {
            *t = self.fresh(d, shape, kind);
        }
    }
    fn tensor4(&mut self, name: &str, t: &mut Tensor<4>) {
        let shape = t.dims();
        if let Some(d) = self.take(name, &shape) {
            *t = self.fresh(d, shape, Kind::Param);
        }
    }
    fn linear_weight(&mut self, name: &str, t: &mut Tensor<2>) {
        let [din, dout] = t.dims();
        if let Some(d) = self.take(name, &[dout, din]) {
            // Official [out, in] -> stored [in, out].
            let mut tr = vec![0f32; d.len()];
            for o in 0..dout {
                for i in 0..din {
                    tr[i * dout + o] = d[o * din + i];
                }
            }
            *t = self.fresh(tr, [din, dout], Kind::Param);
        }
    }
}

/// Loads official-named tensors into the model; every problem is reported at once and the
/// model is left untouched unless all tensors fit.
pub fn load_into(model: &mut Rpin, mut tensors: TensorMap) -> Result<(), WeightsError> {
    // Check first on a copy of the shapes, so a failed load changes nothing.
    let expected = named_shapes(model);
    let mut problems = Vec::new();
    for (name, shape) in &expected {
        match tensors.get(name) {
            None => problems.push(format!("missing tensor {name} (expected shape {shape:?})")),
            Some(t) if &t.shape != shape => problems.push(format!(
                "tensor {name} has shape {:?}, expected {shape:?}",
                t.shape
            )),
            Some(t) if t.data.len() != shape.iter().product::<usize>() => {
                problems.push(format!("tensor {name} holds too few values"))
            }
            Some(t) if t.data.iter().any(|v| !v.is_finite()) => {
                problems.push(format!("tensor {name} holds NaN or infinite values"))
            }
            _ => {}
        }
    }
    let known: std::collections::HashSet<&String> = expected.iter().map(|(n, _)| n).collect();
    let mut unexpected: Vec<&String> = tensors.keys().filter(|k| !known.contains(k)).collect();
    unexpected.sort();
    for k in unexpected {
        problems.push(format!(
            "unexpected tensor {k} (shape {:?})",
            tensors[k].shape
        ));
    }
    if !problems.is_empty() {
        return Err(WeightsError::Mismatch(problems));
    }
    let mut loader = Loader {
        src: &mut tensors,
        device: model.device(),
        problems: Vec::new(),
    };
    model.visit(&mut loader);
    if loader.problems.is_empty() {
        Ok(())
    } else {
        Err(WeightsError::Mismatch(loader.problems))
    }
}

struct Shapes(Vec<(String, Vec<usize>)>, usize, usize);

impl Visitor for Shapes {
    fn tensor1(&mut self, name: &str, t: &mut Tensor<1>, kind: Kind) {
        let n = t.dims()[0];
        if kind == Kind::Param {
            self.1 += n;
        } else {
            self.2 += n;
        }
        self.0.push((name.to_string(), vec![n]));
    }
    fn tensor4(&mut self, name: &str, t: &mut Tensor<4>) {
        let s = t.dims();
        self.1 += s.iter().product::<usize>();
        self.0.push((name.to_string(), s.to_vec()));
    }
    fn linear_weight(&mut self, name: &str, t: &mut Tensor<2>) {
        let [i, o] = t.dims();
        self.1 += i * o;
        self.0.push((name.to_string(), vec![o, i]));
    }
}

/// Every tensor name with its official shape.
pub fn named_shapes(model: &mut Rpin) -> Vec<(String, Vec<usize>)> {
    let mut s = Shapes(Vec::new(), 0, 0);
    model.visit(&mut s);
    s.0
}

/// (trainable parameters, BatchNorm buffer elements).
pub fn param_count(model: &mut Rpin) -> (usize, usize) {
    let mut s = Shapes(Vec::new(), 0, 0);
    model.visit(&mut s);
    (s.1, s.2)
}

struct Exporter(Vec<(String, HostTensor)>);

impl HostTensor {
    /// A tensor's shape and values, read back to the host.
    pub fn of<const D: usize>(t: &Tensor<D>) -> Self {
        HostTensor {
            shape: t.dims().to_vec(),
            data: t
                .to_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .unwrap_or_default(),
        }
    }
}

impl Visitor for Exporter {
    fn tensor1(&mut self, name: &str, t: &mut Tensor<1>, _: Kind) {
        self.0.push((name.into(), HostTensor::of(t)));
    }
    fn tensor4(&mut self, name: &str, t: &mut Tensor<4>) {
        self.0.push((name.into(), HostTensor::of(t)));
    }
    fn linear_weight(&mut self, name: &str, t: &mut Tensor<2>) {
        let [din, dout] = t.dims();
        let d = HostTensor::of(t).data;
        let mut tr = vec![0f32; d.len()];
        for i in 0..din {
            for o in 0..dout {
                tr[o * din + i] = d[i * dout + o];
            }
        }
        self.0.push((
            name.into(),
            HostTensor {
                shape: vec![dout, din],
                data: tr,
            },
        ));
    }
}

/// All tensors under official names and layouts.
pub fn export(model: &mut Rpin) -> Vec<(String, HostTensor)> {
    let mut e = Exporter(Vec::new());
    model.visit(&mut e);
    e.0
}

pub const FORMAT_KEY: &str = "rpin_format";
pub const FORMAT_VALUE: &str = "rpin-weights-v1";
pub const CONFIG_KEY: &str = "rpin_config";

/// Serialises named tensors as safetensors with the given metadata and their checksum.
pub fn write_safetensors(
    tensors: &[(String, HostTensor)],
    metadata: BTreeMap<String, String>,
) -> Result<Vec<u8>, String> {
    let encoded = tensors
        .iter()
        .map(|(n, t)| {
            let bytes = t.data.iter().flat_map(|v| v.to_le_bytes()).collect();
            (n.clone(), safetensors::Dtype::F32, t.shape.clone(), bytes)
        })
        .collect();
    write_encoded(encoded, metadata)
}

/// Tensors already encoded as (name, dtype, shape, little-endian bytes), serialised with the
/// metadata and their checksum.
fn write_encoded(
    tensors: Vec<(String, safetensors::Dtype, Vec<usize>, Vec<u8>)>,
    mut metadata: BTreeMap<String, String>,
) -> Result<Vec<u8>, String> {
    use safetensors::tensor::{serialize, TensorView};
    let sum = checksum(
        tensors
            .iter()
            .map(|(n, d, s, b)| (n.as_str(), format!("{d:?}"), s.as_slice(), b.as_slice())),
        &metadata,
    );
    metadata.insert(CHECKSUM_KEY.into(), sum);
    let views = tensors
        .iter()
        .map(|(n, d, s, b)| {
            TensorView::new(*d, s.clone(), b)
                .map(|v| (n.clone(), v))
                .map_err(|e| e.to_string())
        })
        .collect::<Result<Vec<_>, _>>()?;
    serialize(views, Some(metadata.into_iter().collect())).map_err(|e| e.to_string())
}

/// A weights file with every tensor rounded to float16 (to nearest, ties to even: IEEE 754's
/// default, which `half` implements), metadata unchanged and a checksum of the new bytes. Half
/// the download for the page; a value beyond float16's range (65504) is an error rather than an
/// infinity the loader would refuse later.
pub fn to_f16(bytes: &[u8]) -> Result<Vec<u8>, WeightsError> {
    let (tensors, meta) = read_safetensors(bytes)?;
    let mut named: Vec<(String, HostTensor)> = tensors.into_iter().collect();
    named.sort_by(|a, b| a.0.cmp(&b.0));
    let mut encoded = Vec::with_capacity(named.len());
    for (name, t) in named {
        let mut raw = Vec::with_capacity(2 * t.data.len());
        for &v in &t.data {
            let h = half::f16::from_f32(v);
            if v.is_finite() && !h.is_finite() {
                return Err(WeightsError::Unreadable(format!(
                    "tensor {name} holds {v}, beyond float16's range"
                )));
            }
            raw.extend_from_slice(&h.to_le_bytes());
        }
        encoded.push((name, safetensors::Dtype::F16, t.shape, raw));
    }
    write_encoded(encoded, meta).map_err(WeightsError::Unreadable)
}

/// rpin's weights file: the official-named tensors plus the config that built them.
pub fn save_bytes(model: &mut Rpin, extra: BTreeMap<String, String>) -> Result<Vec<u8>, String> {
    let mut meta = extra;
    meta.insert(FORMAT_KEY.into(), FORMAT_VALUE.into());
    meta.insert(
        CONFIG_KEY.into(),
        serde_json::to_string(&model.cfg).map_err(|e| e.to_string())?,
    );
    write_safetensors(&export(model), meta)
}

/// An rpin weights file rewritten in the current format, with its checksum; tensor values,
/// names, shapes and metadata unchanged. `None` for any other file.
pub fn rewrite(bytes: &[u8]) -> Result<Option<Vec<u8>>, WeightsError> {
    let (tensors, meta) = read_checked(bytes, false)?;
    if meta.get(FORMAT_KEY).map(String::as_str) != Some(FORMAT_VALUE) {
        return Ok(None);
    }
    let mut tensors: Vec<(String, HostTensor)> = tensors.into_iter().collect();
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    write_safetensors(&tensors, meta)
        .map(Some)
        .map_err(WeightsError::Unreadable)
}

/// The config stored in an rpin weights file.
pub fn config_of(meta: &BTreeMap<String, String>) -> Result<RpinConfig, WeightsError> {
    if meta.get(FORMAT_KEY).map(String::as_str) != Some(FORMAT_VALUE) {
        return Err(WeightsError::Unreadable(
            "no rpin config inside (an official state_dict needs --config)".into(),
        ));
    }
    let text = meta
        .get(CONFIG_KEY)
        .ok_or_else(|| WeightsError::Unreadable("rpin file without its config".into()))?;
    serde_json::from_str(text)
        .map_err(|e| WeightsError::Unreadable(format!("stored config is invalid ({e})")))
}

/// Builds the model stored in an rpin weights file. With `expect`, the stored config must be
/// that one.
pub fn load_bytes(
    bytes: &[u8],
    expect: Option<&RpinConfig>,
    device: &Device,
) -> Result<Rpin, WeightsError> {
    let (tensors, meta) = read_safetensors(bytes)?;
    from_tensors(tensors, &meta, expect, device)
}

/// Builds a model from read tensors: rpin's stored config, or `expect` for an official state
/// dict. With `expect`, a stored config must be that architecture.
pub fn from_tensors(
    tensors: TensorMap,
    meta: &BTreeMap<String, String>,
    expect: Option<&RpinConfig>,
    device: &Device,
) -> Result<Rpin, WeightsError> {
    let cfg = match config_of(meta) {
        Ok(c) => c,
        Err(e) => match expect {
            Some(c) => {
                if meta.contains_key(CONFIG_KEY) {
                    return Err(e);
                }
                c.clone()
            }
            None => return Err(e),
        },
    };
    if let Some(want) = expect {
        if !same_architecture(want, &cfg) {
            return Err(WeightsError::WrongConfig(format!(
                "the file holds a '{}' model, '{}' was asked for",
                cfg.name, want.name
            )));
        }
    }
    let mut model = Rpin::new(&cfg, 0, device).map_err(WeightsError::WrongConfig)?;
    load_into(&mut model, tensors)?;
    Ok(model)
}

/// Two configs build the same tensors (names and shapes), whatever their training settings.
pub fn same_architecture(a: &RpinConfig, b: &RpinConfig) -> bool {
    let strip = |c: &RpinConfig| {
        let mut c = c.clone();
        c.name.clear();
        c.pred_size_train = 0;
        c.pred_size_test = 0;
        c.loss = RpinConfig::simb().loss;
        c.solver = RpinConfig::simb().solver;
        c
    };
    strip(a) == strip(b)
}
