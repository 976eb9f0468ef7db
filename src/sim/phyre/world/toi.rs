//! Box2D's continuous collision of dynamic bodies against static ones (`b2World::SolveTOI`).
//!
//! Rapier finds a contact only where the shapes already (nearly) touch at the start of a step,
//! so a ball falling onto a bar sinks into it for a step and bounces one step late, deeper
//! than Box2D lets it. Box2D instead moves every dynamic body that would cross a static
//! shape during the step back to the time of impact, solves the contacts there (restitution
//! from the full approach speed) and integrates the rest of the step. Doing the same after
//! rapier's step puts impacts on pegs, bars and floors at Box2D's step and place.

use rapier2d::parry::query::{
    self, ContactManifold, DefaultQueryDispatcher, PersistentQueryDispatcher,
};
use rapier2d::prelude::*;

use super::box2d::{FRICTION, LINEAR_SLOP, POLYGON_RADIUS, RESTITUTION};
use super::PhyreWorld;

/// `b2_maxSubSteps`: TOI events per body and step.
const MAX_SUB_STEPS: usize = 8;
/// `b2_toiBaumgarte`.
const TOI_BAUMGARTE: f32 = 0.75;
/// `b2_maxLinearCorrection` (m).
const MAX_LINEAR_CORRECTION: f32 = 0.2;
/// `b2_velocityThreshold` (m/s): slower approaches do not bounce.
const VELOCITY_THRESHOLD: f32 = 1.0;
/// Box2D's TOI tolerance: a quarter of the linear slop.
const TOI_TOLERANCE: f32 = 0.25 * LINEAR_SLOP;
/// Box2D's iterations per step in PHYRE (`b2World::Step(dt, 15, 20)`).
const VELOCITY_ITERATIONS: usize = 15;
const POSITION_ITERATIONS: usize = 20;
/// Bisection steps of the time of impact (2^-30 of a step).
const TOI_ITERATIONS: usize = 30;

/// A dynamic body's swept pose: centre of mass and angle, linear in time, as `b2Sweep`.
#[derive(Clone, Copy)]
struct Sweep {
    local_com: Vector,
    c0: Vector,
    a0: f32,
    c1: Vector,
    a1: f32,
    /// Time (fraction of the step) of `c0`, `a0`.
    alpha0: f32,
}

impl Sweep {
    fn pose(&self, alpha: f32) -> Pose {
        let f = if self.alpha0 < 1.0 {
            (alpha - self.alpha0) / (1.0 - self.alpha0)
        } else {
            1.0
        };
        let c = self.c0 + (self.c1 - self.c0) * f;
        let a = self.a0 + (self.a1 - self.a0) * f;
        let rot = Rotation::new(a);
        Pose::from_parts(c - rot * self.local_com, rot)
    }
}

/// Box2D's proxy radius of a shape: circles are all radius, polygons carry the skin.
fn proxy_radius(shape: &dyn Shape) -> f32 {
    shape.as_ball().map_or(POLYGON_RADIUS, |b| b.radius)
}

/// Where a static shape and a dynamic body's shape touch, in a form that follows the body's
/// moves (Box2D's `b2PositionSolverManifold`): the static side and the normal stay put.
#[derive(Clone, Copy)]
struct Touch {
    /// From the static shape towards the body.
    normal: Vector,
    /// On the static shape's core.
    point_a: Vector,
    /// On the body's core, relative to its centre of mass in its unrotated frame; for a ball,
    /// its centre.
    local_b: Vector,
    /// The body's shape is a ball of this radius.
    ball_b: Option<f32>,
    skin_a: f32,
    skin_b: f32,
}

impl Touch {
    /// Point on B's core and separation of the skinned shapes with B's centre of mass at `c`,
    /// angle `a`.
    fn at(&self, c: Vector, a: f32) -> (Vector, f32) {
        let mut pb = c + Rotation::new(a) * self.local_b;
        if let Some(r) = self.ball_b {
            pb -= self.normal * r;
        }
        (
            pb,
            (pb - self.point_a).dot(self.normal) - self.skin_a - self.skin_b,
        )
    }

    /// Box2D's world point: midway between the two skinned surfaces.
    fn world_point(&self, c: Vector, a: f32) -> Vector {
        let (pb, _) = self.at(c, a);
        ((self.point_a + self.normal * self.skin_a) + (pb - self.normal * self.skin_b)) * 0.5
    }
}

/// Box2D's skin around a shape: `b2_polygonRadius` on polygons, none on circles.
fn skin(shape: &dyn Shape) -> f32 {
    if shape.as_ball().is_some() {
        0.0
    } else {
        POLYGON_RADIUS
    }
}

/// Radius of a circle, 0 for a polygon: parry's distances are to the circle's edge, Box2D's
/// to its centre.
fn circle_radius(shape: &dyn Shape) -> f32 {
    shape.as_ball().map_or(0.0, |b| b.radius)
}

