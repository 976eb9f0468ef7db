//! Box2D's sequential-impulse contact solver (`b2ContactSolver`): velocity constraints with
//! friction before the normal impulse and a block solver for two-point manifolds, then
//! nonlinear Gauss-Seidel position correction.

use super::collide::{Manifold, ManifoldType, WorldManifold, MAX_MANIFOLD_POINTS};
use super::math::{cross, cross_sv, cross_vs, dot, Mat22, Rot, Transform, Vec2};
use super::shape::{max, min};
use super::LINEAR_SLOP;

/// `b2_baumgarte`.
const BAUMGARTE: f32 = 0.2;
/// `b2_toiBaugarte`.
const TOI_BAUMGARTE: f32 = 0.75;
/// `b2_maxLinearCorrection` (m).
const MAX_LINEAR_CORRECTION: f32 = 0.2;
/// `b2_velocityThreshold` (m/s): slower approaches do not bounce.
const VELOCITY_THRESHOLD: f32 = 1.0;

#[derive(Debug, Clone, Copy, Default)]
pub struct Position {
    pub c: Vec2,
    pub a: f32,
}

#[derive(Debug, Clone, Copy, Default)]
pub struct Velocity {
    pub v: Vec2,
    pub w: f32,
}

/// One touching contact as the solver sees it; `index_*` are island indices.
#[derive(Debug, Clone, Copy)]
pub struct ContactInput {
    pub manifold: Manifold,
    pub friction: f32,
    pub restitution: f32,
    pub index_a: usize,
    pub index_b: usize,
    pub inv_mass_a: f32,
    pub inv_mass_b: f32,
    pub inv_i_a: f32,
    pub inv_i_b: f32,
    pub local_center_a: Vec2,
    pub local_center_b: Vec2,
    pub radius_a: f32,
    pub radius_b: f32,
}

#[derive(Debug, Clone, Copy, Default)]
struct VelocityPoint {
    r_a: Vec2,
    r_b: Vec2,
    normal_impulse: f32,
    tangent_impulse: f32,
    normal_mass: f32,
    tangent_mass: f32,
    velocity_bias: f32,
}

#[derive(Debug, Clone, Copy, Default)]
struct VelocityConstraint {
    points: [VelocityPoint; MAX_MANIFOLD_POINTS],
    normal: Vec2,
    normal_mass: Mat22,
    k: Mat22,
    point_count: usize,
}

pub struct ContactSolver {
    contacts: Vec<ContactInput>,
    velocity: Vec<VelocityConstraint>,
}

fn transform(c: Vec2, a: f32, local_center: Vec2) -> Transform {
    let q = Rot::new(a);
    Transform {
        p: c - q.apply(local_center),
        q,
    }
}

/// Velocity of B's contact point relative to A's.
fn relative_velocity(a: &Velocity, b: &Velocity, p: &VelocityPoint) -> Vec2 {
    b.v + cross_sv(b.w, p.r_b) - a.v - cross_sv(a.w, p.r_a)
}

/// Impulse `p` on B at the contact point, `-p` on A.
fn apply_impulse(
    a: &mut Velocity,
    b: &mut Velocity,
    c: &ContactInput,
    vcp: &VelocityPoint,
    p: Vec2,
) {
    a.v -= c.inv_mass_a * p;
    a.w -= c.inv_i_a * cross(vcp.r_a, p);
    b.v += c.inv_mass_b * p;
    b.w += c.inv_i_b * cross(vcp.r_b, p);
}

fn clamp(a: f32, low: f32, high: f32) -> f32 {
    max(low, min(a, high))
}

impl ContactSolver {
    /// Constraints for `contacts`, their stored impulses scaled by `dt_ratio` when warm
    /// starting (zero otherwise).
    pub fn new(contacts: Vec<ContactInput>, warm_starting: bool, dt_ratio: f32) -> ContactSolver {
        let velocity = contacts
            .iter()
            .map(|c| {
                let mut vc = VelocityConstraint {
                    point_count: c.manifold.point_count,
                    ..Default::default()
                };
                for (vcp, cp) in vc
                    .points
                    .iter_mut()
                    .zip(&c.manifold.points)
                    .take(vc.point_count)
                {
                    if warm_starting {
                        vcp.normal_impulse = dt_ratio * cp.normal_impulse;
                        vcp.tangent_impulse = dt_ratio * cp.tangent_impulse;
                    }
                }
                vc
            })
            .collect();
        ContactSolver { contacts, velocity }
    }

