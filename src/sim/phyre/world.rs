//! The rapier2d world of a PHYRE task and PHYRE's simulation loop.

use rapier2d::prelude::*;

use super::action::{check_ball, place_ball, Action, UserBall};
use super::tasks::{Body, PhyreTask, Shape};
use crate::sim::SimError;

mod toi;

/// Revision of the default sandbox's physics, raised whenever a change moves trajectories, so
/// that data simulated before is not taken for its output (2: Box2D's time of impact).
pub const SANDBOX_REVISION: u32 = 2;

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

/// Box2D constants the world mimics.
pub mod box2d {
    /// `b2_linearSlop` (m).
    pub const LINEAR_SLOP: f32 = 0.005;
    /// `b2_polygonRadius` = 2 * linear slop (m): the skin around every polygon.
    pub const POLYGON_RADIUS: f32 = 2.0 * LINEAR_SLOP;
    pub const GRAVITY: f32 = -9.8;
    pub const DENSITY: f32 = 0.25;
    pub const FRICTION: f32 = 0.5;
    pub const RESTITUTION: f32 = 0.2;
    pub const ANGULAR_DAMPING: f32 = 0.01;
    pub const LINEAR_DAMPING: f32 = 0.0;
    /// `b2_timeToSleep` (s).
    pub const TIME_TO_SLEEP: f32 = 0.5;
    /// `b2_linearSleepTolerance` (m/s).
    pub const LINEAR_SLEEP_TOLERANCE: f32 = 0.01;
    /// `b2_angularSleepTolerance` (rad/s): 2 degrees per second.
    pub const ANGULAR_SLEEP_TOLERANCE: f32 = 2.0 / 180.0 * core::f32::consts::PI;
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

/// Rapier settings used to mimic PHYRE's Box2D world. `Default` is the tuned set.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimParams {
    /// Rapier substeps per 1/60 s step (`num_solver_iterations`).
    pub num_solver_iterations: usize,
    /// PGS iterations per substep.
    pub num_internal_pgs_iterations: usize,
    /// Stabilisation (unbiased) iterations per substep.
    pub num_internal_stabilization_iterations: usize,
    /// Contact softness between dynamic bodies.
    pub contact_natural_frequency: f32,
    pub contact_damping_ratio: f32,
    /// Contact softness against static bodies.
    pub static_contact_natural_frequency: f32,
    pub static_contact_damping_ratio: f32,
    /// `normalized_allowed_linear_error` (m; length unit 1).
    pub allowed_linear_error: f32,
    /// `normalized_prediction_distance` (m).
    pub prediction_distance: f32,
    /// `normalized_max_corrective_velocity` (m/s).
    pub max_corrective_velocity: f32,
    /// Contact skin on polygon colliders (m). Box2D's polygon radius is 0.01.
    pub polygon_skin: f32,
    /// Contact skin on circle colliders (m). Box2D circles have none.
    pub circle_skin: f32,
    /// Box2D's skin for the touching test (m): a goal pair is touching when a
    /// manifold point has `dist <= touch_radius * (number of polygons in the
    /// pair) + touching_slack`, i.e. Box2D's `IsTouching` (a manifold point
    /// within the summed polygon radii, `b2_polygonRadius` = 0.01 m).
    pub touch_radius: f32,
    /// Extra margin of the touching test (m).
    pub touching_slack: f32,
    /// `max_ccd_substeps` (0 disables CCD).
    pub max_ccd_substeps: usize,
    /// Rapier's own sleeping: threshold on the farthest-point speed (m/s);
    /// negative: bodies never sleep in rapier (the tuned choice: rapier's
    /// island sleeping freezes bodies Box2D keeps moving).
    pub sleep_linear_threshold: f32,
    /// Rapier: time below the threshold before sleeping (s).
    pub time_until_sleep: f32,
    /// Stop early once Box2D would have put the whole world to sleep: every
    /// dynamic body below `freeze_linear_tolerance` and
    /// `freeze_angular_tolerance` for `freeze_time` (Box2D's
    /// `b2_linearSleepTolerance`, `b2_angularSleepTolerance`,
    /// `b2_timeToSleep`). From then on nothing moves, so the verdict is known.
    pub early_exit_when_asleep: bool,
    /// m/s (Box2D 0.01).
    pub freeze_linear_tolerance: f32,
    /// rad/s (Box2D 2 degrees/s).
    pub freeze_angular_tolerance: f32,
    /// s (Box2D 0.5).
    pub freeze_time: f32,
    /// Rapier's contact recycling (skip narrow phase for barely moving pairs).
    pub contact_recycling: bool,
    /// `warmstart_coefficient`.
    pub warmstart_coefficient: f32,
    /// Box2D's `b2_velocityThreshold` (m/s): no restitution for contacts
    /// approaching slower than this (rapier has no such threshold; applied
    /// with a contact-modification hook). Negative disables the hook.
    pub restitution_velocity_threshold: f32,
    /// Keep rapier's speculative (not yet touching) contacts between two
    /// dynamic bodies. Box2D has none (and no TOI for dynamic pairs): with
    /// `false` the hook drops them, so dynamic pairs collide only once they
    /// overlap (within the skins), like Box2D.
    pub dynamic_speculative: bool,
    /// Solve friction in the biased pass too (rapier's `friction_in_bias_pass`).
    pub friction_in_bias_pass: bool,
    /// Let bodies spin faster than rapier's default ~45 deg/substep clamp
    /// (Box2D clamps at 90 deg/step).
    pub allow_fast_rotation: bool,
    /// Box2D's island sleeping: a group of dynamic bodies joined by touching
    /// contacts whose every member has been still (`freeze_*` tolerances) for
    /// `freeze_time` stops until an awake body touches it, even while other
    /// bodies move elsewhere (`b2Island::Solve`; `b2World::Solve` wakes it).
    pub island_sleep: bool,
    /// Add gravity's whole 1/60 s velocity to every awake dynamic body before the step, as
    /// Box2D's `b2Island::Solve` does, instead of rapier's per-substep gravity: with
    /// substeps, free fall then still follows Box2D's one semi-implicit Euler step.
    pub gravity_before_step: bool,
    /// Box2D's continuous collision against static shapes (`b2World::SolveTOI`) after each
    /// step: an impact lands at Box2D's time and place instead of a step late and deeper.
    pub toi: bool,
}