/// One contact point of the TOI solve, body B the dynamic one, the normal from A (static) to B.
struct Point {
    touch: Touch,
    /// From B's centre of mass to the point.
    rb: Vector,
    normal_mass: f32,
    tangent_mass: f32,
    bias: f32,
    normal_impulse: f32,
    tangent_impulse: f32,
}

fn cross(a: Vector, b: Vector) -> f32 {
    a.x * b.y - a.y * b.x
}

impl PhyreWorld {
    /// After rapier's step: Box2D's TOI events for every awake dynamic body, from its pose at
    /// the start of the step (`starts`).
    pub(super) fn solve_toi(&mut self) {
        for k in 0..self.starts.len() {
            if let Some(p0) = self.starts[k] {
                self.toi_body(k, p0);
            }
        }
    }

    fn toi_body(&mut self, k: usize, p0: Pose) {
        let h = self.dynamic[k];
        let (local_com, p1, inv_m, inv_i, mut v, mut w) = {
            let rb = &self.world.bodies[h];
            let mp = &rb.mass_properties().local_mprops;
            (
                mp.local_com,
                *rb.position(),
                mp.inv_mass,
                mp.inv_principal_inertia,
                rb.linvel(),
                rb.angvel(),
            )
        };
        let cols = &self.dynamic_colliders[k];
        let mut sweep = Sweep {
            local_com,
            c0: p0 * local_com,
            a0: p0.rotation.angle(),
            c1: p1 * local_com,
            a1: p0.rotation.angle() + wrap(p1.rotation.angle() - p0.rotation.angle()),
            alpha0: 0.0,
        };
        let mut changed = false;
        for _ in 0..MAX_SUB_STEPS {
            let Some(alpha) = self.earliest_impact(cols, &sweep) else {
                break;
            };
            // Advance to the impact, solve the contacts there, integrate the rest of the step.
            let at = sweep.pose(alpha);
            let (mut c, mut a) = (at * local_com, at.rotation.angle());
            let contacts = self.static_contacts(cols, &at, local_com);
            if contacts.is_empty() {
                break;
            }
            // b2ContactSolver::SolveTOIPositionConstraints: push out along the normals until
            // no point is deeper than 1.5 linear slops.
            for _ in 0..POSITION_ITERATIONS {
                let mut min_sep = 0.0f32;
                for touch in &contacts {
                    let (pb, sep) = touch.at(c, a);
                    min_sep = min_sep.min(sep);
                    let cc =
                        (TOI_BAUMGARTE * (sep + LINEAR_SLOP)).clamp(-MAX_LINEAR_CORRECTION, 0.0);
                    let rn = cross(pb - c, touch.normal);
                    let kk = inv_m + inv_i * rn * rn;
                    let imp = if kk > 0.0 { -cc / kk } else { 0.0 };
                    c += touch.normal * (inv_m * imp);
                    a += inv_i * rn * imp;
                }
                if min_sep >= -1.5 * LINEAR_SLOP {
                    break;
                }
            }
            // b2ContactSolver::InitializeVelocityConstraints (no warm start in a TOI step).
            let mut points: Vec<Point> = contacts
                .into_iter()
                .map(|touch| {
                    let rb = touch.world_point(c, a) - c;
                    let rn = cross(rb, touch.normal);
                    let kn = inv_m + inv_i * rn * rn;
                    let t = Vector::new(touch.normal.y, -touch.normal.x);
                    let rt = cross(rb, t);
                    let kt = inv_m + inv_i * rt * rt;
                    let vrel = (v + Vector::new(-w * rb.y, w * rb.x)).dot(touch.normal);
                    Point {
                        touch,
                        rb,
                        normal_mass: if kn > 0.0 { 1.0 / kn } else { 0.0 },
                        tangent_mass: if kt > 0.0 { 1.0 / kt } else { 0.0 },
                        bias: if vrel < -VELOCITY_THRESHOLD {
                            -RESTITUTION * vrel
                        } else {
                            0.0
                        },
                        normal_impulse: 0.0,
                        tangent_impulse: 0.0,
                    }
                })
                .collect();
            // b2ContactSolver::SolveVelocityConstraints, velocity iterations of the step.
            for _ in 0..VELOCITY_ITERATIONS {
                for p in &mut points {
                    let t = Vector::new(p.touch.normal.y, -p.touch.normal.x);
                    let dv = v + Vector::new(-w * p.rb.y, w * p.rb.x);
                    let lambda = -p.tangent_mass * dv.dot(t);
                    let max_f = FRICTION * p.normal_impulse;
                    let new = (p.tangent_impulse + lambda).clamp(-max_f, max_f);
                    let lambda = new - p.tangent_impulse;
                    p.tangent_impulse = new;
                    let imp = t * lambda;
                    v += imp * inv_m;
                    w += inv_i * cross(p.rb, imp);
                }
                for p in &mut points {
                    let dv = v + Vector::new(-w * p.rb.y, w * p.rb.x);
                    let lambda = -p.normal_mass * (dv.dot(p.touch.normal) - p.bias);
                    let new = (p.normal_impulse + lambda).max(0.0);
                    let lambda = new - p.normal_impulse;
                    p.normal_impulse = new;
                    let imp = p.touch.normal * lambda;
                    v += imp * inv_m;
                    w += inv_i * cross(p.rb, imp);
                }
            }
            // Integrate the rest of the step.
            let h_rest = (1.0 - alpha) / super::FPS as f32;
            sweep = Sweep {
                local_com,
                c0: c,
                a0: a,
                c1: c + v * h_rest,
                a1: a + w * h_rest,
                alpha0: alpha,
            };
            changed = true;
        }
        if changed {
            let end = sweep.pose(1.0);
            let rb = &mut self.world.bodies[h];
            rb.set_position(end, false);
            rb.set_linvel(v, false);
            rb.set_angvel(w, false);
        }
    }