    pub fn initialize_velocity_constraints(
        &mut self,
        positions: &[Position],
        velocities: &[Velocity],
    ) {
        for (vc, c) in self.velocity.iter_mut().zip(&self.contacts) {
            let (m_a, m_b, i_a, i_b) = (c.inv_mass_a, c.inv_mass_b, c.inv_i_a, c.inv_i_b);
            let Position { c: c_a, a: a_a } = positions[c.index_a];
            let Velocity { v: v_a, w: w_a } = velocities[c.index_a];
            let Position { c: c_b, a: a_b } = positions[c.index_b];
            let Velocity { v: v_b, w: w_b } = velocities[c.index_b];
            let xf_a = transform(c_a, a_a, c.local_center_a);
            let xf_b = transform(c_b, a_b, c.local_center_b);
            let wm = WorldManifold::new(&c.manifold, xf_a, c.radius_a, xf_b, c.radius_b);
            vc.normal = wm.normal;
            for j in 0..vc.point_count {
                let vcp = &mut vc.points[j];
                vcp.r_a = wm.points[j] - c_a;
                vcp.r_b = wm.points[j] - c_b;
                let rn_a = cross(vcp.r_a, vc.normal);
                let rn_b = cross(vcp.r_b, vc.normal);
                let k_normal = m_a + m_b + i_a * rn_a * rn_a + i_b * rn_b * rn_b;
                vcp.normal_mass = if k_normal > 0.0 { 1.0 / k_normal } else { 0.0 };
                let tangent = cross_vs(vc.normal, 1.0);
                let rt_a = cross(vcp.r_a, tangent);
                let rt_b = cross(vcp.r_b, tangent);
                let k_tangent = m_a + m_b + i_a * rt_a * rt_a + i_b * rt_b * rt_b;
                vcp.tangent_mass = if k_tangent > 0.0 {
                    1.0 / k_tangent
                } else {
                    0.0
                };
                vcp.velocity_bias = 0.0;
                let v_rel = dot(
                    vc.normal,
                    v_b + cross_sv(w_b, vcp.r_b) - v_a - cross_sv(w_a, vcp.r_a),
                );
                if v_rel < -VELOCITY_THRESHOLD {
                    vcp.velocity_bias = -c.restitution * v_rel;
                }
            }
            if vc.point_count == 2 {
                let (p1, p2) = (vc.points[0], vc.points[1]);
                let rn1_a = cross(p1.r_a, vc.normal);
                let rn1_b = cross(p1.r_b, vc.normal);
                let rn2_a = cross(p2.r_a, vc.normal);
                let rn2_b = cross(p2.r_b, vc.normal);
                let k11 = m_a + m_b + i_a * rn1_a * rn1_a + i_b * rn1_b * rn1_b;
                let k22 = m_a + m_b + i_a * rn2_a * rn2_a + i_b * rn2_b * rn2_b;
                let k12 = m_a + m_b + i_a * rn1_a * rn2_a + i_b * rn1_b * rn2_b;
                // Solve the block only while the system is well conditioned.
                const MAX_CONDITION_NUMBER: f32 = 1000.0;
                if k11 * k11 < MAX_CONDITION_NUMBER * (k11 * k22 - k12 * k12) {
                    vc.k = Mat22 {
                        ex: Vec2::new(k11, k12),
                        ey: Vec2::new(k12, k22),
                    };
                    vc.normal_mass = vc.k.inverse();
                } else {
                    vc.point_count = 1;
                }
            }
        }
    }

    pub fn warm_start(&self, velocities: &mut [Velocity]) {
        for (vc, c) in self.velocity.iter().zip(&self.contacts) {
            let (mut a, mut b) = (velocities[c.index_a], velocities[c.index_b]);
            let tangent = cross_vs(vc.normal, 1.0);
            for vcp in &vc.points[..vc.point_count] {
                let p = vcp.normal_impulse * vc.normal + vcp.tangent_impulse * tangent;
                apply_impulse(&mut a, &mut b, c, vcp, p);
            }
            velocities[c.index_a] = a;
            velocities[c.index_b] = b;
        }
    }

