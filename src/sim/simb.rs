//! SimB: the simulated billiard table of RPIN (Qi et al., ICLR 2021), built on rapier2d.
//!
//! Conventions (shared with [`crate::render`]):
//! * positions are in pixels, `[x, y]`, origin at the top-left corner of the table, y down;
//!   pixel `(row i, col j)` is sampled at the point `(j + 0.5, i + 0.5)` as in the official
//!   generator (`tools/gen_billiard.py`, function `ar`);
//! * the walls confine the centre of ball `k` to `[r_k, W - 1 - r_k] x [r_k, H - 1 - r_k]`,
//!   the exact range the official generator tests against;
//! * velocities are in pixels per frame, time is measured in frames;
//! * frame 0 of a video is the initial state; `positions[t]` / `velocities[t]` are the state at
//!   time `t` (the official generator records the state *before* stepping frame `t`).
//!
//! The physics is rapier2d (restitution 1 with combine rule `Max`, friction 0, no damping, no
//! gravity, equal unit masses, locked rotations). Rapier applies restitution once at the end of
//! a step with the contact normal of the step start, so a fixed step would delay each impact and
//! tilt oblique impact normals by up to one step of motion. The stepper therefore aligns rapier
//! steps with impacts: inside a frame it computes the earliest analytic time of impact of the
//! current free flight (ball-ball and ball-wall), steps rapier exactly to it, then runs one
//! very short rapier step ([`IMPACT_DT`]) in which rapier resolves the contact. Rapier does all
//! the integration and every impulse; the time-of-impact search only chooses step lengths
//! (conservative advancement, i.e. continuous collision detection).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier2d::prelude::*;
use serde::{Deserialize, Serialize};

use super::SimError;

/// Length (in frames) of the short rapier step that resolves an impact.
pub const IMPACT_DT: f32 = 1.0e-4;
/// Most impacts handled one by one within a single frame; past it the rest of the frame is a
/// single rapier step (speculative contacts and CCD still keep balls apart).
pub const MAX_IMPACTS_PER_FRAME: usize = 64;
/// Whole-configuration rejection attempts (the official scheme) before sequential placement.
const WHOLE_CONFIG_TRIES: usize = 4096;
/// Tries per ball, and restarts, of the sequential fallback placement.
const SEQ_TRIES_PER_BALL: usize = 4096;
const SEQ_RESTARTS: usize = 64;
/// Largest fraction of the centre area that the balls may cover (a packing sanity bound).
const MAX_COVERAGE: f64 = 0.35;
/// Palette length guard: more balls than this is rejected by `validate` (render colours).
pub const MAX_BALLS: usize = 256;

/// SimB generator configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimbConfig {
    /// Table width in pixels.
    pub width: u32,
    /// Table height in pixels.
    pub height: u32,
    /// One radius (pixels) per ball; the number of balls is `radius.len()`.
    pub radius: Vec<f32>,
    /// Frames per video, frame 0 included.
    pub frames: usize,
    /// Speeds (px/frame) the cue ball is drawn from, uniformly.
    pub speeds: Vec<f32>,
    /// Number of equally spaced strike directions (12 = every 30 degrees).
    pub directions: usize,
}

impl Default for SimbConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl SimbConfig {
    /// The paper's setting: 64x64 table, 3 balls of radius 2, 100 frames, speeds {2,...,6}
    /// px/frame, 12 directions.
    pub fn paper() -> Self {
        Self::with_balls(3)
    }

    /// The paper's setting with `n` balls of radius 2.
    pub fn with_balls(n: usize) -> Self {
        SimbConfig {
            width: 64,
            height: 64,
            radius: vec![2.0; n],
            frames: 100,
            speeds: vec![2.0, 3.0, 4.0, 5.0, 6.0],
            directions: 12,
        }
    }

    /// Number of balls.
    pub fn num_balls(&self) -> usize {
        self.radius.len()
    }

    /// Allowed range `(lo, hi)` of the centre of a ball of radius `r`, per axis `[x, y]`.
    pub fn centre_range(&self, r: f32) -> [(f32, f32); 2] {
        [
            (r, self.width as f32 - 1.0 - r),
            (r, self.height as f32 - 1.0 - r),
        ]
    }

    /// Fastest speed (px/frame) accepted for a ball: one table length per frame.
    pub fn max_speed(&self) -> f32 {
        self.width.max(self.height) as f32
    }

