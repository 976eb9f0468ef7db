//! Pure renderers (no I/O): identical natively and in wasm.
//!
//! SimB frames follow the official generator (`draw_image` in `tools/gen_billiard.py`): on a
//! black table each ball adds `colour * exp(-(d^2 / r^2)^4)`, where `d` is the distance from the
//! ball centre to the pixel centre, and every channel is clamped to 1. Pixel `(row i, col j)` is
//! sampled at `((j + 0.5) W / out_w, (i + 0.5) H / out_h)` in table pixels, so a ball centred at
//! `(j + 0.5, i + 0.5)` peaks exactly on pixel `(i, j)`.
//!
//! `exp` is evaluated with basic IEEE operations only ([`exp_neg`]) so the images are
//! bit-identical on every platform.

pub mod phyre;

use crate::sim::simb::SimbConfig;

/// Largest `scale` accepted by [`crate::data::simb::video_frame`].
pub const MAX_SCALE: usize = 64;

/// An RGB u8 image, row-major HxWx3.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

/// The official palette (red, green, blue, yellow, magenta, cyan), in order, then more distinct
/// colours for tables with more than six balls.
const PALETTE: [[f32; 3]; 14] = [
    [1.0, 0.0, 0.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
    [1.0, 1.0, 0.0],
    [1.0, 0.0, 1.0],
    [0.0, 1.0, 1.0],
    [1.0, 0.5, 0.0],
    [0.5, 0.0, 1.0],
    [0.0, 1.0, 0.5],
    [1.0, 0.0, 0.5],
    [0.0, 0.5, 1.0],
    [0.5, 1.0, 0.0],
    [1.0, 1.0, 1.0],
    [0.5, 0.5, 0.5],
];

/// Colour (RGB in [0, 1]) of ball `k`: the official six first, then extra colours, then hues
/// spaced by the golden angle.
pub fn ball_colour(k: usize) -> [f32; 3] {
    if k < PALETTE.len() {
        return PALETTE[k];
    }
    // Golden-angle hue walk at full saturation/value (pure arithmetic, platform independent).
    let i = (k - PALETTE.len()) as f64;
    let hue = (0.13 + i * 0.618_033_988_749_895).rem_euclid(1.0) * 6.0;
    let sector = hue as u32; // 0..=5
    let f = (hue - sector as f64) as f32;
    match sector {
        0 => [1.0, f, 0.0],
        1 => [1.0 - f, 1.0, 0.0],
        2 => [0.0, 1.0, f],
        3 => [0.0, 1.0 - f, 1.0],
        4 => [f, 0.0, 1.0],
        _ => [1.0, 0.0, 1.0 - f],
    }
}

/// `exp(-z)` for `z >= 0` using only `+ - * /` (bit-identical everywhere); relative error
/// below 1e-12. Returns 0 for `z > 745` and 1 for `z <= 0` or NaN.
pub fn exp_neg(z: f64) -> f64 {
    if z.is_nan() || z <= 0.0 {
        return 1.0;
    }
    if z > 745.0 {
        return 0.0;
    }
    const LN2: f64 = std::f64::consts::LN_2;
    // z = k ln2 + f with f in [0, ln2).
    let k = (z / LN2) as i64;
    let mut f = z - k as f64 * LN2;
    let mut k = k;
    if f < 0.0 {
        f += LN2;
        k -= 1;
    }
    // exp(-f) on [0, ln2) by Taylor series (terms up to f^17 / 17! < 1e-16).
    let mut term = 1.0f64;
    let mut sum = 1.0f64;
    for n in 1..=17 {
        term *= -f / n as f64;
        sum += term;
    }
    // Multiply by 2^-k in steps that stay normal.
    let mut out = sum;
    while k > 0 {
        let s = k.min(1000);
        out *= f64::from_bits(((1023 - s) as u64) << 52);
        k -= s;
    }
    out
}

/// One channel-interleaved float image (HxWx3, values in [0, 1]) at resolution
/// `out_w x out_h` of the `cfg.width x cfg.height` table, as the official `draw_image(res)`.
/// Balls beyond `positions.len()` are not drawn; a missing radius counts as 2.
pub fn render_simb_res(
    cfg: &SimbConfig,
    positions: &[[f32; 2]],
    out_w: usize,
    out_h: usize,
) -> Vec<f32> {
    let mut acc = vec![0.0f64; out_w * out_h * 3];
    let sx = cfg.width as f64 / out_w.max(1) as f64;
    let sy = cfg.height as f64 / out_h.max(1) as f64;
    for (k, p) in positions.iter().enumerate() {
        let r = cfg.radius.get(k).copied().unwrap_or(2.0) as f64;
        let col = ball_colour(k);
        let (cx, cy) = (p[0] as f64, p[1] as f64);
        if !(cx.is_finite() && cy.is_finite() && r > 0.0) {
            continue;
        }
        let r2 = r * r;
        for i in 0..out_h {
            let dy = (i as f64 + 0.5) * sy - cy;
            let qy = dy * dy / r2;
            // (d^2/r^2)^4 >= qy^4; beyond 745 the term is exactly 0 in f64.
            if qy * qy * qy * qy > 745.0 {
                continue;
            }
            for j in 0..out_w {
                let dx = (j as f64 + 0.5) * sx - cx;
                let q = qy + dx * dx / r2;
                let q2 = q * q;
                let e = exp_neg(q2 * q2);
                if e == 0.0 {
                    continue;
                }
                let o = (i * out_w + j) * 3;
                for c in 0..3 {
                    acc[o + c] += col[c] as f64 * e;
                }
            }
        }
    }
    acc.into_iter().map(|v| v.min(1.0) as f32).collect()
}

/// A SimB frame as an HxWx3 row-major RGB u8 image (`round(255 * value)`).
pub fn render_simb(cfg: &SimbConfig, positions: &[[f32; 2]]) -> Vec<u8> {
    to_u8(&render_simb_res(
        cfg,
        positions,
        cfg.width as usize,
        cfg.height as usize,
    ))
}

/// A SimB frame rendered at `scale` times the table resolution (sampled, not upscaled), as an
/// (H*scale)x(W*scale)x3 RGB u8 image.
pub fn render_simb_scaled(cfg: &SimbConfig, positions: &[[f32; 2]], scale: usize) -> Vec<u8> {
    let s = scale.max(1);
    to_u8(&render_simb_res(
        cfg,
        positions,
        cfg.width as usize * s,
        cfg.height as usize * s,
    ))
}

/// A SimB frame as the model input: 3xHxW (CHW) f32 in [0, 1].
pub fn render_simb_f32(cfg: &SimbConfig, positions: &[[f32; 2]]) -> Vec<f32> {
    let (w, h) = (cfg.width as usize, cfg.height as usize);
    let hwc = render_simb_res(cfg, positions, w, h);
    let mut chw = vec![0.0f32; 3 * h * w];
    for i in 0..h * w {
        for c in 0..3 {
            chw[c * h * w + i] = hwc[i * 3 + c];
        }
    }
    chw
}

/// Ground-truth boxes `[x1, y1, x2, y2]` = centre -/+ radius (the official
/// `prepare_billiard.py`), in the same pixel frame as the positions.
pub fn simb_boxes(cfg: &SimbConfig, positions: &[[f32; 2]]) -> Vec<[f32; 4]> {
    positions
        .iter()
        .enumerate()
        .map(|(k, p)| {
            let r = cfg.radius.get(k).copied().unwrap_or(2.0);
            [p[0] - r, p[1] - r, p[0] + r, p[1] + r]
        })
        .collect()
}

/// RGB bytes to RGBA (opaque), as a canvas `ImageData` takes them.
pub fn rgb_to_rgba(rgb: &[u8]) -> Vec<u8> {
    rgb.chunks_exact(3)
        .flat_map(|p| [p[0], p[1], p[2], 255])
        .collect()
}

fn to_u8(v: &[f32]) -> Vec<u8> {
    v.iter()
        .map(|&x| (x.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)
        .collect()
}
