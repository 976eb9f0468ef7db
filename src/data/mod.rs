//! Training and evaluation samples built from the sandbox: rendered frames, input boxes and
//! targets in the layout the model takes.

pub mod phyre;
pub mod simb;

use burn::tensor::{Device, Tensor, TensorData};

use crate::model::loss::Targets;
use crate::model::Batch;

/// One batch on the host, ready for `Tensor::from_data`.
#[derive(Default, Clone)]
pub struct HostBatch {
    pub batch: usize,
    pub k: usize,
    pub t: usize,
    pub objects: usize,
    pub height: usize,
    pub width: usize,
    /// `[B, k, 3, H, W]`.
    pub images: Vec<f32>,
    /// `[B, k, O, 4]` pixel x1, y1, x2, y2.
    pub boxes: Vec<f32>,
    /// `[B, T, O, 4]` normalised xc, yc, w, h.
    pub targets: Vec<f32>,
    /// `[B, O]`.
    pub valid: Vec<f32>,
    /// `[B, T, O, M*M]` binary masks; empty when the data has none.
    pub masks: Vec<f32>,
    /// `[B]` success labels; empty when the data has none.
    pub labels: Vec<f32>,
}

impl HostBatch {
    /// The batch cut into `parts` consecutive runs of samples, their sizes differing by at most
    /// one (data-parallel training gives one to each device).
    pub fn split(&self, parts: usize) -> Vec<HostBatch> {
        let parts = parts.clamp(1, self.batch.max(1));
        let per = |v: &[f32]| v.len() / self.batch.max(1);
        let mut out = Vec::with_capacity(parts);
        let mut start = 0;
        for i in 0..parts {
            let n = self.batch / parts + usize::from(i < self.batch % parts);
            let cut = |v: &[f32]| {
                let w = per(v);
                v[start * w..(start + n) * w].to_vec()
            };
            out.push(HostBatch {
                batch: n,
                images: cut(&self.images),
                boxes: cut(&self.boxes),
                targets: cut(&self.targets),
                valid: cut(&self.valid),
                masks: cut(&self.masks),
                labels: cut(&self.labels),
                ..*self
            });
            start += n;
        }
        out
    }
}

/// The first `objects` objects of each of `steps` steps of a flat `[T, O, per_object]` output
/// (the model pads every sample to its own object count).
pub fn unpad_objects(v: &[f32], steps: usize, objects: usize, per_object: usize) -> Vec<f32> {
    let padded = v.len() / (steps * per_object).max(1);
    (0..steps)
        .flat_map(|t| {
            let at = t * padded * per_object;
            v[at..at + objects.min(padded) * per_object].iter().copied()
        })
        .collect()
}

/// Host batch to model batch and targets on `device`.
pub fn to_device(b: &HostBatch, device: &Device) -> (Batch, Targets) {
    let images: Tensor<5> = Tensor::from_data(
        TensorData::new(b.images.clone(), [b.batch, b.k, 3, b.height, b.width]),
        device,
    );
    let batch = Batch::new(images, &b.boxes, &b.valid, b.objects);
    let targets = Targets {
        boxes: Tensor::from_data(
            TensorData::new(b.targets.clone(), [b.batch, b.t, b.objects, 4]),
            device,
        ),
        masks: (!b.masks.is_empty()).then(|| {
            let m = ((b.masks.len() / (b.batch * b.t * b.objects).max(1)) as f64).sqrt() as usize;
            Tensor::from_data(
                TensorData::new(b.masks.clone(), [b.batch, b.t, b.objects, m, m]),
                device,
            )
        }),
        valid: Tensor::from_data(
            TensorData::new(b.valid.clone(), [b.batch, b.objects]),
            device,
        ),
        seq_label: (!b.labels.is_empty())
            .then(|| Tensor::from_data(TensorData::new(b.labels.clone(), [b.batch]), device)),
    };
    (batch, targets)
}
