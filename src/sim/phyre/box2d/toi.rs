//! Time of impact of two swept convex shapes (`b2TimeOfImpact`), with Box2D's exact order of
//! float operations: conservative advancement along local separating axes.

use super::distance::{distance, DistanceProxy, SimplexCache};
use super::math::*;
use super::shape::{max, MAX_POLYGON_VERTICES};

use super::LINEAR_SLOP;
/// Separating axes tried before giving up (`k_maxIterations`).
const MAX_ITERATIONS: usize = 20;
/// Secant/bisection steps of the 1-D root finder.
const MAX_ROOT_ITERATIONS: usize = 50;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ToiState {
    /// The root finder got stuck; the time is a safe lower bound.
    Failed,
    /// Overlapping at the start: continuous collision gives up (time 0).
    Overlapped,
    /// Touching at the returned time.
    Touching,
    /// Apart throughout `[0, t_max]`.
    Separated,
}

#[derive(Debug, Clone, Copy)]
enum SeparationKind {
    /// Between a vertex of each shape, along a fixed world axis.
    Points,
    /// From an edge of A (its normal in A's frame).
    FaceA,
    /// From an edge of B (its normal in B's frame).
    FaceB,
}

/// The separation along the axis the last GJK simplex gives, as a function of time.
struct SeparationFunction<'a> {
    proxy_a: &'a DistanceProxy,
    proxy_b: &'a DistanceProxy,
    sweep_a: Sweep,
    sweep_b: Sweep,
    kind: SeparationKind,
    /// The edge midpoint, in the face's shape frame (unused for `Points`).
    local_point: Vec2,
    /// Pointing from A to B at `t1`.
    axis: Vec2,
}

impl<'a> SeparationFunction<'a> {
    fn new(
        cache: &SimplexCache,
        proxy_a: &'a DistanceProxy,
        sweep_a: Sweep,
        proxy_b: &'a DistanceProxy,
        sweep_b: Sweep,
        t1: f32,
    ) -> SeparationFunction<'a> {
        let xf_a = sweep_a.transform(t1);
        let xf_b = sweep_b.transform(t1);
        let mut local_point = Vec2::ZERO;
        let mut axis;
        let kind;

        if cache.count == 1 {
            kind = SeparationKind::Points;
            let local_point_a = proxy_a.vertex(cache.index_a[0] as usize);
            let local_point_b = proxy_b.vertex(cache.index_b[0] as usize);
            let point_a = xf_a.apply(local_point_a);
            let point_b = xf_b.apply(local_point_b);
            axis = point_b - point_a;
            axis.normalize();
        } else if cache.index_a[0] == cache.index_a[1] {
            // Two points on B and one on A.
            kind = SeparationKind::FaceB;
            (axis, local_point) = face_axis(
                proxy_b,
                &cache.index_b,
                xf_b,
                proxy_a,
                cache.index_a[0],
                xf_a,
            );
        } else {
            // Two points on A and one or two on B.
            kind = SeparationKind::FaceA;
            (axis, local_point) = face_axis(
                proxy_a,
                &cache.index_a,
                xf_a,
                proxy_b,
                cache.index_b[0],
                xf_b,
            );
        }

        SeparationFunction {
            proxy_a,
            proxy_b,
            sweep_a,
            sweep_b,
            kind,
            local_point,
            axis,
        }
    }

    /// The deepest points along the axis at `t`: `(index_a, index_b, separation)`. The index
    /// on the face's own shape is unused (0).
    fn find_min_separation(&self, t: f32) -> (usize, usize, f32) {
        let xf_a = self.sweep_a.transform(t);
        let xf_b = self.sweep_b.transform(t);

        match self.kind {
            SeparationKind::Points => {
                let axis_a = xf_a.q.apply_t(self.axis);
                let axis_b = xf_b.q.apply_t(-self.axis);

                let index_a = self.proxy_a.support(axis_a);
                let index_b = self.proxy_b.support(axis_b);

                let point_a = xf_a.apply(self.proxy_a.vertex(index_a));
                let point_b = xf_b.apply(self.proxy_b.vertex(index_b));

                (index_a, index_b, dot(point_b - point_a, self.axis))
            }
            SeparationKind::FaceA => {
                let normal = xf_a.q.apply(self.axis);
                let point_a = xf_a.apply(self.local_point);

                let axis_b = xf_b.q.apply_t(-normal);
                let index_b = self.proxy_b.support(axis_b);

                let point_b = xf_b.apply(self.proxy_b.vertex(index_b));

                (0, index_b, dot(point_b - point_a, normal))
            }
            SeparationKind::FaceB => {
                let normal = xf_b.q.apply(self.axis);
                let point_b = xf_b.apply(self.local_point);

                let axis_a = xf_a.q.apply_t(-normal);
                let index_a = self.proxy_a.support(axis_a);

                let point_a = xf_a.apply(self.proxy_a.vertex(index_a));

                (index_a, 0, dot(point_a - point_b, normal))
            }
        }
    }

    /// The separation of the given witness points along the axis at `t`.
    fn evaluate(&self, index_a: usize, index_b: usize, t: f32) -> f32 {
        let xf_a = self.sweep_a.transform(t);
        let xf_b = self.sweep_b.transform(t);

        match self.kind {
            SeparationKind::Points => {
                let point_a = xf_a.apply(self.proxy_a.vertex(index_a));
                let point_b = xf_b.apply(self.proxy_b.vertex(index_b));
                dot(point_b - point_a, self.axis)
            }
            SeparationKind::FaceA => {
                let normal = xf_a.q.apply(self.axis);
                let point_a = xf_a.apply(self.local_point);

                let point_b = xf_b.apply(self.proxy_b.vertex(index_b));
                dot(point_b - point_a, normal)
            }
            SeparationKind::FaceB => {
                let normal = xf_b.q.apply(self.axis);
                let point_b = xf_b.apply(self.local_point);

                let point_a = xf_a.apply(self.proxy_a.vertex(index_a));
                dot(point_a - point_b, normal)
            }
        }
    }
}