impl Default for SimParams {
    /// The tuned set (see the crate docs for the reasoning and the agreement
    /// it reaches on PHYRE's Box2D labels).
    fn default() -> Self {
        SimParams {
            // Box2D runs one 1/60 s step with 15 velocity iterations and 20
            // position iterations; one rapier substep with 15 PGS iterations
            // and 15 unbiased (relax) iterations mimics that. Substeps would
            // change free fall (semi-implicit Euler per substep).
            num_solver_iterations: 1,
            num_internal_pgs_iterations: 15,
            num_internal_stabilization_iterations: 15,
            // Near-rigid contacts (Box2D's are rigid with strong position
            // correction): 60 Hz, critically damped.
            contact_natural_frequency: 60.0,
            contact_damping_ratio: 1.0,
            static_contact_natural_frequency: 60.0,
            static_contact_damping_ratio: 1.0,
            allowed_linear_error: box2d::LINEAR_SLOP,
            prediction_distance: 0.002,
            // Box2D's position solver moves up to 0.2 m per iteration.
            max_corrective_velocity: 100.0,
            polygon_skin: box2d::POLYGON_RADIUS,
            circle_skin: 0.0,
            touch_radius: box2d::POLYGON_RADIUS,
            // Box2D rests one linear slop inside the skin, rapier exactly on it.
            touching_slack: box2d::LINEAR_SLOP,
            max_ccd_substeps: 1,
            sleep_linear_threshold: -1.0,
            time_until_sleep: box2d::TIME_TO_SLEEP,
            early_exit_when_asleep: true,
            freeze_linear_tolerance: box2d::LINEAR_SLEEP_TOLERANCE,
            freeze_angular_tolerance: box2d::ANGULAR_SLEEP_TOLERANCE,
            freeze_time: box2d::TIME_TO_SLEEP,
            contact_recycling: true,
            warmstart_coefficient: 1.0,
            restitution_velocity_threshold: 1.0,
            allow_fast_rotation: true,
            friction_in_bias_pass: true,
            dynamic_speculative: false,
            island_sleep: true,
            gravity_before_step: false,
            toi: true,
        }
    }
}

