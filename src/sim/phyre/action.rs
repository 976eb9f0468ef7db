//! PHYRE ball-tier action mapping (`SingleBallActionMapper`) and the
//! simulator's occlusion test.

use super::tasks::{Body, PhyreTask, Shape};
use crate::sim::SimError;

/// A ball-tier action in `[0,1]^3`, as float32 like PHYRE's default action set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Action {
    pub x: f32,
    pub y: f32,
    pub r: f32,
}

impl Action {
    pub fn new(x: f32, y: f32, r: f32) -> Action {
        Action { x, y, r }
    }
}

/// The red ball an action maps to: integer centre and radius in pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct UserBall {
    pub x: i32,
    pub y: i32,
    pub radius: i32,
}

impl UserBall {
    /// As a scene body (dynamic, red).
    pub fn body(&self) -> Body {
        Body::user_ball(self.x as f64, self.y as f64, self.radius as f64)
    }
}

/// Why an action is PHYRE-invalid (status INVALID_INPUT).
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Invalid {
    /// A component outside `[0,1]`.
    #[error("the action is outside [0, 1]")]
    OutOfRange,
    /// The unquantised ball is not inside the scene.
    #[error("the ball does not fit inside the scene")]
    OutsideScene,
    /// The quantised ball overlaps scene body `usize` (walls included).
    #[error("the ball overlaps body {0}")]
    Occludes(usize),
}

/// Python's `round()` on a float: nearest integer, ties to even.
pub fn round_half_even(v: f32) -> f32 {
    v.round_ties_even()
}

/// Steps 1-3 of the README: scale (float32), inside-scene check on the
/// unquantised values, then quantise. NaN/infinite components are a typed
/// error; finite values outside `[0,1]` give `Err(Invalid::OutOfRange)`.
pub fn action_to_ball(a: Action) -> Result<Result<UserBall, Invalid>, SimError> {
    if !(a.x.is_finite() && a.y.is_finite() && a.r.is_finite()) {
        return Err(SimError::InvalidAction(format!(
            "action ({}, {}, {}) has a non-finite component",
            a.x, a.y, a.r
        )));
    }
    if ![a.x, a.y, a.r].iter().all(|v| (0.0..=1.0).contains(v)) {
        return Ok(Err(Invalid::OutOfRange));
    }
    let x = a.x * 255.0f32;
    let y = a.y * 255.0f32;
    let r = a.r * 30.0f32 + 2.0f32;
    let hi = 256.0f32 - r;
    if !(r <= x && x <= hi && r <= y && y <= hi) {
        return Ok(Err(Invalid::OutsideScene));
    }
    Ok(Ok(UserBall {
        x: x as i32,
        y: y as i32,
        radius: round_half_even(r) as i32,
    }))
}

const INSIDENESS_EPS: f32 = 1e-5;

fn rotate(p: [f64; 2], angle: f32) -> [f64; 2] {
    let (s, c) = (angle.sin() as f64, angle.cos() as f64);
    [p[0] * c - p[1] * s, p[0] * s + p[1] * c]
}

/// `geometry.h` `isInsidePolygon`: strictly inside a CCW polygon.
fn is_inside_polygon(poly: &[[f64; 2]], p: [f64; 2]) -> bool {
    let n = poly.len();
    (0..n).all(|i| {
        let j = if i == 0 { n - 1 } else { i - 1 };
        let (a, b) = (poly[j], poly[i]);
        let cross = ((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0])) as f32;
        cross > 0.0
    })
}

fn sq_dist(a: [f64; 2], b: [f64; 2]) -> f32 {
    let dx = (a[0] - b[0]) as f32;
    let dy = (a[1] - b[1]) as f32;
    dx * dx + dy * dy
}

fn sq_dist_to_segment(l: [f64; 2], r: [f64; 2], p: [f64; 2]) -> f32 {
    let lr = [r[0] - l[0], r[1] - l[1]];
    let proj = (lr[0] * (p[0] - l[0]) + lr[1] * (p[1] - l[1])) as f32;
    let edge2 = sq_dist(l, r);
    if proj < 0.0 || edge2 < 1e-4 {
        sq_dist(l, p)
    } else if proj > sq_dist(l, r) {
        sq_dist(r, p)
    } else {
        let num = (lr[1] * p[0] - lr[0] * p[1] + r[0] * l[1] - r[1] * l[0]) as f32;
        num * num / edge2
    }
}

fn ball_occludes_polygon(poly: &[[f64; 2]], c: [f64; 2], radius: f32) -> bool {
    if is_inside_polygon(poly, c) {
        return true;
    }
    let n = poly.len();
    let mut best = sq_dist_to_segment(poly[n - 1], poly[0], c);
    for i in 0..n - 1 {
        best = best.min(sq_dist_to_segment(poly[i], poly[i + 1], c));
    }
    best.sqrt() + INSIDENESS_EPS < radius
}

/// Does a ball (pixels) overlap this body? PHYRE's `doesBallOccludeBody`:
/// touching is allowed, overlaps beyond 1e-5 px are not.
pub fn ball_occludes_body(center: [f64; 2], radius: f64, body: &Body) -> bool {
    body.shapes.iter().any(|s| match s {
        Shape::Polygon { vertices } => {
            let rel = rotate(
                [center[0] - body.position[0], center[1] - body.position[1]],
                -(body.angle as f32),
            );
            ball_occludes_polygon(vertices, rel, radius as f32)
        }
        Shape::Circle { radius: rb } => {
            sq_dist(center, body.position).sqrt() + INSIDENESS_EPS < (radius + rb) as f32
        }
    })
}

/// Full PHYRE validity of an action on a task: mapping, then occlusion
/// against every scene body (walls included).
pub fn place_ball(task: &PhyreTask, a: Action) -> Result<Result<UserBall, Invalid>, SimError> {
    let ball = match action_to_ball(a)? {
        Ok(b) => b,
        Err(e) => return Ok(Err(e)),
    };
    Ok(check_ball(task, ball))
}

/// Occlusion test of an already quantised ball.
pub fn check_ball(task: &PhyreTask, ball: UserBall) -> Result<UserBall, Invalid> {
    let c = [ball.x as f64, ball.y as f64];
    match task
        .bodies
        .iter()
        .position(|b| ball_occludes_body(c, ball.radius as f64, b))
    {
        Some(i) => Err(Invalid::Occludes(i)),
        None => Ok(ball),
    }
}
