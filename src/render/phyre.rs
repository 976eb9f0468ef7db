//! PHYRE scene rendering and RPIN's model inputs. Pure functions, no I/O.
//!
//! Row orders:
//! * [`render_indices`] is PHYRE's raster: `[y][x]` colour indices, **row 0 =
//!   scene bottom** (y = 0), exactly as `phyre.simulator.scene_to_raster`.
//! * [`render_scene`] is an upright RGB image for people (row 0 = top).
//! * [`model_input`], [`rpin_objects`] follow RPIN (`tools/gen_phyre.py`,
//!   `evaluator_plan.py`), which feed PHYRE's raster **unflipped**: row 0 =
//!   scene bottom, box `y1 <= y2` measured from the bottom.
//!
//! The scanline rules (polygon rows/columns by `lrint` at pixel centres,
//! the incremental circle spans) reproduce PHYRE's `image_to_box2d.cpp`.

use crate::sim::phyre::{Body, Color, Shape, PALETTE, SCENE_SIZE};

/// RPIN's input side (images are downsampled 256 -> 128).
pub const MODEL_SIZE: usize = 128;
/// RPIN's mask side.
pub const MASK_SIZE: usize = 21;

/// C's `lrint` in the default rounding mode (ties to even), saturating.
fn lrint(v: f32) -> i64 {
    let r = v.round_ties_even();
    if r.is_nan() {
        0
    } else {
        r as i64
    }
}

fn world_vertices(body: &Body, vertices: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let a = body.angle as f32;
    let (s, c) = (a.sin() as f64, a.cos() as f64);
    vertices
        .iter()
        .map(|p| {
            [
                p[0] * c - p[1] * s + body.position[0],
                p[0] * s + p[1] * c + body.position[1],
            ]
        })
        .collect()
}

