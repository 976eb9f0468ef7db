//! PHYRE's world of a task on the Box2D port ([`super::box2d`]) and PHYRE's simulation loop.

use super::action::{check_ball, place_ball, Action, UserBall};
use super::box2d::{self, BodyDef, Polygon, Vec2, World};
use super::tasks::{Body, PhyreTask, Shape};
use crate::sim::SimError;

/// Revision of the default sandbox's physics, raised whenever a change moves trajectories, so
/// that data simulated before is not taken for its output (3: Box2D 2.3 itself).
pub const SANDBOX_REVISION: u32 = 3;

/// Pixels per Box2D metre (`PIXELS_IN_METER`).
pub const PIXELS_IN_METER: f32 = 6.0;
/// World steps per second; one step is 1/60 s.
pub const FPS: usize = 60;
/// The goal must hold for this many consecutive steps.
pub const STEPS_FOR_SOLUTION: usize = 180;
/// PHYRE's `DEFAULT_MAX_STEPS`.
pub const MAX_STEPS: usize = 1000;
/// Two-ball goals: touching iff centre distance < r1 + r2 + 0.1 px.
pub const BALL_TOUCHING_THRESHOLD_PX: f32 = 0.1;

/// PHYRE's world settings.
pub mod phyre_box2d {
    pub const GRAVITY: f32 = -9.8;
    pub const DENSITY: f32 = 0.25;
    pub const FRICTION: f32 = 0.5;
    pub const RESTITUTION: f32 = 0.2;
    pub const ANGULAR_DAMPING: f32 = 0.01;
    pub const LINEAR_DAMPING: f32 = 0.0;
    pub const VELOCITY_ITERATIONS: usize = 15;
    pub const POSITION_ITERATIONS: usize = 20;
}

/// Outcome of a simulation, as PHYRE's `SimulationStatus`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Status {
    /// The goal held for 180 consecutive steps (PHYRE code 1).
    Solved,
    /// Not solved within 1000 steps (PHYRE code -1).
    NotSolved,
    /// The action is out of range, outside the scene or occludes a body (PHYRE code 0).
    InvalidInput,
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Status::Solved => "solved",
            Status::NotSolved => "not solved",
            Status::InvalidInput => "invalid",
        })
    }
}

impl Status {
    /// PHYRE's integer code: 1 solved, -1 not solved, 0 invalid input.
    pub fn code(self) -> i8 {
        match self {
            Status::Solved => 1,
            Status::NotSolved => -1,
            Status::InvalidInput => 0,
        }
    }
    /// From PHYRE's integer code.
    pub fn from_code(c: i64) -> Option<Status> {
        match c {
            1 => Some(Status::Solved),
            -1 => Some(Status::NotSolved),
            0 => Some(Status::InvalidInput),
            _ => None,
        }
    }
}

/// Settings of the sandbox that may differ from PHYRE's (`Default`: PHYRE's own).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimParams {
    /// Box2D's velocity iterations per step (PHYRE: 15).
    pub velocity_iterations: usize,
    /// Box2D's position iterations per step (PHYRE: 20).
    pub position_iterations: usize,
    /// Stop once every dynamic body sleeps: from then on nothing moves, so the verdict is
    /// known.
    pub early_exit_when_asleep: bool,
}

impl Default for SimParams {
    fn default() -> Self {
        SimParams {
            velocity_iterations: phyre_box2d::VELOCITY_ITERATIONS,
            position_iterations: phyre_box2d::POSITION_ITERATIONS,
            early_exit_when_asleep: true,
        }
    }
}

impl SimParams {
    /// Set one field by name (from the CLI): `name=value`.
    pub fn set(&mut self, name: &str, value: &str) -> Result<(), SimError> {
        let bad = || SimError::BadArgument(format!("bad value {value:?} for {name}"));
        let iterations = || {
            value
                .parse::<usize>()
                .ok()
                .filter(|n| (1..=1000).contains(n))
                .ok_or_else(bad)
        };
        match name {
            "velocity_iterations" => self.velocity_iterations = iterations()?,
            "position_iterations" => self.position_iterations = iterations()?,
            "early_exit_when_asleep" => {
                self.early_exit_when_asleep = value.parse::<bool>().map_err(|_| bad())?
            }
            _ => {
                return Err(SimError::BadArgument(format!(
                    "unknown sim parameter {name:?} (velocity_iterations, position_iterations, \
                     early_exit_when_asleep)"
                )))
            }
        }
        Ok(())
    }
}

