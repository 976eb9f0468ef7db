//! GJK closest points between two convex shapes (`b2Distance`), with Box2D's exact order of
//! float operations: Voronoi regions (Christer Ericson) and barycentric coordinates.

use super::math::{self, cross, cross_sv, cross_vs, dot, Transform, Vec2, EPSILON};
use super::shape::MAX_POLYGON_VERTICES;

/// `k_maxIters` of `b2Distance`: support-point calls before giving up.
const MAX_ITERATIONS: usize = 20;

/// A convex shape as GJK sees it: a vertex cloud inflated by `radius`.
#[derive(Debug, Clone, Copy)]
pub struct DistanceProxy {
    vertices: [Vec2; MAX_POLYGON_VERTICES],
    count: usize,
    pub radius: f32,
}

impl DistanceProxy {
    /// A circle is its centre and radius; a polygon its vertices and the polygon skin.
    pub fn new(vertices: &[Vec2], radius: f32) -> DistanceProxy {
        assert!(
            !vertices.is_empty() && vertices.len() <= MAX_POLYGON_VERTICES,
            "a distance proxy has 1 to {MAX_POLYGON_VERTICES} vertices, not {}",
            vertices.len()
        );
        let mut stored = [Vec2::ZERO; MAX_POLYGON_VERTICES];
        stored[..vertices.len()].copy_from_slice(vertices);
        DistanceProxy {
            vertices: stored,
            count: vertices.len(),
            radius,
        }
    }

    /// The index of the vertex furthest along `d` (the first on ties).
    pub fn support(&self, d: Vec2) -> usize {
        let mut best_index = 0;
        let mut best_value = dot(self.vertices[0], d);
        for (i, &v) in self.vertices[..self.count].iter().enumerate().skip(1) {
            let value = dot(v, d);
            if value > best_value {
                best_index = i;
                best_value = value;
            }
        }
        best_index
    }

    pub fn vertex(&self, index: usize) -> Vec2 {
        self.vertices[..self.count][index]
    }
}

/// Warm start for [`distance`]: the last call's simplex. Start from the default (count 0).
#[derive(Debug, Clone, Copy, Default)]
pub struct SimplexCache {
    /// Length (2 vertices) or signed area (3) of the simplex, to spot a stale cache.
    pub metric: f32,
    pub count: usize,
    /// Vertices on shape A.
    pub index_a: [u8; 3],
    /// Vertices on shape B.
    pub index_b: [u8; 3],
}

#[derive(Debug, Clone, Copy, Default)]
pub struct DistanceOutput {
    /// Closest point on shape A.
    pub point_a: Vec2,
    /// Closest point on shape B.
    pub point_b: Vec2,
    pub distance: f32,
    /// Support-point calls made.
    pub iterations: usize,
}

#[derive(Debug, Clone, Copy, Default)]
struct SimplexVertex {
    /// Support point on A, world frame.
    w_a: Vec2,
    /// Support point on B, world frame.
    w_b: Vec2,
    /// `w_b - w_a`: a point of the Minkowski difference.
    w: Vec2,
    /// Barycentric coordinate of the closest point.
    a: f32,
    index_a: usize,
    index_b: usize,
}

