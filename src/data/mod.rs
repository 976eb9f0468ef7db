//! Training and evaluation samples built from the sandbox: rendered frames, input boxes and
//! targets in the layout the model takes.

#[cfg(feature = "native")]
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