    /// Checks that the configuration can be simulated.
    pub fn validate(&self) -> Result<(), SimError> {
        if self.width < 2 || self.height < 2 {
            return Err(SimError::InvalidConfig(format!(
                "table must be at least 2x2 pixels, got {}x{}",
                self.width, self.height
            )));
        }
        if self.width > 1 << 16 || self.height > 1 << 16 {
            return Err(SimError::InvalidConfig(format!(
                "table of {}x{} pixels is too large (max 65536)",
                self.width, self.height
            )));
        }
        if self.radius.is_empty() {
            return Err(SimError::InvalidConfig(
                "no balls (radius list is empty)".into(),
            ));
        }
        if self.radius.len() > MAX_BALLS {
            return Err(SimError::InvalidConfig(format!(
                "{} balls requested, at most {MAX_BALLS} supported",
                self.radius.len()
            )));
        }
        if self.frames == 0 {
            return Err(SimError::InvalidConfig("frames must be at least 1".into()));
        }
        if self.directions == 0 {
            return Err(SimError::InvalidConfig(
                "directions must be at least 1".into(),
            ));
        }
        if self.speeds.is_empty() {
            return Err(SimError::InvalidConfig("speed list is empty".into()));
        }
        for (i, s) in self.speeds.iter().enumerate() {
            if !s.is_finite() {
                return Err(SimError::NonFinite(format!("speed {i} is {s}")));
            }
            if *s < 0.0 || *s > self.max_speed() {
                return Err(SimError::InvalidConfig(format!(
                    "speed {i} is {s}, must be in [0, {}] px/frame",
                    self.max_speed()
                )));
            }
        }
        for (i, r) in self.radius.iter().enumerate() {
            if !r.is_finite() {
                return Err(SimError::NonFinite(format!("radius of ball {i} is {r}")));
            }
            if *r <= 0.0 {
                return Err(SimError::InvalidConfig(format!(
                    "radius of ball {i} must be positive, got {r}"
                )));
            }
            let [(lx, hx), (ly, hy)] = self.centre_range(*r);
            if lx > hx || ly > hy {
                return Err(SimError::InvalidConfig(format!(
                    "ball {i} of radius {r} does not fit on a {}x{} table",
                    self.width, self.height
                )));
            }
        }
        let area = (self.width as f64 - 1.0) * (self.height as f64 - 1.0);
        let covered: f64 = self
            .radius
            .iter()
            .map(|&r| std::f64::consts::PI * (r as f64) * (r as f64))
            .sum();
        if covered > MAX_COVERAGE * area {
            return Err(SimError::InvalidConfig(format!(
                "too many balls to place: they cover {:.0}% of the table (max {:.0}%)",
                100.0 * covered / area,
                100.0 * MAX_COVERAGE
            )));
        }
        Ok(())
    }
}

/// One simulated video: `positions[t][k]` and `velocities[t][k]` are ball `k` at frame `t`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SimbVideo {
    pub positions: Vec<Vec<[f32; 2]>>,
    pub velocities: Vec<Vec<[f32; 2]>>,
}

impl SimbVideo {
    /// The positions as one flat `[x0, y0, x1, y1, ...]` run, frame after frame.
    pub fn flat_positions(&self) -> Vec<f32> {
        self.positions.iter().flatten().flatten().copied().collect()
    }
}

/// `[x, y]` pairs of a flat state `[x0, y0, x1, y1, ...]` of `balls` balls, all finite.
pub fn ball_pairs(flat: &[f32], balls: usize, what: &str) -> Result<Vec<[f32; 2]>, SimError> {
    if flat.len() != 2 * balls {
        return Err(SimError::ShapeMismatch(format!(
            "{what}: {} numbers for {balls} balls, expected {}",
            flat.len(),
            2 * balls
        )));
    }
    if let Some(v) = flat.iter().find(|v| !v.is_finite()) {
        return Err(SimError::NonFinite(format!(
            "{what}: {v} is not a finite number"
        )));
    }
    Ok(flat.chunks_exact(2).map(|c| [c[0], c[1]]).collect())
}

/// Seed of video `index` of a dataset generated from `seed` (SplitMix64 mixing).
pub fn video_seed(seed: u64, index: u64) -> u64 {
    use crate::hash::splitmix64;
    splitmix64(seed ^ splitmix64(index.wrapping_add(0x5EED_0F5E_ED00_0001)))
}

/// Initial ball positions and velocities, one `[x, y]` per ball.
pub type BallState = (Vec<[f32; 2]>, Vec<[f32; 2]>);

