//! SimB samples as the official `SimB` dataset builds them: k input frames with their boxes,
//! then T target boxes in normalised (xc, yc, w, h), with the official flip augmentation.

use super::HostBatch;
use crate::render::{ball_colour, render_simb_f32, simb_boxes};
use crate::sim::simb::{
    ball_pairs, generate, initial_state, struck_ball, video_seed, SimbConfig, SimbVideo,
};
use crate::sim::SimError;
use serde::{Deserialize, Serialize};

/// Fixed seeds of the paper protocol's splits (test seeds are never used for training).
pub const TRAIN_SEED: u64 = 1_000;
pub const TEST_SEED: u64 = 2_000;
pub const TEST5_SEED: u64 = 3_000;

/// A set of SimB videos; as JSON (`rpin sim simb`), `{"config": {...}, "videos": [...]}`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimbSet {
    #[serde(rename = "config")]
    pub cfg: SimbConfig,
    pub videos: Vec<SimbVideo>,
}

impl SimbSet {
    /// `n` videos; video `i` uses seed [`video_seed`]`(seed, i)`.
    pub fn generate(cfg: &SimbConfig, n: usize, seed: u64) -> Result<Self, SimError> {
        cfg.validate()?;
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

/// Streams a dataset as JSON, [`SimbSet`]'s JSON,
/// generating one video at a time (video `i` uses [`video_seed`]`(seed, i)`). Backs
/// `rpin sim simb`.
pub fn write_json<W: std::io::Write>(
    mut out: W,
    cfg: &SimbConfig,
    videos: usize,
    seed: u64,
) -> Result<(), SimError> {
    cfg.validate()?;
    if videos == 0 {
        return Err(SimError::OutOfRange("videos must be at least 1".into()));
    }
    let io = |e: std::io::Error| SimError::Io(e.to_string());
    let js = |e: serde_json::Error| SimError::Io(e.to_string());
    out.write_all(b"{\"config\":").map_err(io)?;
    serde_json::to_writer(&mut out, cfg).map_err(js)?;
    out.write_all(b",\"videos\":[").map_err(io)?;
    for i in 0..videos {
        if i > 0 {
            out.write_all(b",").map_err(io)?;
        }
        let v = generate(cfg, video_seed(seed, i as u64))?;
        serde_json::to_writer(&mut out, &v).map_err(js)?;
    }
    out.write_all(b"]}\n").map_err(io)?;
    out.flush().map_err(io)
}

/// Frame `frame` of the video generated from `seed`, rendered at `scale` times the table
/// resolution. Backs `rpin render simb`.
pub fn video_frame(
    cfg: &SimbConfig,
    seed: u64,
    frame: usize,
    scale: usize,
) -> Result<crate::render::RgbImage, SimError> {
    cfg.validate()?;
    if frame >= cfg.frames {
        return Err(SimError::OutOfRange(format!(
            "frame {frame} requested, the video has frames 0..{}",
            cfg.frames
        )));
    }
    if scale == 0 || scale > crate::render::MAX_SCALE {
        return Err(SimError::OutOfRange(format!(
            "scale must be in 1..={}, got {scale}",
            crate::render::MAX_SCALE
        )));
    }
    let pixels = cfg.width as u64 * cfg.height as u64 * (scale * scale) as u64;
    if pixels > 1 << 26 {
        return Err(SimError::OutOfRange(format!(
            "a {}x{} image is too large",
            cfg.width as u64 * scale as u64,
            cfg.height as u64 * scale as u64
        )));
    }
    let video = generate(cfg, seed)?;
    Ok(crate::render::RgbImage {
        width: cfg.width * scale as u32,
        height: cfg.height * scale as u32,
        data: crate::render::render_simb_scaled(cfg, &video.positions[frame], scale),
    })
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
    let all: Vec<usize> = (0..set.cfg.radius.len()).collect();
    let keep = vec![all; windows.len()];
    fill_batch_of(set, windows, flips, k, t, objects, &keep)
}

/// [`fill_batch`] with sample `i` holding only balls `keep[i]` as objects (the frames still show
/// every ball); slots past `keep[i].len()` are padding, marked invalid.
pub fn fill_batch_of(
    set: &SimbSet,
    windows: &[(usize, usize)],
    flips: &[(bool, bool)],
    k: usize,
    t: usize,
    objects: usize,
    keep: &[Vec<usize>],
) -> HostBatch {
    let cfg = &set.cfg;
    let (w, h) = (cfg.width as usize, cfg.height as usize);
    let (wf, hf) = (w as f32, h as f32);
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
        let kept = &keep[i];
        let padded = |boxes: Vec<[f32; 4]>| -> Vec<[f32; 4]> {
            (0..objects)
                .map(|o| boxes[kept[if o < kept.len() { o } else { 0 }]])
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
            .extend((0..objects).map(|o| if o < kept.len() { 1.0 } else { 0.0 }));
    }
    b
}

/// The balls of `video` that touch no other ball in frames `start..start + len`: between
/// frames the relative motion is taken as straight, and contact as coming within `margin`
/// pixels of touching (a collision between two frames sends the balls apart before the next).
pub fn isolated_balls(
    cfg: &SimbConfig,
    video: &SimbVideo,
    start: usize,
    len: usize,
    margin: f32,
) -> Vec<usize> {
    let n = cfg.radius.len();
    let frames = &video.positions[start..(start + len).min(video.positions.len())];
    let mut touched = vec![false; n];
    for i in 0..n {
        for j in i + 1..n {
            let reach = cfg.radius[i] + cfg.radius[j] + margin;
            let rel = |p: &[[f32; 2]]| [p[i][0] - p[j][0], p[i][1] - p[j][1]];
            let near = frames.windows(2).any(|w| {
                let (a, b) = (rel(&w[0]), rel(&w[1]));
                let d = [b[0] - a[0], b[1] - a[1]];
                let dd = d[0] * d[0] + d[1] * d[1];
                let s = if dd > 0.0 {
                    (-(a[0] * d[0] + a[1] * d[1]) / dd).clamp(0.0, 1.0)
                } else {
                    0.0
                };
                let (x, y) = (a[0] + s * d[0], a[1] + s * d[1]);
                x * x + y * y <= reach * reach
            }) || frames.len() == 1 && {
                let a = rel(&frames[0]);
                a[0] * a[0] + a[1] * a[1] <= reach * reach
            };
            if near {
                touched[i] = true;
                touched[j] = true;
            }
        }
    }
    (0..n).filter(|&i| !touched[i]).collect()
}

/// `k` flat states of `balls` balls back to back, as states.
pub fn flat_history(flat: &[f32], k: usize, balls: usize) -> Result<Vec<Vec<[f32; 2]>>, SimError> {
    if flat.len() != k * balls * 2 {
        return Err(SimError::ShapeMismatch(format!(
            "history has {} numbers, expected {k} frames x {balls} balls x 2 = {}",
            flat.len(),
            k * balls * 2
        )));
    }
    flat.chunks_exact(2 * balls)
        .enumerate()
        .map(|(t, s)| ball_pairs(s, balls, &format!("history frame {t}")))
        .collect()
}

/// The model's inputs for one history of `k` SimB states (ball positions in pixels), batch 1:
/// the rendered frames and boxes, as [`fill_batch`] builds a window's.
pub fn history_batch(
    cfg: &SimbConfig,
    history: Vec<Vec<[f32; 2]>>,
    device: &burn::tensor::Device,
) -> Result<crate::model::Batch, String> {
    let (w, h) = (cfg.width as f32, cfg.height as f32);
    for (t, state) in history.iter().enumerate() {
        if let Some(q) = state
            .iter()
            .find(|q| !(q[0] >= -8.0 && q[1] >= -8.0 && q[0] <= w + 8.0 && q[1] <= h + 8.0))
        {
            return Err(format!("history frame {t}: ball at {q:?} is off the table"));
        }
    }
    let (k, balls) = (history.len(), cfg.radius.len());
    let set = SimbSet {
        cfg: cfg.clone(),
        videos: vec![SimbVideo {
            velocities: vec![vec![[0.0; 2]; balls]; k],
            positions: history,
        }],
    };
    let b = fill_batch(&set, &[(0, 0)], &[], k, 0, balls);
    let images = burn::tensor::Tensor::from_data(
        burn::tensor::TensorData::new(b.images, [1, k, 3, b.height, b.width]),
        device,
    );
    Ok(crate::model::Batch::new(images, &b.boxes, &b.valid, balls))
}

/// Predicted boxes (normalised xc, yc, w, h, flat) to flat pixel centres `[x, y, ...]`.
pub fn box_centres_px(boxes: &[f32], cfg: &SimbConfig) -> Vec<f32> {
    let (w, h) = (cfg.width as f32, cfg.height as f32);
    boxes
        .chunks_exact(4)
        .flat_map(|b| norm_centre_to_px([b[0], b[1], b[2], b[3]], w, h))
        .collect()
}

/// A random table as the paper draws it, for the page: `velocity` is the paper's random strike
/// of ball `cue`; `speeds` and `max_speed` bound the strikes a visitor may make.
#[derive(Debug, Serialize)]
pub struct TableScene {
    pub balls: usize,
    pub seed: u64,
    pub width: u32,
    pub height: u32,
    pub radius: Vec<f32>,
    pub positions: Vec<[f32; 2]>,
    pub cue: usize,
    pub velocity: [f32; 2],
    pub colours: Vec<[f32; 3]>,
    pub speeds: Vec<f32>,
    pub max_speed: f32,
}

pub fn table_scene(cfg: &SimbConfig, seed: u64) -> Result<TableScene, SimError> {
    let (positions, vel) = initial_state(cfg, seed)?;
    let cue = struck_ball(&vel);
    let balls = cfg.radius.len();
    Ok(TableScene {
        balls,
        seed,
        width: cfg.width,
        height: cfg.height,
        radius: cfg.radius.clone(),
        positions,
        cue,
        velocity: vel[cue],
        colours: (0..balls).map(ball_colour).collect(),
        speeds: cfg.speeds.clone(),
        max_speed: cfg.max_speed(),
    })
}