/// Pose of one body in one frame: origin in pixels (y up) and angle in radians
/// (counter-clockwise, unwrapped like Box2D's `GetAngle`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyState {
    pub x: f64,
    pub y: f64,
    pub angle: f64,
}

/// One recorded frame: the state after `step_index + 1` world steps.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub step_index: usize,
    /// Every scene body in scene order (walls included), then the user ball if any.
    pub bodies: Vec<BodyState>,
}

/// Result of [`simulate`].
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    pub status: Status,
    /// PHYRE's `stepsSimulated`: 1000 when not solved; for solved runs the
    /// step index at which the goal had held for 180 steps (steps done = value + 1).
    /// 0 for invalid input.
    pub steps_simulated: usize,
    /// The red ball, when the action was valid.
    pub user_ball: Option<UserBall>,
    /// Frames at step indices 0, stride, 2*stride, ... (empty unless `record`).
    pub frames: Vec<Frame>,
    /// Per-step goal state (`'1'`/`'0'` as PHYRE's solved_state_per_step), when recorded.
    pub solved_states: Vec<bool>,
    /// World steps actually computed (smaller than PHYRE's when the early
    /// exit on an all-asleep world fired).
    pub steps_computed: usize,
}

impl Outcome {
    /// PHYRE's answer to an action it refuses: nothing simulated.
    pub fn invalid() -> Self {
        Outcome {
            status: Status::InvalidInput,
            steps_simulated: 0,
            user_ball: None,
            frames: Vec::new(),
            solved_states: Vec::new(),
            steps_computed: 0,
        }
    }

    /// The scene bodies (plus the user ball) posed as in frame `k`.
    pub fn posed_bodies(&self, task: &PhyreTask, k: usize) -> Result<Vec<Body>, SimError> {
        let f = self.frames.get(k).ok_or_else(|| {
            SimError::BadArgument(format!(
                "frame {k} out of range (have {})",
                self.frames.len()
            ))
        })?;
        Ok(pose_bodies(&scene_with_ball(task, self.user_ball), f))
    }
}

/// Task bodies followed by the user ball (if any).
pub fn scene_with_ball(task: &PhyreTask, ball: Option<UserBall>) -> Vec<Body> {
    let mut b = task.bodies.clone();
    if let Some(ball) = ball {
        b.push(ball.body());
    }
    b
}

/// Copy of `bodies` with poses taken from `frame`.
pub fn pose_bodies(bodies: &[Body], frame: &Frame) -> Vec<Body> {
    bodies
        .iter()
        .zip(&frame.bodies)
        .map(|(b, s)| Body {
            position: [s.x, s.y],
            angle: s.angle,
            ..b.clone()
        })
        .collect()
}

/// Pixels (f64, as PHYRE's task files) to Box2D metres, as PHYRE converts them.
fn p2m(px: f64) -> f32 {
    (px / PIXELS_IN_METER as f64) as f32
}

enum GoalCheck {
    /// Two single-circle bodies: centres closer than `limit_px`.
    TwoBall { a: usize, b: usize, limit_px: f64 },
    /// Any touching Box2D contact between the two bodies.
    Contact { a: usize, b: usize },
}

/// A PHYRE scene as a Box2D world: body `i` is scene body `i`.
pub struct PhyreWorld {
    world: World,
    goal: GoalCheck,
    params: SimParams,
    /// Static bodies keep their task pose exactly (Box2D never moves them).
    fixed: Vec<Option<BodyState>>,
}