impl SimParams {
    /// Set one field by name (for tuning from the CLI): `name=value`.
    pub fn set(&mut self, name: &str, value: &str) -> Result<(), SimError> {
        let bad = || SimError::BadArgument(format!("bad value {value:?} for {name}"));
        let f = || {
            value
                .parse::<f32>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(bad)
        };
        let u = || value.parse::<usize>().map_err(|_| bad());
        let b = || value.parse::<bool>().map_err(|_| bad());
        match name {
            "num_solver_iterations" => self.num_solver_iterations = u()?,
            "num_internal_pgs_iterations" => self.num_internal_pgs_iterations = u()?,
            "num_internal_stabilization_iterations" => {
                self.num_internal_stabilization_iterations = u()?
            }
            "contact_natural_frequency" => self.contact_natural_frequency = f()?,
            "contact_damping_ratio" => self.contact_damping_ratio = f()?,
            "static_contact_natural_frequency" => self.static_contact_natural_frequency = f()?,
            "static_contact_damping_ratio" => self.static_contact_damping_ratio = f()?,
            "allowed_linear_error" => self.allowed_linear_error = f()?,
            "prediction_distance" => self.prediction_distance = f()?,
            "max_corrective_velocity" => self.max_corrective_velocity = f()?,
            "polygon_skin" => self.polygon_skin = f()?,
            "circle_skin" => self.circle_skin = f()?,
            "touching_slack" => self.touching_slack = f()?,
            "touch_radius" => self.touch_radius = f()?,
            "max_ccd_substeps" => self.max_ccd_substeps = u()?,
            "sleep_linear_threshold" => self.sleep_linear_threshold = f()?,
            "time_until_sleep" => self.time_until_sleep = f()?,
            "early_exit_when_asleep" => self.early_exit_when_asleep = b()?,
            "freeze_linear_tolerance" => self.freeze_linear_tolerance = f()?,
            "freeze_angular_tolerance" => self.freeze_angular_tolerance = f()?,
            "freeze_time" => self.freeze_time = f()?,
            "contact_recycling" => self.contact_recycling = b()?,
            "warmstart_coefficient" => self.warmstart_coefficient = f()?,
            "restitution_velocity_threshold" => self.restitution_velocity_threshold = f()?,
            "allow_fast_rotation" => self.allow_fast_rotation = b()?,
            "island_sleep" => self.island_sleep = b()?,
            "gravity_before_step" => self.gravity_before_step = b()?,
            "friction_in_bias_pass" => self.friction_in_bias_pass = b()?,
            "dynamic_speculative" => self.dynamic_speculative = b()?,
            "toi" => self.toi = b()?,
            _ => {
                return Err(SimError::BadArgument(format!(
                    "unknown sim parameter {name:?}"
                )))
            }
        }
        Ok(())
    }

    fn uses_hook(&self) -> bool {
        self.restitution_velocity_threshold >= 0.0 || !self.dynamic_speculative
    }

