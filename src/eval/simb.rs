//! The paper's SimB tables: error x1000 on [0, T] and [T, 2T] for the model and three
//! baselines computed on the same test windows.

use burn::tensor::Device;

use super::centre_errors;
use crate::data::simb::{fill_batch, SimbSet};
use crate::model::Rpin;
use crate::sim::simb::SimbConfig;

#[derive(Clone, Debug)]
pub struct Row {
    pub method: String,
    /// Mean error x1000 per rollout step.
    pub per_step: Vec<f64>,
}

impl Row {
    pub fn mean(&self, from: usize, to: usize) -> f64 {
        let s = &self.per_step[from.min(self.per_step.len())..to.min(self.per_step.len())];
        s.iter().sum::<f64>() / s.len().max(1) as f64
    }
}

/// The test windows: `per_video` fixed starts per video, spread over its length.
pub fn test_windows(set: &SimbSet, k: usize, t: usize, per_video: usize) -> Vec<(usize, usize)> {
    let mut out = Vec::new();
    for (v, video) in set.videos.iter().enumerate() {
        let n = video.positions.len();
        if n < k + t {
            continue;
        }
        let span = n - k - t;
        for j in 0..per_video {
            out.push((v, span * j / per_video.max(1)));
        }
    }
    out
}

/// Baseline errors for one window given its predicted centres `[T][O]`.
fn errors_of(set: &SimbSet, w: (usize, usize), k: usize, pred: &[Vec<[f32; 2]>]) -> Vec<f64> {
    let cfg = &set.cfg;
    let (wf, hf) = (cfg.width as f32, cfg.height as f32);
    let video = &set.videos[w.0];
    let o = cfg.radius.len();
    pred.iter()
        .enumerate()
        .map(|(t, p)| {
            let gt = &video.positions[w.1 + k + t];
            (0..o)
                .map(|i| {
                    let dx = ((p[i][0] - gt[i][0]) / wf) as f64;
                    let dy = ((p[i][1] - gt[i][1]) / hf) as f64;
                    dx * dx + dy * dy
                })
                .sum::<f64>()
                / o as f64
        })
        .collect()
}

pub fn baselines(set: &SimbSet, windows: &[(usize, usize)], k: usize, t: usize) -> Vec<Row> {
    let cfg = &set.cfg;
    let mut sums = [vec![0.0; t], vec![0.0; t], vec![0.0; t]];
    for &w in windows {
        let video = &set.videos[w.0];
        let last = &video.positions[w.1 + k - 1];
        let prev = &video.positions[w.1 + k - 2];
        let vel: Vec<[f32; 2]> = last
            .iter()
            .zip(prev)
            .map(|(a, b)| [a[0] - b[0], a[1] - b[1]])
            .collect();
        let copy: Vec<Vec<[f32; 2]>> = (0..t).map(|_| last.clone()).collect();
        let cv: Vec<Vec<[f32; 2]>> = (1..=t)
            .map(|s| {
                last.iter()
                    .zip(&vel)
                    .map(|(p, v)| [p[0] + v[0] * s as f32, p[1] + v[1] * s as f32])
                    .collect()
            })
            .collect();
        let walls = constant_velocity_with_walls(cfg, last, &vel, t);
        for (m, pred) in [copy, cv, walls].iter().enumerate() {
            for (s, e) in errors_of(set, w, k, pred).into_iter().enumerate() {
                sums[m][s] += e;
            }
        }
    }
    let n = windows.len().max(1) as f64;
    [
        "copy last",
        "constant velocity",
        "constant velocity + walls",
    ]
    .iter()
    .zip(sums)
    .map(|(name, s)| Row {
        method: name.to_string(),
        per_step: s.iter().map(|v| v / n * 1e3).collect(),
    })
    .collect()
}

/// The model's error per step on the windows (eval mode, batched).
pub fn model_row(
    model: &Rpin,
    set: &SimbSet,
    windows: &[(usize, usize)],
    t: usize,
    batch: usize,
    device: &Device,
    mut progress: impl FnMut(usize),
) -> Result<Row, String> {
    let k = model.cfg.input_size;
    let o = set.cfg.radius.len();
    let mut sums = vec![0.0; t];
    let mut done = 0;
    for chunk in windows.chunks(batch.max(1)) {
        let hb = fill_batch(set, chunk, &[], k, t, o);
        let (b, targets) = crate::data::to_device(&hb, device);
        let out = model.forward(&b, t, false, None)?;
        let host = |x: burn::tensor::Tensor<4>| {
            x.into_data()
                .convert::<f32>()
                .try_into_vec::<f32>()
                .unwrap_or_default()
        };
        let e = centre_errors(
            &host(out.boxes),
            &host(targets.boxes),
            &hb.valid,
            chunk.len(),
            t,
            o,
        );
        for row in e {
            for (s, v) in row.into_iter().enumerate() {
                sums[s] += v;
            }
        }
        done += chunk.len();
        progress(done);
    }
    let n = windows.len().max(1) as f64;
    Ok(Row {
        method: "rpin".into(),
        per_step: sums.iter().map(|v| v / n * 1e3).collect(),
    })
}