    pub fn solve_velocity_constraints(&mut self, velocities: &mut [Velocity]) {
        for (vc, c) in self.velocity.iter_mut().zip(&self.contacts) {
            let (mut a, mut b) = (velocities[c.index_a], velocities[c.index_b]);
            let normal = vc.normal;
            let tangent = cross_vs(normal, 1.0);
            let n = vc.point_count;
            // Friction first: it is limited by the normal impulse of the last iteration.
            for vcp in &mut vc.points[..n] {
                let vt = dot(relative_velocity(&a, &b, vcp), tangent);
                let mut lambda = vcp.tangent_mass * (-vt);
                let max_friction = c.friction * vcp.normal_impulse;
                let new_impulse = clamp(vcp.tangent_impulse + lambda, -max_friction, max_friction);
                lambda = new_impulse - vcp.tangent_impulse;
                vcp.tangent_impulse = new_impulse;
                apply_impulse(&mut a, &mut b, c, vcp, lambda * tangent);
            }
            if n == 1 {
                let vcp = &mut vc.points[0];
                let vn = dot(relative_velocity(&a, &b, vcp), normal);
                let mut lambda = -vcp.normal_mass * (vn - vcp.velocity_bias);
                let new_impulse = max(vcp.normal_impulse + lambda, 0.0);
                lambda = new_impulse - vcp.normal_impulse;
                vcp.normal_impulse = new_impulse;
                apply_impulse(&mut a, &mut b, c, vcp, lambda * normal);
            } else {
                // The block solver: the LCP of both normal impulses, case by case
                // (both active, only the first, only the second, neither).
                let (cp1, cp2) = (vc.points[0], vc.points[1]);
                let x0 = Vec2::new(cp1.normal_impulse, cp2.normal_impulse);
                let vn1 = dot(relative_velocity(&a, &b, &cp1), normal);
                let vn2 = dot(relative_velocity(&a, &b, &cp2), normal);
                let mut rhs = Vec2::new(vn1 - cp1.velocity_bias, vn2 - cp2.velocity_bias);
                rhs -= vc.k.apply(x0);
                let solved = {
                    let x = -vc.normal_mass.apply(rhs);
                    if x.x >= 0.0 && x.y >= 0.0 {
                        Some(x)
                    } else {
                        let x = Vec2::new(-cp1.normal_mass * rhs.x, 0.0);
                        let vn2 = vc.k.ex.y * x.x + rhs.y;
                        if x.x >= 0.0 && vn2 >= 0.0 {
                            Some(x)
                        } else {
                            let x = Vec2::new(0.0, -cp2.normal_mass * rhs.y);
                            let vn1 = vc.k.ey.x * x.y + rhs.x;
                            if x.y >= 0.0 && vn1 >= 0.0 {
                                Some(x)
                            } else if rhs.x >= 0.0 && rhs.y >= 0.0 {
                                Some(Vec2::ZERO)
                            } else {
                                None
                            }
                        }
                    }
                };
                if let Some(x) = solved {
                    let d = x - x0;
                    let p1 = d.x * normal;
                    let p2 = d.y * normal;
                    a.v -= c.inv_mass_a * (p1 + p2);
                    a.w -= c.inv_i_a * (cross(cp1.r_a, p1) + cross(cp2.r_a, p2));
                    b.v += c.inv_mass_b * (p1 + p2);
                    b.w += c.inv_i_b * (cross(cp1.r_b, p1) + cross(cp2.r_b, p2));
                    vc.points[0].normal_impulse = x.x;
                    vc.points[1].normal_impulse = x.y;
                }
            }
            velocities[c.index_a] = a;
            velocities[c.index_b] = b;
        }
    }