/// Random initial state as in the paper: ball centres uniform in their allowed range with no
/// overlap (whole-configuration rejection, as the official generator), all balls at rest except
/// one drawn uniformly, struck at a speed drawn from `cfg.speeds` in one of `cfg.directions`
/// equally spaced directions (direction `k` has angle `2 pi k / directions`, measured from +x
/// towards +y, i.e. clockwise on screen).
pub fn initial_state(cfg: &SimbConfig, seed: u64) -> Result<BallState, SimError> {
    cfg.validate()?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let pos = place_balls(cfg, &mut rng)?;
    let n = cfg.num_balls();
    let mut vel = vec![[0.0f32; 2]; n];
    let cue = rng.random_range(0..n as u32) as usize;
    let dir = rng.random_range(0..cfg.directions as u32);
    let speed = cfg.speeds[rng.random_range(0..cfg.speeds.len() as u32) as usize];
    let (s, c) = direction_sin_cos(dir as u64, cfg.directions as u64);
    vel[cue] = [speed * c as f32, speed * s as f32];
    Ok((pos, vel))
}

fn sample_ball(cfg: &SimbConfig, r: f32, rng: &mut ChaCha8Rng) -> [f32; 2] {
    let [(lx, hx), (ly, hy)] = cfg.centre_range(r);
    let ux: f32 = rng.random();
    let uy: f32 = rng.random();
    [
        (lx + ux * (hx - lx)).clamp(lx, hx),
        (ly + uy * (hy - ly)).clamp(ly, hy),
    ]
}

fn overlaps(a: [f32; 2], ra: f32, b: [f32; 2], rb: f32) -> bool {
    let dx = a[0] - b[0];
    let dy = a[1] - b[1];
    let s = ra + rb;
    dx * dx + dy * dy < s * s
}

fn place_balls(cfg: &SimbConfig, rng: &mut ChaCha8Rng) -> Result<Vec<[f32; 2]>, SimError> {
    let n = cfg.num_balls();
    let mut pos = vec![[0.0f32; 2]; n];
    // The official scheme: draw every ball, reject the whole configuration on any overlap.
    for _ in 0..WHOLE_CONFIG_TRIES {
        for (p, &r) in pos.iter_mut().zip(&cfg.radius) {
            *p = sample_ball(cfg, r, rng);
        }
        if first_overlap(&pos, &cfg.radius).is_none() {
            return Ok(pos);
        }
    }
    // Crowded tables: place balls one by one.
    for _ in 0..SEQ_RESTARTS {
        let mut ok = true;
        for k in 0..n {
            let mut placed = false;
            for _ in 0..SEQ_TRIES_PER_BALL {
                let p = sample_ball(cfg, cfg.radius[k], rng);
                if (0..k).all(|j| !overlaps(p, cfg.radius[k], pos[j], cfg.radius[j])) {
                    pos[k] = p;
                    placed = true;
                    break;
                }
            }
            if !placed {
                ok = false;
                break;
            }
        }
        if ok {
            return Ok(pos);
        }
    }
    Err(SimError::Placement(format!(
        "no non-overlapping start found for {n} balls on a {}x{} table",
        cfg.width, cfg.height
    )))
}

fn first_overlap(pos: &[[f32; 2]], radius: &[f32]) -> Option<(usize, usize)> {
    for i in 0..pos.len() {
        for j in 0..i {
            if overlaps(pos[i], radius[i], pos[j], radius[j]) {
                return Some((j, i));
            }
        }
    }
    None
}