impl PhyreWorld {
    /// Build the world of `bodies` (scene order, user ball last) with `task`'s goal.
    pub fn new(
        task: &PhyreTask,
        bodies: &[Body],
        params: &SimParams,
    ) -> Result<PhyreWorld, SimError> {
        use phyre_box2d::*;
        let mut world = World::new(Vec2::new(0.0, GRAVITY));
        for (i, b) in bodies.iter().enumerate() {
            let id = world.create_body(&BodyDef {
                dynamic: b.dynamic,
                position: Vec2::new(p2m(b.position[0]), p2m(b.position[1])),
                angle: b.angle as f32,
                linear_damping: LINEAR_DAMPING,
                angular_damping: ANGULAR_DAMPING,
            });
            for s in &b.shapes {
                let shape = match s {
                    Shape::Circle { radius } => box2d::Shape::Circle {
                        p: Vec2::ZERO,
                        radius: p2m(*radius),
                    },
                    Shape::Polygon { vertices } => {
                        let pts: Vec<Vec2> = vertices
                            .iter()
                            .map(|v| Vec2::new(p2m(v[0]), p2m(v[1])))
                            .collect();
                        box2d::Shape::Polygon(Polygon::new(&pts).ok_or_else(|| {
                            SimError::BadTaskFile(format!("body {i}: degenerate polygon"))
                        })?)
                    }
                };
                let density = if b.dynamic { DENSITY } else { 0.0 };
                world.create_fixture(id, shape, density, FRICTION, RESTITUTION);
            }
        }
        let (g1, g2) = (task.goal.body1, task.goal.body2);
        if g1 >= bodies.len() || g2 >= bodies.len() {
            return Err(SimError::BadTaskFile(format!(
                "{}: goal body out of range",
                task.task_id
            )));
        }
        let goal = if task.is_two_ball_goal() {
            let r = |i: usize| match bodies[i].shapes[0] {
                Shape::Circle { radius } => radius,
                Shape::Polygon { .. } => 0.0,
            };
            GoalCheck::TwoBall {
                a: g1,
                b: g2,
                limit_px: r(g1) + r(g2) + BALL_TOUCHING_THRESHOLD_PX as f64,
            }
        } else {
            GoalCheck::Contact { a: g1, b: g2 }
        };
        let fixed = bodies
            .iter()
            .map(|b| {
                (!b.dynamic).then_some(BodyState {
                    x: b.position[0],
                    y: b.position[1],
                    angle: b.angle,
                })
            })
            .collect();
        Ok(PhyreWorld {
            world,
            goal,
            params: *params,
            fixed,
        })
    }

    /// One 1/60 s world step.
    pub fn step(&mut self) {
        self.world.step(
            (1.0 / FPS as f64) as f32,
            self.params.velocity_iterations,
            self.params.position_iterations,
        );
    }

    /// PHYRE's goal relation on the current state.
    pub fn goal_holds(&self) -> bool {
        match self.goal {
            GoalCheck::TwoBall { a, b, limit_px } => {
                let d = (self.world.position(a) - self.world.position(b)).length();
                (d as f64) * (PIXELS_IN_METER as f64) < limit_px
            }
            GoalCheck::Contact { a, b } => self.world.touching(a, b),
        }
    }

    /// Every dynamic body sleeps: nothing moves again.
    pub fn asleep(&self) -> bool {
        self.world.asleep()
    }

    /// Current poses (pixels, y up; angles continuous across turns).
    pub fn state(&self) -> Result<Vec<BodyState>, SimError> {
        self.fixed
            .iter()
            .enumerate()
            .map(|(i, fixed)| {
                if let Some(s) = fixed {
                    return Ok(*s);
                }
                let p = self.world.position(i);
                let s = BodyState {
                    x: p.x as f64 * PIXELS_IN_METER as f64,
                    y: p.y as f64 * PIXELS_IN_METER as f64,
                    angle: self.world.angle(i) as f64,
                };
                if s.x.is_finite() && s.y.is_finite() && s.angle.is_finite() {
                    Ok(s)
                } else {
                    Err(SimError::NonFinite(format!("body {i}")))
                }
            })
            .collect()
    }
}

/// Simulate `task` with an optional action using the tuned [`SimParams`].
///
/// * Action components that are NaN/infinite -> `Err(SimError::InvalidAction)`.
/// * Finite but outside `[0,1]`, outside the scene or occluding a body ->
///   `Ok` with `Status::InvalidInput` (PHYRE's behaviour).
/// * `stride == 0` -> `Err(SimError::BadArgument)`.
///
/// `record` keeps frames every `stride` steps (frame k = state after
/// k*stride + 1 steps) and the per-step goal state.
pub fn simulate(
    task: &PhyreTask,
    action: Option<Action>,
    stride: usize,
    record: bool,
) -> Result<Outcome, SimError> {
    simulate_with(task, action, stride, record, &SimParams::default())
}

/// [`simulate`] with explicit settings.
pub fn simulate_with(
    task: &PhyreTask,
    action: Option<Action>,
    stride: usize,
    record: bool,
    params: &SimParams,
) -> Result<Outcome, SimError> {
    let ball = match action {
        None => None,
        Some(a) => match place_ball(task, a)? {
            Ok(b) => Some(b),
            Err(_) => return invalid_outcome(stride),
        },
    };
    simulate_with_ball(task, ball, stride, record, params)
}

fn check_stride(stride: usize) -> Result<(), SimError> {
    if stride == 0 {
        return Err(SimError::BadArgument("stride must be >= 1".into()));
    }
    Ok(())
}

/// An action PHYRE rejects, once the stride is known to be valid.
fn invalid_outcome(stride: usize) -> Result<Outcome, SimError> {
    check_stride(stride)?;
    Ok(Outcome::invalid())
}

