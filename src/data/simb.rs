//! SimB samples as the official `SimB` dataset builds them: k input frames with their boxes,
//! then T target boxes in normalised (xc, yc, w, h), with the official flip augmentation.

use super::HostBatch;
use crate::render::{render_simb_f32, simb_boxes};
use crate::sim::simb::{generate, video_seed, SimbConfig, SimbVideo};
use crate::sim::SimError;

/// Fixed seeds of the paper protocol's splits (test seeds are never used for training).
pub const TRAIN_SEED: u64 = 1_000;
pub const TEST_SEED: u64 = 2_000;
pub const TEST5_SEED: u64 = 3_000;

pub struct SimbSet {
    pub cfg: SimbConfig,
    pub videos: Vec<SimbVideo>,
}

impl SimbSet {
    pub fn generate(cfg: &SimbConfig, n: usize, seed: u64) -> Result<Self, SimError> {
        let videos = (0..n)
            .map(|i| generate(cfg, video_seed(seed, i as u64)))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(SimbSet {
            cfg: cfg.clone(),
            videos,
        })
    }

    /// Sliding windows of `k + t` frames per video, as the official dataset enumerates them.
    pub fn windows(&self, k: usize, t: usize) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        for (v, video) in self.videos.iter().enumerate() {
            let n = video.positions.len();
            if n >= k + t {
                out.extend((0..=n - k - t).map(|s| (v, s)));
            }
        }
        out
    }
}

/// Normalised (xc, yc, w, h) of a pixel box with the official "+1" width convention.
pub fn xyxy_to_norm_xywh(b: [f32; 4], width: f32, height: f32) -> [f32; 4] {
    let w = b[2] - b[0] + 1.0;
    let h = b[3] - b[1] + 1.0;
    [
        (b[0] + 0.5 * (w - 1.0)) / width,
        (b[1] + 0.5 * (h - 1.0)) / height,
        w / width,
        h / height,
    ]
}

/// Inverse of [`xyxy_to_norm_xywh`]'s centre: pixel centre of a normalised box.
pub fn norm_centre_to_px(b: [f32; 4], width: f32, height: f32) -> [f32; 2] {
    [b[0] * width, b[1] * height]
}

/// Fills one batch from windows `(video, start)`; `flips[i]` = (horizontal, vertical).
pub fn fill_batch(
    set: &SimbSet,
    windows: &[(usize, usize)],
    flips: &[(bool, bool)],
    k: usize,
    t: usize,
    objects: usize,
) -> HostBatch {
    let cfg = &set.cfg;
    let (w, h) = (cfg.width as usize, cfg.height as usize);
    let (wf, hf) = (w as f32, h as f32);
    let n_balls = cfg.radius.len();
    let mut b = HostBatch {
        batch: windows.len(),
        k,
        t,
        objects,
        height: h,
        width: w,
        ..Default::default()
    };
    for (i, &(v, s)) in windows.iter().enumerate() {
        let (fh, fv) = flips.get(i).copied().unwrap_or((false, false));
        let video = &set.videos[v];
        let flip_pos = |p: &[[f32; 2]]| -> Vec<[f32; 2]> {
            // Pixels are sampled at their centres (c + 0.5), so mirroring the image maps a
            // ball at x to W - x, the same map the official code applies to boxes.
            p.iter()
                .map(|q| {
                    [
                        if fh { wf - q[0] } else { q[0] },
                        if fv { hf - q[1] } else { q[1] },
                    ]
                })
                .collect()
        };
        let flip_box = |bx: [f32; 4]| -> [f32; 4] {
            let mut o = bx;
            if fh {
                o[0] = wf - bx[2];
                o[2] = wf - bx[0];
            }
            if fv {
                o[1] = hf - bx[3];
                o[3] = hf - bx[1];
            }
            o
        };
        let padded = |boxes: Vec<[f32; 4]>| -> Vec<[f32; 4]> {
            (0..objects)
                .map(|o| boxes[if o < n_balls { o } else { 0 }])
                .collect()
        };
        for f in s..s + k {
            b.images
                .extend(render_simb_f32(cfg, &flip_pos(&video.positions[f])));
            for bx in padded(simb_boxes(cfg, &video.positions[f])) {
                b.boxes.extend(flip_box(bx));
            }
        }
        for f in s + k..s + k + t {
            for bx in padded(simb_boxes(cfg, &video.positions[f])) {
                b.targets.extend(xyxy_to_norm_xywh(flip_box(bx), wf, hf));
            }
        }
        b.valid
            .extend((0..objects).map(|o| if o < n_balls { 1.0 } else { 0.0 }));
    }
    b
}