    /// The impulses to keep for warm starting the next step: `(contact, point, normal, tangent)`.
    pub fn impulses(&self) -> impl Iterator<Item = (usize, usize, f32, f32)> + '_ {
        self.velocity.iter().enumerate().flat_map(|(i, vc)| {
            vc.points[..vc.point_count]
                .iter()
                .enumerate()
                .map(move |(j, p)| (i, j, p.normal_impulse, p.tangent_impulse))
        })
    }

    /// One pass of position correction; true once no contact overlaps by more than 3 slops.
    pub fn solve_position_constraints(&self, positions: &mut [Position]) -> bool {
        self.solve_positions(positions, BAUMGARTE, None) >= -3.0 * LINEAR_SLOP
    }

    /// Position correction of a time-of-impact island: only the two bodies of the impact
    /// move.
    pub fn solve_toi_position_constraints(
        &self,
        positions: &mut [Position],
        toi_a: usize,
        toi_b: usize,
    ) -> bool {
        self.solve_positions(positions, TOI_BAUMGARTE, Some((toi_a, toi_b))) >= -1.5 * LINEAR_SLOP
    }

    fn solve_positions(
        &self,
        positions: &mut [Position],
        baumgarte: f32,
        toi: Option<(usize, usize)>,
    ) -> f32 {
        let mut min_separation = 0.0f32;
        for c in &self.contacts {
            let moves = |i: usize| toi.is_none_or(|(a, b)| i == a || i == b);
            let (m_a, i_a) = if moves(c.index_a) {
                (c.inv_mass_a, c.inv_i_a)
            } else {
                (0.0, 0.0)
            };
            let (m_b, i_b) = if moves(c.index_b) {
                (c.inv_mass_b, c.inv_i_b)
            } else {
                (0.0, 0.0)
            };
            let Position {
                c: mut c_a,
                a: mut a_a,
            } = positions[c.index_a];
            let Position {
                c: mut c_b,
                a: mut a_b,
            } = positions[c.index_b];
            for j in 0..c.manifold.point_count {
                let xf_a = transform(c_a, a_a, c.local_center_a);
                let xf_b = transform(c_b, a_b, c.local_center_b);
                let (normal, point, separation) = position_manifold(c, xf_a, xf_b, j);
                let r_a = point - c_a;
                let r_b = point - c_b;
                min_separation = min(min_separation, separation);
                // Prevent large corrections and allow slop.
                let cc = clamp(
                    baumgarte * (separation + LINEAR_SLOP),
                    -MAX_LINEAR_CORRECTION,
                    0.0,
                );
                let rn_a = cross(r_a, normal);
                let rn_b = cross(r_b, normal);
                let k = m_a + m_b + i_a * rn_a * rn_a + i_b * rn_b * rn_b;
                let impulse = if k > 0.0 { -cc / k } else { 0.0 };
                let p = impulse * normal;
                c_a -= m_a * p;
                a_a -= i_a * cross(r_a, p);
                c_b += m_b * p;
                a_b += i_b * cross(r_b, p);
            }
            positions[c.index_a] = Position { c: c_a, a: a_a };
            positions[c.index_b] = Position { c: c_b, a: a_b };
        }
        min_separation
    }
}

/// `b2PositionSolverManifold`: normal, point and separation of manifold point `index` at the
/// current poses.
fn position_manifold(
    c: &ContactInput,
    xf_a: Transform,
    xf_b: Transform,
    index: usize,
) -> (Vec2, Vec2, f32) {
    let m = &c.manifold;
    match m.kind {
        ManifoldType::Circles => {
            let point_a = xf_a.apply(m.local_point);
            let point_b = xf_b.apply(m.points[0].local_point);
            let mut normal = point_b - point_a;
            normal.normalize();
            let point = 0.5 * (point_a + point_b);
            (
                normal,
                point,
                dot(point_b - point_a, normal) - c.radius_a - c.radius_b,
            )
        }
        ManifoldType::FaceA => {
            let normal = xf_a.q.apply(m.local_normal);
            let plane_point = xf_a.apply(m.local_point);
            let clip_point = xf_b.apply(m.points[index].local_point);
            let separation = dot(clip_point - plane_point, normal) - c.radius_a - c.radius_b;
            (normal, clip_point, separation)
        }
        ManifoldType::FaceB => {
            let normal = xf_b.q.apply(m.local_normal);
            let plane_point = xf_b.apply(m.local_point);
            let clip_point = xf_a.apply(m.points[index].local_point);
            let separation = dot(clip_point - plane_point, normal) - c.radius_a - c.radius_b;
            (-normal, clip_point, separation)
        }
    }
}