/// The task's bodies plus `ball`, simulated.
fn simulate_with_ball(
    task: &PhyreTask,
    ball: Option<UserBall>,
    stride: usize,
    record: bool,
    params: &SimParams,
) -> Result<Outcome, SimError> {
    simulate_bodies(
        task,
        &scene_with_ball(task, ball),
        ball,
        stride,
        record,
        params,
    )
}

/// Simulate a literal red ball (pixels). A zero/negative radius is a typed
/// error ([`SimError::InvalidAction`]); a ball outside the scene
/// (`r <= x <= 256 - r` fails) or occluding a body gives `Status::InvalidInput`.
pub fn simulate_user_ball(
    task: &PhyreTask,
    ball: UserBall,
    stride: usize,
    record: bool,
) -> Result<Outcome, SimError> {
    if ball.radius <= 0 {
        return Err(SimError::InvalidAction(format!(
            "ball radius {} must be positive",
            ball.radius
        )));
    }
    let size = super::tasks::SCENE_SIZE as i32;
    let inside = ball.radius <= ball.x
        && ball.x <= size - ball.radius
        && ball.radius <= ball.y
        && ball.y <= size - ball.radius;
    if !inside || check_ball(task, ball).is_err() {
        return invalid_outcome(stride);
    }
    simulate_with_ball(task, Some(ball), stride, record, &SimParams::default())
}

/// Simulate an explicit body list (scene bodies then user balls) with the
/// goal of `task`; no occlusion check. Used by tests and tools.
pub fn simulate_bodies(
    task: &PhyreTask,
    bodies: &[Body],
    ball: Option<UserBall>,
    stride: usize,
    record: bool,
    params: &SimParams,
) -> Result<Outcome, SimError> {
    check_stride(stride)?;
    let mut w = PhyreWorld::new(task, bodies, params)?;
    let mut frames = Vec::new();
    let mut states = Vec::new();
    let mut count = 0usize;
    let mut solved = false;
    let mut step = 0usize;
    let mut computed = 0usize;
    while step < MAX_STEPS {
        w.step();
        computed += 1;
        if record && step.is_multiple_of(stride) {
            frames.push(Frame {
                step_index: step,
                bodies: w.state()?,
            });
        }
        let holds = w.goal_holds();
        if record {
            states.push(holds);
        }
        if holds {
            count += 1;
            if count >= STEPS_FOR_SOLUTION {
                solved = true;
                break;
            }
        } else {
            count = 0;
        }
        if !record && count + (MAX_STEPS - 1 - step) < STEPS_FOR_SOLUTION {
            // Too few steps left for a 180-step streak: the verdict is known.
            step = MAX_STEPS;
            break;
        }
        if params.early_exit_when_asleep && w.asleep() {
            // Frozen world: the goal state can no longer change. Finish the
            // bookkeeping PHYRE's loop would do without stepping.
            let last_index = if holds && step + (STEPS_FOR_SOLUTION - count) < MAX_STEPS {
                solved = true;
                step + (STEPS_FOR_SOLUTION - count)
            } else {
                MAX_STEPS - 1
            };
            if record {
                let last = w.state()?;
                for s in step + 1..=last_index {
                    if s.is_multiple_of(stride) {
                        frames.push(Frame {
                            step_index: s,
                            bodies: last.clone(),
                        });
                    }
                    states.push(holds);
                }
            }
            step = last_index;
            break;
        }
        step += 1;
    }
    if !solved {
        step = MAX_STEPS;
    }
    Ok(Outcome {
        status: if solved {
            Status::Solved
        } else {
            Status::NotSolved
        },
        steps_simulated: step,
        user_ball: ball,
        frames,
        solved_states: states,
        steps_computed: computed,
    })
}

/// FNV-1a hash of an outcome: status, steps and every recorded pose (bit
/// patterns), for determinism checks.
pub fn trajectory_hash(outcome: &Outcome) -> u64 {
    let mut h = crate::hash::Fnv64::new();
    let mut eat = |bytes: &[u8]| h.update(bytes);
    eat(&[outcome.status.code() as u8]);
    eat(&(outcome.steps_simulated as u64).to_le_bytes());
    for f in &outcome.frames {
        eat(&(f.step_index as u64).to_le_bytes());
        for b in &f.bodies {
            eat(&b.x.to_bits().to_le_bytes());
            eat(&b.y.to_bits().to_le_bytes());
            eat(&b.angle.to_bits().to_le_bytes());
        }
    }
    for &s in &outcome.solved_states {
        eat(&[s as u8]);
    }
    h.finish()
}
