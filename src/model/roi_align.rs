//! torchvision's `roi_align` with `aligned=False`, as two batched matmuls.
//!
//! Bilinear sampling factorises into a row weight and a column weight, and the average over a
//! bin's samples factorises the same way, so each RoI's output is `Ay · F · Axᵀ` where
//! `Ay: [P, H]` and `Ax: [P, W]` hold the summed sample weights. The weights depend only on the
//! boxes (a few hundred numbers per RoI) and are built on the host; every feature-sized operation
//! is a tensor op, and gradients flow to the feature map as in torchvision.

use burn::tensor::{Device, Tensor, TensorData};

/// One RoI: image index into the feature batch, then x1, y1, x2, y2 in input pixels.
pub type Roi = [f32; 5];

/// Summed bilinear weights along one axis for every (bin, sample), as torchvision computes them.
fn axis_weights(
    start: f32,
    end: f32,
    pooled: usize,
    sampling_ratio: i32,
    size: usize,
    out: &mut [f32],
) {
    let roi_len = (end - start).max(1.0);
    let bin = roi_len / pooled as f32;
    let grid = if sampling_ratio > 0 {
        sampling_ratio as usize
    } else {
        (roi_len / pooled as f32).ceil().max(1.0) as usize
    };
    let inv = 1.0 / grid as f32;
    let limit = size as f32;
    for p in 0..pooled {
        let row = &mut out[p * size..(p + 1) * size];
        for g in 0..grid {
            let mut c = start + p as f32 * bin + (g as f32 + 0.5) * bin / grid as f32;
            if c < -1.0 || c > limit {
                continue;
            }
            if c <= 0.0 {
                c = 0.0;
            }
            let mut lo = c as usize;
            let hi;
            if lo >= size - 1 {
                lo = size - 1;
                hi = size - 1;
                c = lo as f32;
            } else {
                hi = lo + 1;
            }
            let l = c - lo as f32;
            row[lo] += (1.0 - l) * inv;
            row[hi] += l * inv;
        }
    }
}

/// `features`: `[M, C, H, W]`; returns `[R, C, P, P]`.
pub fn roi_align(
    features: Tensor<4>,
    rois: &[Roi],
    pooled: usize,
    spatial_scale: f32,
    sampling_ratio: i32,
) -> Tensor<4> {
    let device: Device = features.device();
    let [m, c, h, w] = features.dims();
    let r = rois.len();
    let mut ay = vec![0f32; r * pooled * h];
    let mut ax = vec![0f32; r * pooled * w];
    let mut idx = Vec::with_capacity(r);
    for (k, roi) in rois.iter().enumerate() {
        let img = (roi[0].max(0.0) as usize).min(m - 1);
        idx.push(img as i64);
        axis_weights(
            roi[2] * spatial_scale,
            roi[4] * spatial_scale,
            pooled,
            sampling_ratio,
            h,
            &mut ay[k * pooled * h..(k + 1) * pooled * h],
        );
        axis_weights(
            roi[1] * spatial_scale,
            roi[3] * spatial_scale,
            pooled,
            sampling_ratio,
            w,
            &mut ax[k * pooled * w..(k + 1) * pooled * w],
        );
    }
    let ay: Tensor<3> = Tensor::from_data(TensorData::new(ay, [r, pooled, h]), &device);
    // Ax is stored transposed, `[R, W, P]`, ready for the right-hand product.
    let ax: Tensor<3> = Tensor::from_data(TensorData::new(ax, [r, pooled, w]), &device);
    let ax_t = ax.swap_dims(1, 2);
    let idx = super::layers::indices(idx, &device);
    // Each RoI's image, `[R, C*H, W]`, gathered as rows of a 2-D view: burn-flex gathers and
    // scatter-adds (the backward) whole rows there, element by element for 4-D tensors (that
    // scatter was 5 % of a SimB encoder's step).
    let f = features
        .reshape([m, c * h * w])
        .select(0, idx)
        .reshape([r, c * h, w]);
    // [R*C... ] products: F·Axᵀ then Ay·(F·Axᵀ), batched over RoIs.
    let fx = f.matmul(ax_t); // [R, C*H, P]
    let fx = fx
        .reshape([r, c, h, pooled])
        .swap_dims(1, 2)
        .reshape([r, h, c * pooled]); // [R, H, C*P]
    let out = ay.matmul(fx); // [R, P, C*P]
    out.reshape([r, pooled, c, pooled]).swap_dims(1, 2) // [R, C, P, P]
}