/// Table 1 layout: error x1000 on [0, T] and [T, 2T].
pub fn table(rows: &[Row], t: usize, caption: &str) -> String {
    let mut s = format!("{caption}\n\n| method | [0, T] | [T, 2T] |\n|---|---:|---:|\n");
    for r in rows {
        s += &format!(
            "| {} | {:.3} | {:.3} |\n",
            r.method,
            r.mean(0, t),
            r.mean(t, 2 * t)
        );
    }
    s
}

/// Table 3 layout (generalisation): error x1000 averaged over [0, 2T].
pub fn table_avg(rows: &[Row], t: usize, caption: &str) -> String {
    let mut s = format!("{caption}\n\n| method | [0, 2T] |\n|---|---:|\n");
    for r in rows {
        s += &format!("| {} | {:.3} |\n", r.method, r.mean(0, 2 * t));
    }
    s
}

/// The paper's Table 1 (SimB, 3 balls) and Table 3 (SimB-5, trained on 3) for `model`:
/// `videos` test videos of each, `per_video` windows each, error columns of `t` steps.
#[cfg(feature = "native")]
pub fn tables(
    model: &Rpin,
    videos: usize,
    per_video: usize,
    batch: usize,
    t: usize,
    device: &Device,
) -> Result<String, String> {
    use crate::data::simb::{TEST5_SEED, TEST_SEED};
    let k = model.cfg.input_size;
    let mut out = String::new();
    for (balls, seed) in [(3usize, TEST_SEED), (5, TEST5_SEED)] {
        let set = SimbSet::generate(&SimbConfig::with_balls(balls), videos, seed)
            .map_err(|e| e.to_string())?;
        let windows = test_windows(&set, k, 2 * t, per_video);
        if windows.is_empty() {
            return Err(format!(
                "no SimB-{balls} test window of {k} input and {} predicted frames fits a {}-frame video (lower --horizon)",
                2 * t,
                set.cfg.frames
            ));
        }
        let bar = crate::io::progress_bar(windows.len(), &format!("SimB-{balls}"), "windows");
        let mut rows = vec![model_row(
            model,
            &set,
            &windows,
            2 * t,
            batch,
            device,
            |d| bar.set_position(d as u64),
        )?];
        bar.finish_and_clear();
        rows.extend(baselines(&set, &windows, k, 2 * t));
        let name = if balls == 3 {
            "SimB".to_string()
        } else {
            format!("SimB-{balls}")
        };
        let caption = format!(
            "{name}: error x1000 of normalised box centres, {} test windows ({videos} videos, seed {seed}), k={k}, T={t}",
            windows.len()
        );
        out += &if balls == 3 {
            table(&rows, t, &caption)
        } else {
            table_avg(&rows, t, &caption)
        };
        out += "\n";
    }
    Ok(out)
}

/// Baseline predictor: every ball flies at constant velocity and reflects exactly off the table
/// walls (centre range `[r, W-1-r]`), ignoring ball-ball impacts. Returns the positions at
/// `t = 1, ..., steps` frames after the given state (`steps` entries; the start is not repeated).
/// `pos`, `vel` and `cfg.radius` must have the same length (missing radii count as 0).
pub fn constant_velocity_with_walls(
    cfg: &SimbConfig,
    pos: &[[f32; 2]],
    vel: &[[f32; 2]],
    steps: usize,
) -> Vec<Vec<[f32; 2]>> {
    let n = pos.len().min(vel.len());
    (1..=steps)
        .map(|t| {
            (0..n)
                .map(|k| {
                    let r = cfg.radius.get(k).copied().unwrap_or(0.0);
                    let range = cfg.centre_range(r);
                    let mut out = [0.0f32; 2];
                    for a in 0..2 {
                        let (lo, hi) = (range[a].0 as f64, range[a].1 as f64);
                        let x = pos[k][a] as f64 + vel[k][a] as f64 * t as f64;
                        out[a] = reflect_into(x, lo, hi) as f32;
                    }
                    out
                })
                .collect()
        })
        .collect()
}

/// Folds `x` into `[lo, hi]` as a point bouncing elastically between the two walls.
fn reflect_into(x: f64, lo: f64, hi: f64) -> f64 {
    let len = hi - lo;
    if len.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) || !x.is_finite() {
        return lo.max(x.min(hi));
    }
    let period = 2.0 * len;
    let m = (x - lo).rem_euclid(period);
    if m <= len {
        lo + m
    } else {
        lo + period - m
    }
}