/// The separating axis of an edge of `face` (its first two simplex vertices), in the face's
/// frame, turned to point at `other`'s simplex vertex; and the edge's midpoint.
fn face_axis(
    face: &DistanceProxy,
    face_index: &[u8; 3],
    xf_face: Transform,
    other: &DistanceProxy,
    other_index: u8,
    xf_other: Transform,
) -> (Vec2, Vec2) {
    let local_point1 = face.vertex(face_index[0] as usize);
    let local_point2 = face.vertex(face_index[1] as usize);
    let mut axis = cross_vs(local_point2 - local_point1, 1.0);
    axis.normalize();
    let normal = xf_face.q.apply(axis);
    let local_point = 0.5 * (local_point1 + local_point2);
    let point_face = xf_face.apply(local_point);
    let point_other = xf_other.apply(other.vertex(other_index as usize));
    if dot(point_other - point_face, normal) < 0.0 {
        axis = -axis;
    }
    (axis, local_point)
}

/// The time in `[0, t_max]` (a fraction of the sweeps) before which the shapes stay apart by
/// about the target skin distance. Swept separating axes may miss some intermediate,
/// non-tunnelling contacts.
pub fn time_of_impact(
    proxy_a: &DistanceProxy,
    proxy_b: &DistanceProxy,
    sweep_a: Sweep,
    sweep_b: Sweep,
    t_max: f32,
) -> (ToiState, f32) {
    // Large rotations can make the root finder fail.
    let mut sweep_a = sweep_a;
    let mut sweep_b = sweep_b;
    sweep_a.normalize();
    sweep_b.normalize();

    let total_radius = proxy_a.radius + proxy_b.radius;
    let skin = total_radius - 3.0 * LINEAR_SLOP;
    let target = max(LINEAR_SLOP, skin);
    let tolerance = 0.25 * LINEAR_SLOP;

    let mut t1 = 0.0;
    let mut cache = SimplexCache::default();

    // Each pass finds a new separating axis; it ends when an axis repeats (no progress).
    for _ in 0..MAX_ITERATIONS {
        let xf_a = sweep_a.transform(t1);
        let xf_b = sweep_b.transform(t1);

        let output = distance(&mut cache, proxy_a, proxy_b, xf_a, xf_b, false);

        if output.distance <= 0.0 {
            return (ToiState::Overlapped, 0.0);
        }

        if output.distance < target + tolerance {
            return (ToiState::Touching, t1);
        }

        let fcn = SeparationFunction::new(&cache, proxy_a, sweep_a, proxy_b, sweep_b, t1);

        // Resolve the deepest point on the axis, one at a time (bounded by the vertex count).
        let mut t2 = t_max;
        for _ in 0..MAX_POLYGON_VERTICES {
            let (index_a, index_b, mut s2) = fcn.find_min_separation(t2);

            if s2 > target + tolerance {
                return (ToiState::Separated, t_max);
            }

            if s2 > target - tolerance {
                t1 = t2;
                break;
            }

            let mut s1 = fcn.evaluate(index_a, index_b, t1);

            // Initial overlap: the root finder ran out of iterations earlier.
            if s1 < target - tolerance {
                return (ToiState::Failed, t1);
            }

            if s1 <= target + tolerance {
                return (ToiState::Touching, t1);
            }

            // Root of s(t) = target on [a1, a2]: bisection for progress alternating with the
            // secant rule for convergence.
            let mut a1 = t1;
            let mut a2 = t2;
            for root_iter in 0..MAX_ROOT_ITERATIONS {
                let t = if root_iter & 1 == 1 {
                    a1 + (target - s1) * (a2 - a1) / (s2 - s1)
                } else {
                    0.5 * (a1 + a2)
                };

                let s = fcn.evaluate(index_a, index_b, t);

                if (s - target).abs() < tolerance {
                    t2 = t;
                    break;
                }

                // Keep the root bracketed.
                if s > target {
                    a1 = t;
                    s1 = s;
                } else {
                    a2 = t;
                    s2 = s;
                }
            }
        }
    }

    // Out of axes: semi-victory.
    (ToiState::Failed, t1)
}