fn fill_convex_poly(v: &[[f64; 2]], color: u8, img: &mut [u8], w: usize, h: usize) {
    #[derive(Clone, Copy)]
    struct Edge {
        start: [f64; 2],
        end: [f64; 2],
    }
    let n = v.len();
    let (mut left, mut right) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for i in 0..n {
        let prev = if i == 0 { n - 1 } else { i - 1 };
        if (v[i][1] - v[prev][1]).abs() < 1e-3 {
            continue;
        }
        if v[prev][1] < v[i][1] {
            right.push(Edge {
                start: v[prev],
                end: v[i],
            });
        } else {
            left.push(Edge {
                start: v[i],
                end: v[prev],
            });
        }
    }
    if left.is_empty() || right.is_empty() {
        return;
    }
    left.sort_by(|a, b| a.start[1].total_cmp(&b.start[1]));
    right.sort_by(|a, b| a.start[1].total_cmp(&b.start[1]));
    let min_y = v.iter().map(|p| p[1]).fold(f64::INFINITY, f64::min) as f32;
    let max_y = v.iter().map(|p| p[1]).fold(f64::NEG_INFINITY, f64::max) as f32;
    let start_y = lrint(min_y).max(0);
    let end_y = lrint(max_y).min(h as i64);
    let get_x = |e: &Edge, y: f32| -> f32 {
        let yd = y as f64;
        let alpha = ((yd - e.start[1]) / (e.end[1] - e.start[1])) as f32;
        (alpha as f64 * (e.end[0] - e.start[0]) + e.start[0]) as f32
    };
    let (mut la, mut ra) = (0usize, 0usize);
    for y in start_y..end_y {
        let yc = y as f64 + 0.5;
        while la + 1 < left.len() && left[la].end[1] < yc {
            la += 1;
        }
        while ra + 1 < right.len() && right[ra].end[1] < yc {
            ra += 1;
        }
        let lx = get_x(&left[la], y as f32 + 0.5);
        let rx = get_x(&right[ra], y as f32 + 0.5);
        let l = lrint(lx).max(0);
        let r = lrint(rx).min(w as i64);
        if l < r {
            let row = y as usize * w;
            img[row + l as usize..row + r as usize].fill(color);
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn circle_span(
    r2: f32,
    y: i32,
    cx: f32,
    cy: f32,
    left: &mut i32,
    right: &mut i32,
    color: u8,
    img: &mut [u8],
    w: usize,
    h: usize,
) {
    let dy = y as f32 - cy;
    let residual = r2 - dy * dy;
    loop {
        let d = *left as f32 - cx;
        if d * d <= residual {
            *left -= 1;
        } else {
            break;
        }
    }
    loop {
        let d = *right as f32 - cx;
        if d * d <= residual {
            *right += 1;
        } else {
            break;
        }
    }
    let l = (*left + 1).max(0);
    let r = (*right - 1).min(w as i32 - 1);
    if l <= r && 0 <= y && (y as usize) < h {
        let row = y as usize * w;
        img[row + l as usize..=row + r as usize].fill(color);
    }
}

fn draw_circle(
    center_x: f32,
    center_y: f32,
    radius: f32,
    color: u8,
    img: &mut [u8],
    w: usize,
    h: usize,
) {
    let cx = center_x - 0.5;
    let cy = center_y - 0.5;
    let r2 = radius * radius;
    {
        let (mut l, mut r) = (cx as i32, cx as i32);
        let mut y = (cy + radius + 1.0) as i32;
        while y as f32 >= cy {
            circle_span(r2, y, cx, cy, &mut l, &mut r, color, img, w, h);
            y -= 1;
        }
    }
    {
        let (mut l, mut r) = (cx as i32, cx as i32);
        let mut y = (cy - radius) as i32;
        while (y as f32) < cy {
            circle_span(r2, y, cx, cy, &mut l, &mut r, color, img, w, h);
            y += 1;
        }
    }
}

/// Draw one body into a PHYRE-order index raster (`w x h`, row 0 = bottom).
pub fn draw_body(body: &Body, img: &mut [u8], w: usize, h: usize) {
    if body.color == Color::White {
        return;
    }
    let c = body.color.id();
    for s in &body.shapes {
        match s {
            Shape::Polygon { vertices } => {
                fill_convex_poly(&world_vertices(body, vertices), c, img, w, h)
            }
            Shape::Circle { radius } => draw_circle(
                body.position[0] as f32,
                body.position[1] as f32,
                *radius as f32,
                c,
                img,
                w,
                h,
            ),
        }
    }
}

/// PHYRE's raster of a scene: 256x256 colour indices, `[y][x]`, row 0 = bottom.
/// Bodies are painted in order (later bodies on top), walls fall outside.
pub fn render_indices(bodies: &[Body]) -> Vec<u8> {
    let mut img = vec![0u8; SCENE_SIZE * SCENE_SIZE];
    for b in bodies {
        draw_body(b, &mut img, SCENE_SIZE, SCENE_SIZE);
    }
    img
}

/// Upright 256x256 RGB (row 0 = top) with PHYRE's palette.
pub fn render_scene(bodies: &[Body]) -> Vec<u8> {
    indices_to_rgb_upright(&render_indices(bodies), SCENE_SIZE)
}

/// Colour indices (PHYRE order, `size x size`) to upright RGB bytes.
pub fn indices_to_rgb_upright(idx: &[u8], size: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(size * size * 3);
    for row in (0..size).rev() {
        for &c in &idx[row * size..(row + 1) * size] {
            out.extend_from_slice(&PALETTE[(c & 7) as usize]);
        }
    }
    out
}

/// RPIN's downsampling: `cv2.resize(raster, (128, 128), INTER_NEAREST)`, i.e.
/// source pixel `floor(2 * d)` on both axes. PHYRE row order kept.
pub fn downsample_indices(idx256: &[u8]) -> Vec<u8> {
    let s = SCENE_SIZE / MODEL_SIZE;
    let mut out = Vec::with_capacity(MODEL_SIZE * MODEL_SIZE);
    for y in 0..MODEL_SIZE {
        for x in 0..MODEL_SIZE {
            out.push(idx256[(y * s) * SCENE_SIZE + x * s]);
        }
    }
    out
}

/// RPIN's network input: `observations_to_float_rgb` of the 128x128 nearest
/// downsample, CHW `3 x 128 x 128`, values in `[0,1]`, row 0 = scene bottom.
pub fn model_input(bodies: &[Body]) -> Vec<f32> {
    model_input_from_indices(&render_indices(bodies))
}

/// [`model_input`] from a 256x256 PHYRE raster.
pub fn model_input_from_indices(idx256: &[u8]) -> Vec<f32> {
    let small = downsample_indices(idx256);
    let n = MODEL_SIZE * MODEL_SIZE;
    let mut out = vec![0f32; 3 * n];
    for (i, &c) in small.iter().enumerate() {
        let rgb = PALETTE[(c & 7) as usize];
        for ch in 0..3 {
            out[ch * n + i] = rgb[ch] as f32 / 255.0;
        }
    }
    out
}

/// One RPIN object of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RpinObject {
    /// Index into the body list (scene order, user ball last).
    pub body_index: usize,
    /// `[x1, y1, x2, y2]` in 128-px model coordinates (RPIN rois; y from the
    /// bottom): the pixel extent of the object's own 256-px raster scaled by 127/255.
    pub box_xyxy: [f32; 4],
    /// 21x21 mask (0/1), row 0 = the box's bottom row: the object's pixel
    /// crop resized with bilinear (cv2 INTER_LINEAR) and thresholded at 0.5.
    pub mask: Vec<u8>,
    /// False when the object covers no pixel (box and mask are then zeros;
    /// RPIN asserts this never happens in PHYRE data).
    pub visible: bool,
}

impl RpinObject {
    /// RPIN's regression target: `xyxy2xywh` (w = x2 - x1 + 1) normalised by 128:
    /// `[xc, yc, w, h]`.
    pub fn box_xcycwh_normalised(&self) -> [f32; 4] {
        let [x1, y1, x2, y2] = self.box_xyxy;
        let w = x2 - x1 + 1.0;
        let h = y2 - y1 + 1.0;
        let s = MODEL_SIZE as f32;
        [
            (x1 + 0.5 * (w - 1.0)) / s,
            (y1 + 0.5 * (h - 1.0)) / s,
            w / s,
            h / s,
        ]
    }
}

/// A box in 128-px model pixels (y up) in 256-px scene pixels (y up).
pub fn model_box_to_scene(b: [f32; 4]) -> [f32; 4] {
    let k = (SCENE_SIZE - 1) as f32 / (MODEL_SIZE - 1) as f32;
    b.map(|v| v * k)
}

/// The inverse of [`RpinObject::box_xcycwh_normalised`], in scene pixels: a predicted
/// `[xc, yc, w, h]` (normalised by 128) as `[x1, y1, x2, y2]` of the 256-px scene, y up.
pub fn predicted_box_to_scene(b: [f32; 4]) -> [f32; 4] {
    let s = MODEL_SIZE as f32;
    let [xc, yc, w, h] = b.map(|v| v * s);
    model_box_to_scene([
        xc - 0.5 * (w - 1.0),
        yc - 0.5 * (h - 1.0),
        xc + 0.5 * (w - 1.0),
        yc + 0.5 * (h - 1.0),
    ])
}

/// Indices of the bodies RPIN models: every non-wall body whose colour is
/// neither BLACK nor PURPLE (i.e. the dynamic objects), in scene order; the user
/// ball, being last in `bodies`, comes last.
pub fn rpin_object_indices(bodies: &[Body]) -> Vec<usize> {
    bodies
        .iter()
        .enumerate()
        .filter(|(_, b)| !b.is_wall && b.color != Color::Black && b.color != Color::Purple)
        .map(|(i, _)| i)
        .collect()
}

/// cv2.resize(INTER_LINEAR) of a float image, `sw x sh` -> `dw x dh`.
fn resize_bilinear(src: &[f32], sw: usize, sh: usize, dw: usize, dh: usize) -> Vec<f32> {
    let coeffs = |d: usize, sn: usize, dn: usize| -> (usize, usize, f32) {
        let scale = sn as f64 / dn as f64;
        let f = ((d as f64 + 0.5) * scale - 0.5) as f32;
        let mut s = f.floor() as i64;
        let mut t = f - s as f32;
        if s < 0 {
            s = 0;
            t = 0.0;
        }
        if s >= sn as i64 - 1 {
            s = sn as i64 - 1;
            t = 0.0;
        }
        let s = s as usize;
        (s, (s + 1).min(sn - 1), t)
    };
    let xs: Vec<_> = (0..dw).map(|d| coeffs(d, sw, dw)).collect();
    let mut out = Vec::with_capacity(dw * dh);
    for dy in 0..dh {
        let (y0, y1, ty) = coeffs(dy, sh, dh);
        for &(x0, x1, tx) in &xs {
            let top = src[y0 * sw + x0] * (1.0 - tx) + src[y0 * sw + x1] * tx;
            let bot = src[y1 * sw + x0] * (1.0 - tx) + src[y1 * sw + x1] * tx;
            out.push(top * (1.0 - ty) + bot * ty);
        }
    }
    out
}

/// Box and mask of one body rendered alone; `None` when it covers no pixel.
pub fn rpin_object(bodies: &[Body], i: usize) -> Option<RpinObject> {
    let body = bodies.get(i)?;
    let mut img = vec![0u8; SCENE_SIZE * SCENE_SIZE];
    draw_body(body, &mut img, SCENE_SIZE, SCENE_SIZE);
    let (mut x1, mut x2, mut y1, mut y2) = (usize::MAX, 0, usize::MAX, 0);
    for y in 0..SCENE_SIZE {
        for x in 0..SCENE_SIZE {
            if img[y * SCENE_SIZE + x] != 0 {
                x1 = x1.min(x);
                x2 = x2.max(x);
                y1 = y1.min(y);
                y2 = y2.max(y);
            }
        }
    }
    if x1 == usize::MAX {
        return None;
    }
    let (cw, ch) = (x2 - x1 + 1, y2 - y1 + 1);
    let mut crop = Vec::with_capacity(cw * ch);
    for y in y1..=y2 {
        for x in x1..=x2 {
            crop.push(if img[y * SCENE_SIZE + x] != 0 {
                1.0
            } else {
                0.0
            });
        }
    }
    let m = resize_bilinear(&crop, cw, ch, MASK_SIZE, MASK_SIZE);
    let k = (MODEL_SIZE - 1) as f32 / (SCENE_SIZE - 1) as f32;
    Some(RpinObject {
        body_index: i,
        box_xyxy: [x1 as f32 * k, y1 as f32 * k, x2 as f32 * k, y2 as f32 * k],
        mask: m.iter().map(|&v| (v >= 0.5) as u8).collect(),
        visible: true,
    })
}

/// RPIN objects (see [`rpin_object_indices`]) with boxes and masks, one per
/// object in every frame (an object covering no pixel gets `visible: false`).
pub fn rpin_objects(bodies: &[Body]) -> Vec<RpinObject> {
    rpin_object_indices(bodies)
        .into_iter()
        .map(|i| {
            rpin_object(bodies, i).unwrap_or(RpinObject {
                body_index: i,
                box_xyxy: [0.0; 4],
                mask: vec![0; MASK_SIZE * MASK_SIZE],
                visible: false,
            })
        })
        .collect()
}

/// The model's per-object inputs for one frame: pixel boxes `[objects][4]` (zeros where an
/// object is missing) and validity `[objects]`, the first `objects` RPIN objects in order.
pub fn rpin_inputs(objs: &[RpinObject], objects: usize) -> (Vec<f32>, Vec<f32>) {
    let mut boxes = Vec::with_capacity(objects * 4);
    let mut valid = Vec::with_capacity(objects);
    for o in 0..objects {
        let obj = objs.get(o);
        boxes.extend(obj.map_or([0.0; 4], |o| o.box_xyxy));
        valid.push(if obj.is_some_and(|o| o.visible) {
            1.0
        } else {
            0.0
        });
    }
    (boxes, valid)
}

/// One frame of RPIN's training data (`tools/gen_phyre.py`): the 128x128
/// nearest-downsampled colour-index image (PHYRE row order) and the objects.
#[derive(Debug, Clone, PartialEq)]
pub struct RpinFrame {
    /// Step index of the frame (state after `step_index + 1` world steps).
    pub step_index: usize,
    /// 128x128 colour indices, row 0 = scene bottom.
    pub image_indices: Vec<u8>,
    /// Boxes and masks of the RPIN objects, in [`rpin_object_indices`] order.
    pub objects: Vec<RpinObject>,
}

/// Every recorded frame of a simulation as RPIN data (use stride 60 for
/// RPIN's 1 fps PHYRE setting).
pub fn rpin_frames(
    task: &crate::sim::phyre::PhyreTask,
    outcome: &crate::sim::phyre::Outcome,
) -> Result<Vec<RpinFrame>, crate::sim::SimError> {
    (0..outcome.frames.len())
        .map(|k| {
            let bodies = outcome.posed_bodies(task, k)?;
            Ok(RpinFrame {
                step_index: outcome.frames[k].step_index,
                image_indices: downsample_indices(&render_indices(&bodies)),
                objects: rpin_objects(&bodies),
            })
        })
        .collect()
}

/// PHYRE's 14-feature vector of each non-wall body (scene order, user ball
/// last): x/256, y/256 (centre of mass for jars), (angle mod 2pi)/2pi,
/// diameter/256, one-hot shape (ball, bar, jar, sticks), one-hot colour
/// (red, green, blue, purple, gray, black).
pub fn featurize(bodies: &[Body]) -> Vec<[f32; 14]> {
    use crate::sim::phyre::ShapeType;
    bodies
        .iter()
        .filter(|b| !b.is_wall)
        .map(|b| {
            let mut f = [0f32; 14];
            let (mut x, mut y) = (b.position[0], b.position[1]);
            if b.shape_type == ShapeType::Jar {
                let cy = b.local_center_of_mass()[1];
                x -= cy * b.angle.sin();
                y += cy * b.angle.cos();
            }
            let tau = std::f64::consts::TAU;
            f[0] = (x / 256.0) as f32;
            f[1] = (y / 256.0) as f32;
            f[2] = (b.angle.rem_euclid(tau) / tau) as f32;
            f[3] = (b.diameter / 256.0) as f32;
            let s = b.shape_type as usize;
            if (1..=4).contains(&s) {
                f[4 + s - 1] = 1.0;
            }
            let c = b.color.id() as usize;
            if (1..=6).contains(&c) {
                f[8 + c - 1] = 1.0;
            }
            f
        })
        .collect()
}