/// `(sin, cos)` of the angle `2 pi k / n`, computed with basic IEEE operations only so that it is
/// bit-identical on every platform (std's `sin`/`cos` call the platform libm).
fn direction_sin_cos(k: u64, n: u64) -> (f64, f64) {
    let k = k % n;
    // Quarter turns: angle = (q + f) * pi/2 with q in 0..4, f in [0, 1).
    let quarters = 4 * k;
    let q = quarters / n;
    let rem = quarters % n;
    let f = rem as f64 / n as f64;
    let (s, c) = if rem == 0 {
        (0.0, 1.0)
    } else if 2 * rem == n {
        (
            std::f64::consts::FRAC_1_SQRT_2,
            std::f64::consts::FRAC_1_SQRT_2,
        )
    } else {
        let x = f * std::f64::consts::FRAC_PI_2;
        (taylor_sin(x), taylor_cos(x))
    };
    match q {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// The Taylor series of sin (`first` = x, odd powers) or cos (`first` = 1, even powers), for
/// x in [0, pi/2]: terms past x^25 are far below f64 precision.
fn taylor(x: f64, first: f64, first_power: f64) -> f64 {
    let x2 = x * x;
    let (mut term, mut sum, mut k) = (first, first, first_power);
    for _ in 0..12 {
        term = -term * x2 / ((k + 1.0) * (k + 2.0));
        sum += term;
        k += 2.0;
    }
    sum
}

fn taylor_sin(x: f64) -> f64 {
    taylor(x, x, 1.0)
}

fn taylor_cos(x: f64) -> f64 {
    taylor(x, 1.0, 0.0)
}

/// The ball a start state strikes: the first one moving (ball 0 if none is).
pub fn struck_ball(velocities: &[[f32; 2]]) -> usize {
    velocities
        .iter()
        .position(|v| v[0] != 0.0 || v[1] != 0.0)
        .unwrap_or(0)
}

/// Generates one video from `seed`: random initial state as the paper, then [`simulate`].
pub fn generate(cfg: &SimbConfig, seed: u64) -> Result<SimbVideo, SimError> {
    let (pos, vel) = initial_state(cfg, seed)?;
    simulate(cfg, &pos, &vel)
}

/// Checks a user-supplied start: shapes, finiteness, centres inside the table, no overlap
/// (touching is allowed).
pub fn validate_state(
    cfg: &SimbConfig,
    init_pos: &[[f32; 2]],
    init_vel: &[[f32; 2]],
) -> Result<(), SimError> {
    cfg.validate()?;
    let n = cfg.num_balls();
    if init_pos.len() != n || init_vel.len() != n {
        return Err(SimError::ShapeMismatch(format!(
            "config has {n} balls but got {} positions and {} velocities",
            init_pos.len(),
            init_vel.len()
        )));
    }
    for k in 0..n {
        let (p, v) = (init_pos[k], init_vel[k]);
        if !(p[0].is_finite() && p[1].is_finite()) {
            return Err(SimError::NonFinite(format!(
                "position of ball {k} is {p:?}"
            )));
        }
        if !(v[0].is_finite() && v[1].is_finite()) {
            return Err(SimError::NonFinite(format!(
                "velocity of ball {k} is {v:?}"
            )));
        }
        let speed = (v[0] * v[0] + v[1] * v[1]).sqrt();
        if speed > cfg.max_speed() {
            return Err(SimError::OutOfRange(format!(
                "ball {k} moves at {speed} px/frame, at most {} allowed",
                cfg.max_speed()
            )));
        }
        let [(lx, hx), (ly, hy)] = cfg.centre_range(cfg.radius[k]);
        if p[0] < lx || p[0] > hx || p[1] < ly || p[1] > hy {
            return Err(SimError::OutOfTable(format!(
                "ball {k} at {p:?} must have its centre in [{lx}, {hx}] x [{ly}, {hy}]"
            )));
        }
    }
    if let Some((j, i)) = first_overlap(init_pos, &cfg.radius) {
        return Err(SimError::Overlap(format!(
            "balls {j} at {:?} and {i} at {:?} overlap (radii {} and {})",
            init_pos[j], init_pos[i], cfg.radius[j], cfg.radius[i]
        )));
    }
    Ok(())
}

/// Simulates `cfg.frames` frames from the given start (frame 0 = the start itself).
pub fn simulate(
    cfg: &SimbConfig,
    init_pos: &[[f32; 2]],
    init_vel: &[[f32; 2]],
) -> Result<SimbVideo, SimError> {
    validate_state(cfg, init_pos, init_vel)?;
    let mut table = Table::new(cfg, init_pos, init_vel);
    let mut positions = Vec::with_capacity(cfg.frames);
    let mut velocities = Vec::with_capacity(cfg.frames);
    positions.push(init_pos.to_vec());
    velocities.push(init_vel.to_vec());
    for t in 1..cfg.frames {
        table.advance_frame(&mut |_| {});
        let (p, v) = table.state();
        if p.iter()
            .chain(v.iter())
            .any(|a| !(a[0].is_finite() && a[1].is_finite()))
        {
            return Err(SimError::NonFinite(format!(
                "simulation diverged at frame {t}"
            )));
        }
        positions.push(p);
        velocities.push(v);
    }
    Ok(SimbVideo {
        positions,
        velocities,
    })
}

/// The rapier world of one table.
struct Table {
    world: PhysicsWorld,
    balls: Vec<RigidBodyHandle>,
    radius: Vec<f32>,
    lo: Vec<[f32; 2]>,
    hi: Vec<[f32; 2]>,
    pos: Vec<[f32; 2]>,
    vel: Vec<[f32; 2]>,
}

impl Table {
    fn new(cfg: &SimbConfig, pos: &[[f32; 2]], vel: &[[f32; 2]]) -> Self {
        let mut world = PhysicsWorld::new();
        world.gravity = Vector::ZERO;
        let p = &mut world.integration_parameters;
        p.length_unit = 1.0; // pixels
        p.warmstart_coefficient = 0.0; // no resting stacks; keep every impact self-contained
        p.contact_recycling = false; // contact distances must be exact at each impact step
        p.num_solver_iterations = 2;
        p.normalized_prediction_distance = 0.01;
        p.normalized_max_linear_velocity = Real::MAX;
        p.min_ccd_dt = IMPACT_DT * 0.5;

        let (w, h) = (cfg.width as f32, cfg.height as f32);
        // Static walls: inner faces at x = 0, x = W - 1, y = 0, y = H - 1, so a ball of radius r
        // keeps its centre in [r, W-1-r] x [r, H-1-r].
        let thick = 8.0f32;
        let walls = world.insert_body(RigidBodyBuilder::fixed());
        let wall = |cx: f32, cy: f32, hx: f32, hy: f32| {
            ColliderBuilder::cuboid(hx, hy)
                .translation(Vector::new(cx, cy))
                .restitution(1.0)
                .restitution_combine_rule(CoefficientCombineRule::Max)
                .friction(0.0)
                .friction_combine_rule(CoefficientCombineRule::Min)
        };
        let (mx, my) = ((w - 1.0) * 0.5, (h - 1.0) * 0.5);
        let (hx, hy) = (mx + thick, my + thick);
        for c in [
            wall(-thick * 0.5, my, thick * 0.5, hy),
            wall(w - 1.0 + thick * 0.5, my, thick * 0.5, hy),
            wall(mx, -thick * 0.5, hx, thick * 0.5),
            wall(mx, h - 1.0 + thick * 0.5, hx, thick * 0.5),
        ] {
            world.insert_collider(c, Some(walls));
        }

        let mut balls = Vec::with_capacity(pos.len());
        for k in 0..pos.len() {
            let body = RigidBodyBuilder::dynamic()
                .translation(Vector::new(pos[k][0], pos[k][1]))
                .linvel(Vector::new(vel[k][0], vel[k][1]))
                .lock_rotations()
                .linear_damping(0.0)
                .angular_damping(0.0)
                .can_sleep(false)
                .ccd_enabled(true);
            let collider = ColliderBuilder::ball(cfg.radius[k])
                .mass(1.0) // equal masses, whatever the radius
                .restitution(1.0)
                .restitution_combine_rule(CoefficientCombineRule::Max)
                .friction(0.0)
                .friction_combine_rule(CoefficientCombineRule::Min);
            let (hb, _) = world.insert(body, collider);
            balls.push(hb);
        }
        let radius = cfg.radius.clone();
        let lo = radius.iter().map(|&r| [r, r]).collect();
        let hi = radius.iter().map(|&r| [w - 1.0 - r, h - 1.0 - r]).collect();
        Table {
            world,
            balls,
            radius,
            lo,
            hi,
            pos: pos.to_vec(),
            vel: vel.to_vec(),
        }
    }

    fn read(&mut self) {
        for (k, h) in self.balls.iter().enumerate() {
            let b = &self.world.bodies[*h];
            let p = b.translation();
            let v = b.linvel();
            self.pos[k] = [p.x, p.y];
            self.vel[k] = [v.x, v.y];
        }
    }

    fn state(&self) -> BallState {
        (self.pos.clone(), self.vel.clone())
    }

    fn step(&mut self, dt: f32) {
        self.world.integration_parameters.dt = dt;
        self.world.step();
        self.read();
    }

    /// Earliest time of impact (frames) of the current free flight, `f32::INFINITY` if none.
    fn next_impact(&self) -> f32 {
        let (p, v) = (&self.pos, &self.vel);
        let mut t_min = f32::INFINITY;
        for k in 0..p.len() {
            for a in 0..2 {
                let t = if v[k][a] < 0.0 {
                    (self.lo[k][a] - p[k][a]) / v[k][a]
                } else if v[k][a] > 0.0 {
                    (self.hi[k][a] - p[k][a]) / v[k][a]
                } else {
                    f32::INFINITY
                };
                t_min = t_min.min(t.max(0.0));
            }
            for j in 0..k {
                let d = [p[k][0] - p[j][0], p[k][1] - p[j][1]];
                let u = [v[k][0] - v[j][0], v[k][1] - v[j][1]];
                let b = d[0] * u[0] + d[1] * u[1];
                if b >= 0.0 {
                    continue; // not approaching
                }
                let s = self.radius[k] + self.radius[j];
                let c = d[0] * d[0] + d[1] * d[1] - s * s;
                if c <= 0.0 {
                    t_min = 0.0;
                    continue;
                }
                let a2 = u[0] * u[0] + u[1] * u[1];
                let disc = b * b - a2 * c;
                if disc < 0.0 {
                    continue; // passes by
                }
                // Smaller root of a2 t^2 + 2 b t + c = 0, in the cancellation-free form.
                t_min = t_min.min(c / (-b + disc.sqrt()));
            }
        }
        t_min
    }

    /// Advances one frame (one time unit); `probe` sees the positions after every rapier step.
    fn advance_frame<F: FnMut(&[[f32; 2]])>(&mut self, probe: &mut F) {
        let mut left = 1.0f32;
        let mut impacts = 0;
        while left > 0.0 {
            let t = self.next_impact();
            if t >= left || impacts >= MAX_IMPACTS_PER_FRAME {
                self.step(left);
                probe(&self.pos);
                return;
            }
            if t > 0.0 {
                self.step(t);
                probe(&self.pos);
                left -= t;
            }
            let dt = IMPACT_DT.min(left);
            if dt > 0.0 {
                self.step(dt);
                probe(&self.pos);
                left -= dt;
            }
            impacts += 1;
        }
    }
}

/// FNV-1a (64 bit) over the shape and the f32 bits of every position and velocity.
pub fn trajectory_hash(video: &SimbVideo) -> u64 {
    let mut h = crate::hash::Fnv64::new();
    let mut eat = |bytes: &[u8]| h.update(bytes);
    for series in [&video.positions, &video.velocities] {
        eat(&(series.len() as u64).to_le_bytes());
        for frame in series.iter() {
            eat(&(frame.len() as u64).to_le_bytes());
            for p in frame {
                eat(&p[0].to_bits().to_le_bytes());
                eat(&p[1].to_bits().to_le_bytes());
            }
        }
    }
    h.finish()
}

/// Total kinetic energy (unit masses): `sum 0.5 |v|^2`.
pub fn kinetic_energy(vel: &[[f32; 2]]) -> f64 {
    vel.iter()
        .map(|v| 0.5 * ((v[0] as f64).powi(2) + (v[1] as f64).powi(2)))
        .sum()
}

/// Total momentum (unit masses).
pub fn momentum(vel: &[[f32; 2]]) -> [f64; 2] {
    vel.iter()
        .fold([0.0, 0.0], |m, v| [m[0] + v[0] as f64, m[1] + v[1] as f64])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Penetration and wall excursion after *every* rapier step (not only at frames).
    #[test]
    fn every_rapier_step_keeps_balls_apart_and_on_table() {
        for balls in [3usize, 6] {
            let cfg = SimbConfig::with_balls(balls);
            let (mut pen, mut exc, mut steps) = (f32::MIN, f32::MIN, 0usize);
            for i in 0..200 {
                let (p0, v0) = initial_state(&cfg, video_seed(7, i)).unwrap();
                let mut table = Table::new(&cfg, &p0, &v0);
                let (lo, hi) = (table.lo.clone(), table.hi.clone());
                for _ in 1..cfg.frames {
                    table.advance_frame(&mut |p: &[[f32; 2]]| {
                        steps += 1;
                        for k in 0..p.len() {
                            for a in 0..2 {
                                exc = exc.max(lo[k][a] - p[k][a]).max(p[k][a] - hi[k][a]);
                            }
                            for j in 0..k {
                                let d = ((p[k][0] - p[j][0]).powi(2) + (p[k][1] - p[j][1]).powi(2))
                                    .sqrt();
                                pen = pen.max(cfg.radius[k] + cfg.radius[j] - d);
                            }
                        }
                    });
                }
            }
            println!(
                "{balls} balls, 200 videos, {steps} rapier steps: max penetration {pen:.3e} px, \
                 max wall excursion {exc:.3e} px"
            );
            assert!(
                pen <= 0.1 && exc <= 0.1,
                "penetration {pen}, excursion {exc}"
            );
        }
    }
}