    fn integration_parameters(&self) -> IntegrationParameters {
        let mut p = IntegrationParameters {
            dt: 1.0 / FPS as f32,
            num_solver_iterations: self.num_solver_iterations.max(1),
            num_internal_pgs_iterations: self.num_internal_pgs_iterations.max(1),
            num_internal_stabilization_iterations: self.num_internal_stabilization_iterations,
            normalized_allowed_linear_error: self.allowed_linear_error,
            normalized_prediction_distance: self.prediction_distance,
            normalized_max_corrective_velocity: self.max_corrective_velocity,
            max_ccd_substeps: self.max_ccd_substeps,
            contact_recycling: self.contact_recycling,
            friction_in_bias_pass: self.friction_in_bias_pass,
            warmstart_coefficient: self.warmstart_coefficient,
            length_unit: 1.0,
            ..IntegrationParameters::default()
        };
        p.contact_softness =
            SpringCoefficients::new(self.contact_natural_frequency, self.contact_damping_ratio);
        p.static_contact_softness = SpringCoefficients::new(
            self.static_contact_natural_frequency,
            self.static_contact_damping_ratio,
        );
        p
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

fn p2m(px: f64) -> f32 {
    (px as f32) / PIXELS_IN_METER
}

/// Box2D's restitution velocity threshold as a rapier contact hook.
struct RestitutionThreshold {
    threshold: f32,
    gravity_dt: Vector,
    dynamic_speculative: bool,
}

impl PhysicsHooks for RestitutionThreshold {
    fn modify_solver_contacts(&self, ctx: &mut ContactModificationContext) {
        let ModifiableContacts::Rigid(m) = &mut ctx.contacts else {
            return;
        };
        let bodies = ctx.bodies;
        if !self.dynamic_speculative {
            let dynamic = |h: Option<RigidBodyHandle>| {
                h.and_then(|h| bodies.get(h))
                    .is_some_and(|b| b.is_dynamic())
            };
            if dynamic(ctx.rigid_body1) && dynamic(ctx.rigid_body2) {
                m.solver_contacts.retain(|c| c.dist <= 0.0);
            }
        }
        if *m.restitution == 0.0 || self.threshold < 0.0 {
            return;
        }
        let vel = |h: Option<RigidBodyHandle>, p: Vector| -> Vector {
            match h.and_then(|h| bodies.get(h)) {
                Some(rb) if rb.is_dynamic() => rb.velocity_at_point(p) + self.gravity_dt,
                Some(rb) => rb.velocity_at_point(p),
                None => Vector::ZERO,
            }
        };
        let n = *m.normal;
        let mut approach = 0.0f32;
        for c in m.solver_contacts.iter() {
            let v1 = vel(ctx.rigid_body1, c.anchor1);
            let v2 = vel(ctx.rigid_body2, c.anchor2);
            approach = approach.max((v1 - v2).dot(n));
        }
        if approach < self.threshold {
            *m.restitution = 0.0;
        }
    }
}

struct GoalCheck {
    colliders1: Vec<ColliderHandle>,
    colliders2: Vec<ColliderHandle>,
    /// Two-ball case: (handle1, handle2, r1 + r2 + threshold) in metres.
    two_ball: Option<(RigidBodyHandle, RigidBodyHandle, f32)>,
}

/// A PHYRE scene built as a rapier world.
pub struct PhyreWorld {
    world: PhysicsWorld,
    handles: Vec<RigidBodyHandle>,
    dynamic: Vec<RigidBodyHandle>,
    dynamic_colliders: Vec<Vec<ColliderHandle>>,
    goal: GoalCheck,
    params: SimParams,
    angles: Vec<f64>,
    hooks: RestitutionThreshold,
    /// Per dynamic body (index into `dynamic`): Box2D's `m_sleepTime`.
    still: Vec<f32>,
    /// Per dynamic body: asleep in Box2D's sense, with the pose it fell asleep in.
    asleep: Vec<Option<Pose>>,
    /// Touching pairs of dynamic bodies (indices into `dynamic`) at the current poses:
    /// the contact graph Box2D's next step builds its islands from.
    touching: Vec<(usize, usize)>,
    /// Static colliders with their bounding boxes, for the TOI search.
    statics: Vec<(ColliderHandle, Aabb)>,
    /// Per dynamic body: its pose at the start of the step, unless asleep (for the TOI).
    starts: Vec<Option<Pose>>,
}

impl PhyreWorld {
    /// Build the world of `bodies` (scene order, user ball last) with `task`'s goal.
    pub fn new(
        task: &PhyreTask,
        bodies: &[Body],
        params: &SimParams,
    ) -> Result<PhyreWorld, SimError> {
        let mut world = PhysicsWorld::new();
        world.gravity = if params.gravity_before_step {
            Vector::ZERO
        } else {
            Vector::new(0.0, box2d::GRAVITY)
        };
        world.integration_parameters = params.integration_parameters();
        let mut handles = Vec::with_capacity(bodies.len());
        let mut dynamic = Vec::new();
        let mut colliders = Vec::with_capacity(bodies.len());
        for (i, b) in bodies.iter().enumerate() {
            let mut rb = if b.dynamic {
                RigidBodyBuilder::dynamic()
            } else {
                RigidBodyBuilder::fixed()
            };
            rb = rb
                .translation(Vector::new(p2m(b.position[0]), p2m(b.position[1])))
                .rotation(b.angle as f32)
                .angular_damping(box2d::ANGULAR_DAMPING)
                .linear_damping(box2d::LINEAR_DAMPING)
                .allow_fast_rotation(params.allow_fast_rotation);
            let mut rb = rb.build();
            if b.dynamic {
                let act = rb.activation_mut();
                act.normalized_linear_threshold = params.sleep_linear_threshold;
                act.time_until_sleep = params.time_until_sleep;
                if params.sleep_linear_threshold < 0.0 {
                    act.angular_threshold = -1.0;
                }
            }
            let h = world.bodies.insert(rb);
            let mut cs = Vec::with_capacity(b.shapes.len());
            for s in &b.shapes {
                let (builder, skin) = match s {
                    Shape::Circle { radius } => {
                        (ColliderBuilder::ball(p2m(*radius)), params.circle_skin)
                    }
                    Shape::Polygon { vertices } => {
                        let pts: Vec<Vector> = vertices
                            .iter()
                            .map(|v| Vector::new(p2m(v[0]), p2m(v[1])))
                            .collect();
                        let cb = ColliderBuilder::convex_polyline(pts).ok_or_else(|| {
                            SimError::BadTaskFile(format!(
                                "body {i}: polygon is not convex for rapier"
                            ))
                        })?;
                        (cb, params.polygon_skin)
                    }
                };
                let c = builder
                    .density(if b.dynamic { box2d::DENSITY } else { 0.0 })
                    .friction(box2d::FRICTION)
                    .friction_combine_rule(CoefficientCombineRule::GeometricMean)
                    .restitution(box2d::RESTITUTION)
                    .restitution_combine_rule(CoefficientCombineRule::Max)
                    .contact_skin(skin)
                    .active_hooks(if params.uses_hook() {
                        ActiveHooks::MODIFY_SOLVER_CONTACTS
                    } else {
                        ActiveHooks::empty()
                    })
                    .build();
                cs.push(world.colliders.insert_with_parent(c, h, &mut world.bodies));
            }
            if b.dynamic {
                dynamic.push(h);
            }
            handles.push(h);
            colliders.push(cs);
        }
        let (g1, g2) = (task.goal.body1, task.goal.body2);
        if g1 >= bodies.len() || g2 >= bodies.len() {
            return Err(SimError::BadTaskFile(format!(
                "{}: goal body out of range",
                task.task_id
            )));
        }
        let two_ball = if task.is_two_ball_goal() {
            let r = |i: usize| match bodies[i].shapes[0] {
                Shape::Circle { radius } => p2m(radius),
                Shape::Polygon { .. } => 0.0,
            };
            Some((
                handles[g1],
                handles[g2],
                r(g1) + r(g2) + BALL_TOUCHING_THRESHOLD_PX / PIXELS_IN_METER,
            ))
        } else {
            None
        };
        let goal = GoalCheck {
            colliders1: colliders[g1].clone(),
            colliders2: colliders[g2].clone(),
            two_ball,
        };
        let angles = bodies.iter().map(|b| b.angle as f32 as f64).collect();
        let hooks = RestitutionThreshold {
            threshold: params.restitution_velocity_threshold,
            // Velocities already hold this step's gravity when it is added before the step.
            gravity_dt: if params.gravity_before_step {
                Vector::ZERO
            } else {
                Vector::new(0.0, box2d::GRAVITY / FPS as f32)
            },
            dynamic_speculative: params.dynamic_speculative,
        };
        let still = vec![0.0; dynamic.len()];
        let asleep = vec![None; dynamic.len()];
        let mut w = PhyreWorld {
            world,
            handles,
            dynamic,
            dynamic_colliders: Vec::new(),
            goal,
            params: *params,
            angles,
            hooks,
            still,
            asleep,
            touching: Vec::new(),
            statics: Vec::new(),
            starts: Vec::new(),
        };
        w.statics = w
            .world
            .colliders
            .iter()
            .filter(|(_, c)| c.parent().is_some_and(|p| !w.world.bodies[p].is_dynamic()))
            .map(|(h, c)| (h, c.compute_aabb()))
            .collect();
        w.dynamic_colliders = w
            .dynamic
            .iter()
            .map(|h| w.world.bodies[*h].colliders().to_vec())
            .collect();
        w.update_touching();
        Ok(w)
    }

    /// One 1/60 s world step.
    pub fn step(&mut self) {
        if self.params.island_sleep {
            self.wake_touched();
        }
        if self.params.gravity_before_step {
            let dv = Vector::new(0.0, box2d::GRAVITY / FPS as f32);
            for (k, h) in self.dynamic.iter().enumerate() {
                if self.asleep[k].is_none() {
                    let rb = &mut self.world.bodies[*h];
                    let v = rb.linvel();
                    rb.set_linvel(v + dv, false);
                }
            }
        }
        if self.params.toi {
            self.starts.clear();
            let bodies = &self.world.bodies;
            self.starts.extend(
                self.dynamic
                    .iter()
                    .zip(&self.asleep)
                    .map(|(h, s)| s.is_none().then(|| *bodies[*h].position())),
            );
        }
        if self.params.uses_hook() {
            self.world.step_with_events(&self.hooks, &());
        } else {
            self.world.step();
        }
        // Rapier moved the bodies Box2D would have left asleep: put them back.
        for (k, pose) in self.asleep.iter().enumerate() {
            if let Some(pose) = pose {
                let rb = &mut self.world.bodies[self.dynamic[k]];
                rb.set_position(*pose, false);
                rb.set_linvel(Vector::ZERO, false);
                rb.set_angvel(0.0, false);
            }
        }
        if self.params.toi {
            self.solve_toi();
        }
    }

    /// Box2D's island search wakes every sleeping body that an awake body touches
    /// (directly or through other touching bodies), with its sleep timer reset.
    fn wake_touched(&mut self) {
        if self.asleep.iter().all(Option::is_none) {
            return;
        }
        loop {
            let mut woke = false;
            for &(a, b) in &self.touching {
                let (sa, sb) = (self.asleep[a].is_some(), self.asleep[b].is_some());
                if sa != sb {
                    let k = if sa { a } else { b };
                    self.asleep[k] = None;
                    self.still[k] = 0.0;
                    woke = true;
                }
            }
            if !woke {
                break;
            }
        }
    }

    /// Recompute the touching pairs of dynamic bodies at the current poses.
    fn update_touching(&mut self) {
        self.touching.clear();
        if !self.params.island_sleep {
            return;
        }
        // The graph is read next step only to wake a sleeping body or to put an island to
        // sleep, which needs every member still for `freeze_time`: while no body is asleep
        // and none can reach that by the next step, skip the distance queries.
        // Likewise a pair of two awake bodies that cannot sleep next step decides nothing.
        let dt = 1.0 / FPS as f32;
        let n = self.dynamic.len();
        let matters: Vec<bool> = (0..n)
            .map(|k| self.asleep[k].is_some() || self.still[k] + dt >= self.params.freeze_time)
            .collect();
        if !matters.contains(&true) {
            return;
        }
        for a in 0..n {
            for b in a + 1..n {
                if !(matters[a] || matters[b]) {
                    continue;
                }
                let t = self.dynamic_colliders[a].iter().any(|&ca| {
                    self.dynamic_colliders[b]
                        .iter()
                        .any(|&cb| self.colliders_touching(ca, cb))
                });
                if t {
                    self.touching.push((a, b));
                }
            }
        }
    }

    /// PHYRE's goal relation on the current state.
    pub fn goal_holds(&self) -> bool {
        if let Some((h1, h2, limit)) = self.goal.two_ball {
            let p1 = self.world.bodies[h1].translation();
            let p2 = self.world.bodies[h2].translation();
            let (dx, dy) = (p1.x - p2.x, p1.y - p2.y);
            return (dx * dx + dy * dy).sqrt() < limit;
        }
        for &c1 in &self.goal.colliders1 {
            for &c2 in &self.goal.colliders2 {
                if self.colliders_touching(c1, c2) {
                    return true;
                }
            }
        }
        false
    }

    /// Box2D's `IsTouching` for one fixture pair: a manifold exists when the
    /// core shapes are closer than the summed polygon radii. Measured with an
    /// exact distance query, independent of rapier's manifold cut-offs.
    fn colliders_touching(&self, c1: ColliderHandle, c2: ColliderHandle) -> bool {
        let (a, b) = (&self.world.colliders[c1], &self.world.colliders[c2]);
        let polys = |c: &Collider| (c.shape().as_ball().is_none()) as u8 as f32;
        let limit = self.params.touch_radius * (polys(a) + polys(b)) + self.params.touching_slack;
        // Cheap rejection with the bounding boxes.
        let (ba, bb) = (a.compute_aabb(), b.compute_aabb());
        if ba.mins.x > bb.maxs.x + limit
            || bb.mins.x > ba.maxs.x + limit
            || ba.mins.y > bb.maxs.y + limit
            || bb.mins.y > ba.maxs.y + limit
        {
            return false;
        }
        match rapier2d::parry::query::distance(a.position(), a.shape(), b.position(), b.shape()) {
            Ok(d) => d.distance <= limit,
            Err(_) => false,
        }
    }

    /// Update the Box2D sleep timers after a step and put still islands to
    /// sleep; true when the whole world is asleep in Box2D's sense (every
    /// dynamic body still for `freeze_time`), or rapier put every dynamic body
    /// to sleep.
    pub fn update_frozen(&mut self) -> bool {
        let dt = 1.0 / FPS as f32;
        let lin2 = self.params.freeze_linear_tolerance * self.params.freeze_linear_tolerance;
        let ang2 = self.params.freeze_angular_tolerance * self.params.freeze_angular_tolerance;
        let mut all = true;
        let mut all_sleeping = true;
        for (k, &h) in self.dynamic.iter().enumerate() {
            if self.asleep[k].is_some() {
                continue;
            }
            let rb = &self.world.bodies[h];
            all_sleeping &= rb.is_sleeping();
            let v = rb.linvel();
            let w = rb.angvel();
            if v.x * v.x + v.y * v.y > lin2 || w * w > ang2 {
                self.still[k] = 0.0;
            } else {
                self.still[k] += dt;
            }
            all &= self.still[k] >= self.params.freeze_time;
        }
        // An island sleeps only when all its members are still long enough.
        let candidate = (0..self.dynamic.len())
            .any(|k| self.asleep[k].is_none() && self.still[k] >= self.params.freeze_time);
        if self.params.island_sleep && !all && candidate {
            self.sleep_still_islands();
        }
        self.update_touching();
        all || all_sleeping
    }

    /// Box2D's `b2Island::Solve` sleep rule on the islands of this step (the
    /// touching graph at its start): an island sleeps once its least-still
    /// member has been still for `freeze_time`.
    fn sleep_still_islands(&mut self) {
        let n = self.dynamic.len();
        // Union-find over the touching pairs.
        let mut parent: Vec<usize> = (0..n).collect();
        fn root(p: &mut [usize], mut i: usize) -> usize {
            while p[i] != i {
                p[i] = p[p[i]];
                i = p[i];
            }
            i
        }
        for &(a, b) in &self.touching {
            let (ra, rb) = (root(&mut parent, a), root(&mut parent, b));
            parent[ra] = rb;
        }
        let mut min_still = vec![f32::INFINITY; n];
        for k in 0..n {
            let r = root(&mut parent, k);
            let s = if self.asleep[k].is_some() {
                f32::INFINITY
            } else {
                self.still[k]
            };
            min_still[r] = min_still[r].min(s);
        }
        for k in 0..n {
            let r = root(&mut parent, k);
            if self.asleep[k].is_none() && min_still[r] >= self.params.freeze_time {
                let rb = &mut self.world.bodies[self.dynamic[k]];
                rb.set_linvel(Vector::ZERO, false);
                rb.set_angvel(0.0, false);
                self.asleep[k] = Some(*rb.position());
            }
        }
    }

    /// Current poses (pixels), angles unwrapped across steps.
    pub fn state(&mut self) -> Result<Vec<BodyState>, SimError> {
        let mut out = Vec::with_capacity(self.handles.len());
        for (i, &h) in self.handles.iter().enumerate() {
            let rb = &self.world.bodies[h];
            let t = rb.translation();
            let a = rb.rotation().angle() as f64;
            let prev = self.angles[i];
            let two_pi = std::f64::consts::TAU;
            let delta = (a - prev).rem_euclid(two_pi);
            let delta = if delta > std::f64::consts::PI {
                delta - two_pi
            } else {
                delta
            };
            let angle = prev + delta;
            self.angles[i] = angle;
            if !(t.x.is_finite() && t.y.is_finite() && angle.is_finite()) {
                return Err(SimError::NonFinite(format!("body {i}")));
            }
            out.push(BodyState {
                x: (t.x * PIXELS_IN_METER) as f64,
                y: (t.y * PIXELS_IN_METER) as f64,
                angle,
            });
        }
        Ok(out)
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

/// [`simulate`] with explicit rapier settings.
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
        if w.update_frozen() && params.early_exit_when_asleep {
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