    /// The earliest time in `(sweep.alpha0, 1]` at which one of `cols` (moving along `sweep`)
    /// comes within Box2D's TOI target distance of a static shape it was not already
    /// touching.
    fn earliest_impact(&self, cols: &[ColliderHandle], sweep: &Sweep) -> Option<f32> {
        let mut best: Option<f32> = None;
        for &ch in cols {
            let col = &self.world.colliders[ch];
            let local = *col.position_wrt_parent().unwrap_or(&Pose::IDENTITY);
            let shape = col.shape();
            let (p_start, p_end) = (sweep.pose(sweep.alpha0) * local, sweep.pose(1.0) * local);
            let swept = shape
                .compute_aabb(&p_start)
                .merged(&shape.compute_aabb(&p_end))
                .loosened(POLYGON_RADIUS);
            for &(sh, aabb) in &self.statics {
                if !swept.intersects(&aabb) {
                    continue;
                }
                let s = &self.world.colliders[sh];
                let (sp, ss) = (s.position(), s.shape());
                let total = proxy_radius(shape) + proxy_radius(ss);
                let target = LINEAR_SLOP.max(total - 3.0 * LINEAR_SLOP);
                let radii = circle_radius(shape) + circle_radius(ss);
                // Distance between Box2D's core shapes, less the target.
                let sep = |alpha: f32| -> f32 {
                    let p = sweep.pose(alpha) * local;
                    match query::contact(sp, ss, &p, shape, 1.0) {
                        Ok(Some(c)) => c.dist + radii - target,
                        _ => 1.0,
                    }
                };
                // Most shapes near the body end the step clear of it: test the end first.
                if sep(1.0) > 0.0 || sep(sweep.alpha0) <= TOI_TOLERANCE {
                    continue;
                }
                let (mut lo, mut hi) = (sweep.alpha0, 1.0f32);
                for _ in 0..TOI_ITERATIONS {
                    let mid = 0.5 * (lo + hi);
                    if sep(mid) > 0.0 {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                if best.is_none_or(|b| lo < b) {
                    best = Some(lo);
                }
            }
        }
        best
    }

    /// Touching contacts (Box2D manifold points) of the body's `cols` at body pose `pose`
    /// with static shapes.
    fn static_contacts(
        &self,
        cols: &[ColliderHandle],
        pose: &Pose,
        local_com: Vector,
    ) -> Vec<Touch> {
        let mut out = Vec::new();
        let mut manifold = ContactManifold::<(), ()>::new();
        let com = *pose * local_com;
        for &ch in cols {
            let col = &self.world.colliders[ch];
            let local = *col.position_wrt_parent().unwrap_or(&Pose::IDENTITY);
            let p = *pose * local;
            let shape = col.shape();
            let skin_b = skin(shape);
            let ball_b = shape.as_ball().map(|b| b.radius);
            for &(sh, _) in &self.statics {
                let s = &self.world.colliders[sh];
                let (sp, ss) = (s.position(), s.shape());
                let skin_a = skin(ss);
                let skins = skin_a + skin_b;
                manifold.clear();
                let pos12 = sp.inv_mul(&p);
                if DefaultQueryDispatcher
                    .contact_manifold_convex_convex(
                        &pos12,
                        ss,
                        shape,
                        None,
                        None,
                        skins,
                        &mut manifold,
                    )
                    .is_err()
                {
                    continue;
                }
                let normal = sp.rotation * manifold.local_n1;
                for pt in &manifold.points {
                    if pt.dist - skins >= 0.0 {
                        continue;
                    }
                    let on_b = if ball_b.is_some() {
                        p.translation
                    } else {
                        p * pt.local_p2
                    };
                    out.push(Touch {
                        normal,
                        point_a: *sp * pt.local_p1,
                        local_b: pose.rotation.inverse() * (on_b - com),
                        ball_b,
                        skin_a,
                        skin_b,
                    });
                }
            }
        }
        out
    }
}

/// An angle difference in `(-pi, pi]`.
fn wrap(d: f32) -> f32 {
    let two_pi = std::f32::consts::TAU;
    let d = d.rem_euclid(two_pi);
    if d > std::f32::consts::PI {
        d - two_pi
    } else {
        d
    }
}
