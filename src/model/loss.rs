//! The official training loss (`rpin/trainer.py: Trainer.loss`).

use burn::tensor::{Device, Tensor, TensorData};

use super::config::RpinConfig;
use super::net::Outputs;

/// Discount weights `w_t = tau^t / sum tau^t'` for `steps` steps, where tau rises linearly from
/// `DISCOUNT_TAU^(1/PRED_SIZE_TRAIN)` to 1 as `iteration` (in samples) goes to `MAX_ITERS`.
/// Computed in float32 as the official code does.
pub fn step_weights(cfg: &RpinConfig, iteration: u64, steps: usize) -> Vec<f32> {
    let init_tau = cfg.loss.discount_tau.powf(1.0 / cfg.pred_size_train as f64);
    let frac = iteration as f64 / cfg.solver.max_iters.max(1) as f64;
    let tau = (init_tau + frac * (1.0 - init_tau)) as f32;
    let pows: Vec<f32> = (0..steps).map(|t| tau.powf(t as f32)).collect();
    let sum: f32 = pows.iter().sum();
    pows.iter().map(|p| p / sum).collect()
}

/// Targets for one batch.
pub struct Targets {
    /// `[B, T, O, 4]` normalised (xc, yc, w, h).
    pub boxes: Tensor<4>,
    /// `[B, T, O, M, M]` binary masks, when the model has a mask head.
    pub masks: Option<Tensor<5>>,
    /// `[B, O]` 1 for real objects.
    pub valid: Tensor<2>,
    /// `[B]` success labels, when the model has a classifier.
    pub seq_label: Option<Tensor<1>>,
}

pub struct LossParts {
    pub total: Tensor<1>,
    pub position: Tensor<1>,
    /// `[T, 4]` position error per step before discounting (x, y, w, h).
    pub position_per_step: Tensor<2>,
    pub mask_weighted: Option<Tensor<1>>,
    /// `[T]` mask BCE per step.
    pub mask_per_step: Option<Tensor<1>>,
    pub seq_weighted: Option<Tensor<1>>,
    pub seq_bce: Option<Tensor<1>>,
}

fn bce<const D: usize>(p: Tensor<D>, y: Tensor<D>) -> Tensor<D> {
    // The value as PyTorch's: each log clamped (at f32's smallest normal number, -87.3, where
    // PyTorch uses -100: they differ only for probabilities below 1e-38).
    let tiny = f32::MIN_POSITIVE as f64;
    let pd = p.clone().detach();
    let lp = pd.clone().clamp_min(tiny).log();
    let lq = pd.clone().neg().add_scalar(1.0).clamp_min(tiny).log();
    let value = (y.clone() * lp + y.clone().neg().add_scalar(1.0) * lq).neg();
    // The gradient as PyTorch's `binary_cross_entropy_backward`: (p - y) / max(p (1 - p), 1e-12),
    // which stays finite where p saturates to 0 or 1 and damps pixels whose p(1 - p) underflows.
    let coef = (pd.clone() - y) / (pd.clone() * pd.clone().neg().add_scalar(1.0)).clamp_min(1e-12);
    value + (p - pd) * coef
}

pub fn loss(
    cfg: &RpinConfig,
    out: &Outputs,
    tg: &Targets,
    iteration: u64,
    device: &Device,
) -> Result<LossParts, String> {
    let [b, t, o, _] = out.boxes.dims();
    if tg.boxes.dims() != [b, t, o, 4] {
        return Err(format!(
            "target boxes have shape {:?}, predictions {:?}",
            tg.boxes.dims(),
            out.boxes.dims()
        ));
    }
    let valid = tg.valid.clone();
    let vsum = valid.clone().sum_dim(1).reshape([b, 1, 1]); // [B,1,1]
    let e = (out.boxes.clone() - tg.boxes.clone()).powi_scalar(2);
    let e = e * valid.clone().reshape([b, 1, o, 1]);
    let per = e.sum_dim(2).reshape([b, t, 4]) / vsum.clone();
    let per = per.mul_scalar(cfg.loss.position_loss_weight);
    let per_step = per.mean_dim(0).reshape([t, 4]);
    let w = step_weights(cfg, iteration, t);
    let w: Tensor<2> = Tensor::from_data(TensorData::new(w, [t, 1]), device);
    let position = (per_step.clone() * w).sum();
    let mut total = position.clone();

    let (mut mask_weighted, mut mask_per_step) = (None, None);
    if cfg.loss.mask_loss_weight > 0.0 {
        if let (Some(pm), Some(gm)) = (&out.masks, &tg.masks) {
            let [_, _, _, m, _] = pm.dims();
            let l = bce(pm.clone(), gm.clone())
                .mean_dims(&[3, 4])
                .reshape([b, t, o]);
            let l =
                (l * valid.clone().reshape([b, 1, o])).sum_dim(2) / vsum.clone().reshape([b, 1, 1]);
            let l = l.reshape([b, t]).mean_dim(0).reshape([t]);
            let _ = m;
            // The official (T,) x (T,1) broadcast cancels the discount: a plain sum over steps.
            let mw = l.clone().sum().mul_scalar(cfg.loss.mask_loss_weight);
            total = total + mw.clone();
            mask_weighted = Some(mw);
            mask_per_step = Some(l);
        }
    }
    let (mut seq_weighted, mut seq_bce) = (None, None);
    if cfg.loss.seq_cls_loss_weight > 0.0 {
        if let (Some(s), Some(y)) = (&out.score, &tg.seq_label) {
            let l = bce(s.clone(), y.clone()).mean();
            let sw = l.clone().mul_scalar(cfg.loss.seq_cls_loss_weight);
            total = total + sw.clone();
            seq_weighted = Some(sw);
            seq_bce = Some(l);
        }
    }
    Ok(LossParts {
        total,
        position,
        position_per_step: per_step,
        mask_weighted,
        mask_per_step,
        seq_weighted,
        seq_bce,
    })
}

// Needs autodiff, which only the native build enables.
#[cfg(all(test, feature = "native"))]
mod tests {
    use super::*;
    use burn::tensor::TensorData;

    /// The gradient is PyTorch's `(p - y) / max(p (1 - p), 1e-12)`, saturated probabilities
    /// included, and the value its clamped-log BCE.
    #[test]
    fn bce_gradient_is_pytorchs() {
        let device = Device::flex().autodiff();
        let ps = [1e-14f32, 0.3, 0.5, 0.999, 1.0, 0.0];
        let ys = [1f32, 0.0, 1.0, 1.0, 0.0, 1.0];
        let p: Tensor<1> =
            Tensor::from_data(TensorData::new(ps.to_vec(), [6]), &device).require_grad();
        let y: Tensor<1> = Tensor::from_data(TensorData::new(ys.to_vec(), [6]), &device);
        let l = bce(p.clone(), y);
        let value = l
            .clone()
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap();
        let g = p.grad(&l.sum().backward()).unwrap();
        let g = g
            .into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap();
        for i in 0..6 {
            let (p, y) = (ps[i] as f64, ys[i] as f64);
            let want = (p - y) / (p * (1.0 - p)).max(1e-12);
            assert!(
                (g[i] as f64 - want).abs() <= 1e-5 * want.abs().max(1.0),
                "p {p} y {y}: {} vs {want}",
                g[i]
            );
            let tiny = f32::MIN_POSITIVE as f64;
            let v = -(y * p.max(tiny).ln() + (1.0 - y) * (1.0 - p).max(tiny).ln());
            assert!(
                (value[i] as f64 - v).abs() <= 1e-4 * v.max(1.0),
                "p {p} y {y}"
            );
        }
    }
}