impl SimplexVertex {
    fn set_support(
        &mut self,
        proxy_a: &DistanceProxy,
        xf_a: Transform,
        index_a: usize,
        proxy_b: &DistanceProxy,
        xf_b: Transform,
        index_b: usize,
    ) {
        self.index_a = index_a;
        self.index_b = index_b;
        self.w_a = xf_a.apply(proxy_a.vertex(index_a));
        self.w_b = xf_b.apply(proxy_b.vertex(index_b));
        self.w = self.w_b - self.w_a;
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct Simplex {
    v: [SimplexVertex; 3],
    count: usize,
}

impl Simplex {
    fn read_cache(
        cache: &SimplexCache,
        proxy_a: &DistanceProxy,
        xf_a: Transform,
        proxy_b: &DistanceProxy,
        xf_b: Transform,
    ) -> Simplex {
        let mut simplex = Simplex {
            count: cache.count,
            ..Simplex::default()
        };
        for i in 0..simplex.count {
            let v = &mut simplex.v[i];
            v.set_support(
                proxy_a,
                xf_a,
                cache.index_a[i] as usize,
                proxy_b,
                xf_b,
                cache.index_b[i] as usize,
            );
            v.a = 0.0;
        }

        // Flush the cached simplex if its metric changed a lot (the shapes moved too far).
        if simplex.count > 1 {
            let metric1 = cache.metric;
            let metric2 = simplex.metric();
            if metric2 < 0.5 * metric1 || 2.0 * metric1 < metric2 || metric2 < EPSILON {
                simplex.count = 0;
            }
        }

        if simplex.count == 0 {
            let v = &mut simplex.v[0];
            v.set_support(proxy_a, xf_a, 0, proxy_b, xf_b, 0);
            v.a = 1.0;
            simplex.count = 1;
        }
        simplex
    }

    fn write_cache(&self, cache: &mut SimplexCache) {
        cache.metric = self.metric();
        cache.count = self.count;
        for i in 0..self.count {
            cache.index_a[i] = self.v[i].index_a as u8;
            cache.index_b[i] = self.v[i].index_b as u8;
        }
    }

    fn search_direction(&self) -> Vec2 {
        match self.count {
            1 => -self.v[0].w,
            2 => {
                let e12 = self.v[1].w - self.v[0].w;
                let sgn = cross(e12, -self.v[0].w);
                if sgn > 0.0 {
                    // Origin left of e12.
                    cross_sv(1.0, e12)
                } else {
                    // Origin right of e12.
                    cross_vs(e12, 1.0)
                }
            }
            _ => unreachable!("search direction of a {}-simplex", self.count),
        }
    }

    fn witness_points(&self) -> (Vec2, Vec2) {
        let v = &self.v;
        match self.count {
            1 => (v[0].w_a, v[0].w_b),
            2 => (
                v[0].a * v[0].w_a + v[1].a * v[1].w_a,
                v[0].a * v[0].w_b + v[1].a * v[1].w_b,
            ),
            3 => {
                let p = v[0].a * v[0].w_a + v[1].a * v[1].w_a + v[2].a * v[2].w_a;
                (p, p)
            }
            _ => unreachable!("witness points of a {}-simplex", self.count),
        }
    }

    fn metric(&self) -> f32 {
        let v = &self.v;
        match self.count {
            1 => 0.0,
            2 => math::distance(v[0].w, v[1].w),
            3 => cross(v[1].w - v[0].w, v[2].w - v[0].w),
            _ => unreachable!("metric of a {}-simplex", self.count),
        }
    }

    /// Closest point of segment w1-w2 to the origin: `a1 w1 + a2 w2` with `a1 + a2 = 1`,
    /// perpendicular to `e12 = w2 - w1`, so `a1 = dot(w2, e12) / d12`, `a2 = -dot(w1, e12) / d12`.
    fn solve2(&mut self) {
        let w1 = self.v[0].w;
        let w2 = self.v[1].w;
        let e12 = w2 - w1;

        // w1 region: a2 <= 0.
        let d12_2 = -dot(w1, e12);
        if d12_2 <= 0.0 {
            self.v[0].a = 1.0;
            self.count = 1;
            return;
        }

        // w2 region: a1 <= 0.
        let d12_1 = dot(w2, e12);
        if d12_1 <= 0.0 {
            self.v[1].a = 1.0;
            self.count = 1;
            self.v[0] = self.v[1];
            return;
        }

        let inv_d12 = 1.0 / (d12_1 + d12_2);
        self.v[0].a = d12_1 * inv_d12;
        self.v[1].a = d12_2 * inv_d12;
        self.count = 2;
    }

    /// Closest point of triangle w1-w2-w3 to the origin. The origin lies in the Voronoi region
    /// of w1, an edge through w3 (w3 is the newest point) or the interior; the edge tests use
    /// the segment coordinates of `solve2`, the interior the signed sub-areas.
    fn solve3(&mut self) {
        let w1 = self.v[0].w;
        let w2 = self.v[1].w;
        let w3 = self.v[2].w;

        let e12 = w2 - w1;
        let w1e12 = dot(w1, e12);
        let w2e12 = dot(w2, e12);
        let d12_1 = w2e12;
        let d12_2 = -w1e12;

        let e13 = w3 - w1;
        let w1e13 = dot(w1, e13);
        let w3e13 = dot(w3, e13);
        let d13_1 = w3e13;
        let d13_2 = -w1e13;

        let e23 = w3 - w2;
        let w2e23 = dot(w2, e23);
        let w3e23 = dot(w3, e23);
        let d23_1 = w3e23;
        let d23_2 = -w2e23;

        let n123 = cross(e12, e13);

        let d123_1 = n123 * cross(w2, w3);
        let d123_2 = n123 * cross(w3, w1);
        let d123_3 = n123 * cross(w1, w2);

        // w1 region
        if d12_2 <= 0.0 && d13_2 <= 0.0 {
            self.v[0].a = 1.0;
            self.count = 1;
            return;
        }

        // e12
        if d12_1 > 0.0 && d12_2 > 0.0 && d123_3 <= 0.0 {
            let inv_d12 = 1.0 / (d12_1 + d12_2);
            self.v[0].a = d12_1 * inv_d12;
            self.v[1].a = d12_2 * inv_d12;
            self.count = 2;
            return;
        }

        // e13
        if d13_1 > 0.0 && d13_2 > 0.0 && d123_2 <= 0.0 {
            let inv_d13 = 1.0 / (d13_1 + d13_2);
            self.v[0].a = d13_1 * inv_d13;
            self.v[2].a = d13_2 * inv_d13;
            self.count = 2;
            self.v[1] = self.v[2];
            return;
        }

        // w2 region
        if d12_1 <= 0.0 && d23_2 <= 0.0 {
            self.v[1].a = 1.0;
            self.count = 1;
            self.v[0] = self.v[1];
            return;
        }

        // w3 region
        if d13_1 <= 0.0 && d23_1 <= 0.0 {
            self.v[2].a = 1.0;
            self.count = 1;
            self.v[0] = self.v[2];
            return;
        }

        // e23
        if d23_1 > 0.0 && d23_2 > 0.0 && d123_1 <= 0.0 {
            let inv_d23 = 1.0 / (d23_1 + d23_2);
            self.v[1].a = d23_1 * inv_d23;
            self.v[2].a = d23_2 * inv_d23;
            self.count = 2;
            self.v[0] = self.v[2];
            return;
        }

        // Inside the triangle.
        let inv_d123 = 1.0 / (d123_1 + d123_2 + d123_3);
        self.v[0].a = d123_1 * inv_d123;
        self.v[1].a = d123_2 * inv_d123;
        self.v[2].a = d123_3 * inv_d123;
        self.count = 3;
    }
}

/// Closest points of two proxies (`b2Distance`); `cache` warm-starts the call and is updated.
/// With `use_radii` the points move onto the inflated surfaces (or meet midway on overlap).
pub fn distance(
    cache: &mut SimplexCache,
    proxy_a: &DistanceProxy,
    proxy_b: &DistanceProxy,
    xf_a: Transform,
    xf_b: Transform,
    use_radii: bool,
) -> DistanceOutput {
    let mut simplex = Simplex::read_cache(cache, proxy_a, xf_a, proxy_b, xf_b);

    // The last simplex's vertices, to stop on a repeated support point (cycling).
    let mut save_a = [0usize; 3];
    let mut save_b = [0usize; 3];

    let mut iter = 0;
    while iter < MAX_ITERATIONS {
        let save_count = simplex.count;
        for i in 0..save_count {
            save_a[i] = simplex.v[i].index_a;
            save_b[i] = simplex.v[i].index_b;
        }

        match simplex.count {
            1 => {}
            2 => simplex.solve2(),
            3 => simplex.solve3(),
            _ => unreachable!("a {}-simplex", simplex.count),
        }

        // The origin is inside the triangle.
        if simplex.count == 3 {
            break;
        }

        let d = simplex.search_direction();

        // The origin is (numerically) on the segment or point: overlap, or very nearly.
        if d.length_squared() < EPSILON * EPSILON {
            break;
        }

        let vertex = &mut simplex.v[simplex.count];
        vertex.set_support(
            proxy_a,
            xf_a,
            proxy_a.support(xf_a.q.apply_t(-d)),
            proxy_b,
            xf_b,
            proxy_b.support(xf_b.q.apply_t(d)),
        );

        iter += 1;

        // A repeated support point is the main termination criterion.
        let duplicate =
            (0..save_count).any(|i| vertex.index_a == save_a[i] && vertex.index_b == save_b[i]);
        if duplicate {
            break;
        }

        simplex.count += 1;
    }

    let (mut point_a, mut point_b) = simplex.witness_points();
    let mut distance = math::distance(point_a, point_b);
    simplex.write_cache(cache);

    if use_radii {
        let r_a = proxy_a.radius;
        let r_b = proxy_b.radius;
        if distance > r_a + r_b && distance > EPSILON {
            // Still apart: move the points onto the outer surfaces.
            distance -= r_a + r_b;
            let mut normal = point_b - point_a;
            normal.normalize();
            point_a += r_a * normal;
            point_b -= r_b * normal;
        } else {
            // Overlapped once the radii count: meet in the middle.
            let p = 0.5 * (point_a + point_b);
            point_a = p;
            point_b = p;
            distance = 0.0;
        }
    }

    DistanceOutput {
        point_a,
        point_b,
        distance,
        iterations: iter,
    }
}
