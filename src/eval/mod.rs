//! Evaluation as the paper reports it.

pub mod agree;
#[cfg(feature = "native")]
pub mod phyre;
pub mod simb;

use burn::tensor::Tensor;

/// Per sample and step, the official evaluator's position error: the valid-object mean of the
/// squared error, summed over x and y, of normalised box centres. `[B][T]`.
pub fn position_errors(pred: &Tensor<4>, gt: &Tensor<4>, valid: &[f32]) -> Vec<Vec<f64>> {
    let [b, t, o, _] = pred.dims();
    let host = |x: &Tensor<4>| {
        x.to_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap_or_default()
    };
    centre_errors(&host(pred), &host(gt), valid, b, t, o)
}

/// Host version of [`position_errors`]: `p`, `g` are `[B, T, O, 4]`, `valid` `[B, O]`.
pub fn centre_errors(
    p: &[f32],
    g: &[f32],
    valid: &[f32],
    b: usize,
    t: usize,
    o: usize,
) -> Vec<Vec<f64>> {
    (0..b)
        .map(|bi| {
            let v = &valid[bi * o..(bi + 1) * o];
            let vs: f64 = v.iter().map(|&x| x as f64).sum::<f64>().max(1e-12);
            (0..t)
                .map(|ti| {
                    let s: f64 = v
                        .iter()
                        .enumerate()
                        .map(|(oi, &vo)| {
                            let k = ((bi * t + ti) * o + oi) * 4;
                            let dx = (p[k] - g[k]) as f64;
                            let dy = (p[k + 1] - g[k + 1]) as f64;
                            vo as f64 * (dx * dx + dy * dy)
                        })
                        .sum();
                    s / vs
                })
                .collect()
        })
        .collect()
}
