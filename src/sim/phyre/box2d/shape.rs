//! Circles and convex polygons as Box2D builds them (`b2CircleShape`, `b2PolygonShape`).

use super::math::{cross, cross_vs, distance_squared, dot, Transform, Vec2};
use super::LINEAR_SLOP;

/// `b2_maxPolygonVertices`.
pub const MAX_POLYGON_VERTICES: usize = 8;
/// `b2_polygonRadius`: the skin around every polygon.
pub const POLYGON_RADIUS: f32 = 2.0 * LINEAR_SLOP;

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Aabb {
    pub lower: Vec2,
    pub upper: Vec2,
}

impl Aabb {
    pub fn contains(&self, b: &Aabb) -> bool {
        self.lower.x <= b.lower.x
            && self.lower.y <= b.lower.y
            && b.upper.x <= self.upper.x
            && b.upper.y <= self.upper.y
    }

    pub fn overlaps(&self, b: &Aabb) -> bool {
        !(b.lower.x - self.upper.x > 0.0
            || b.lower.y - self.upper.y > 0.0
            || self.lower.x - b.upper.x > 0.0
            || self.lower.y - b.upper.y > 0.0)
    }

    pub fn combine(a: &Aabb, b: &Aabb) -> Aabb {
        Aabb {
            lower: Vec2::new(min(a.lower.x, b.lower.x), min(a.lower.y, b.lower.y)),
            upper: Vec2::new(max(a.upper.x, b.upper.x), max(a.upper.y, b.upper.y)),
        }
    }
}

/// `b2Min` (no NaN or signed-zero subtleties of `f32::min`).
pub fn min(a: f32, b: f32) -> f32 {
    if a < b {
        a
    } else {
        b
    }
}

/// `b2Max`.
pub fn max(a: f32, b: f32) -> f32 {
    if a > b {
        a
    } else {
        b
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Polygon {
    pub vertices: [Vec2; MAX_POLYGON_VERTICES],
    pub normals: [Vec2; MAX_POLYGON_VERTICES],
    pub count: usize,
}

impl Polygon {
    /// `b2PolygonShape::Set`: weld near-duplicate points, take the convex hull (gift wrapping
    /// from the rightmost point), compute the edge normals. `None` for a degenerate hull.
    pub fn new(points: &[Vec2]) -> Option<Polygon> {
        if points.len() < 3 || points.len() > MAX_POLYGON_VERTICES {
            return None;
        }
        let mut ps = [Vec2::ZERO; MAX_POLYGON_VERTICES];
        let mut n = 0;
        for &v in points {
            // Box2D 2.3's weld test compares the squared distance with half a slop.
            if ps[..n]
                .iter()
                .all(|&p| distance_squared(v, p) >= 0.5 * LINEAR_SLOP)
            {
                ps[n] = v;
                n += 1;
            }
        }
        if n < 3 {
            return None;
        }
        let mut i0 = 0;
        let mut x0 = ps[0].x;
        for (i, p) in ps.iter().enumerate().take(n).skip(1) {
            if p.x > x0 || (p.x == x0 && p.y < ps[i0].y) {
                i0 = i;
                x0 = p.x;
            }
        }
        let mut hull = [0usize; MAX_POLYGON_VERTICES];
        let mut m = 0;
        let mut ih = i0;
        loop {
            if m == MAX_POLYGON_VERTICES {
                return None;
            }
            hull[m] = ih;
            let mut ie = 0;
            for j in 1..n {
                if ie == ih {
                    ie = j;
                    continue;
                }
                let r = ps[ie] - ps[hull[m]];
                let v = ps[j] - ps[hull[m]];
                let c = cross(r, v);
                if c < 0.0 {
                    ie = j;
                }
                if c == 0.0 && v.length_squared() > r.length_squared() {
                    ie = j;
                }
            }
            m += 1;
            ih = ie;
            if ie == i0 {
                break;
            }
        }
        if m < 3 {
            return None;
        }
        let mut poly = Polygon {
            vertices: [Vec2::ZERO; MAX_POLYGON_VERTICES],
            normals: [Vec2::ZERO; MAX_POLYGON_VERTICES],
            count: m,
        };
        for i in 0..m {
            poly.vertices[i] = ps[hull[i]];
        }
        for i in 0..m {
            let edge = poly.vertices[if i + 1 < m { i + 1 } else { 0 }] - poly.vertices[i];
            if edge.length_squared() <= f32::EPSILON * f32::EPSILON {
                return None;
            }
            poly.normals[i] = cross_vs(edge, 1.0);
            poly.normals[i].normalize();
        }
        Some(poly)
    }

    pub fn vertices(&self) -> &[Vec2] {
        &self.vertices[..self.count]
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Shape {
    Circle { p: Vec2, radius: f32 },
    Polygon(Polygon),
}

/// Mass, centre of mass and rotational inertia about the body origin (`b2MassData`).
#[derive(Debug, Clone, Copy, Default)]
pub struct MassData {
    pub mass: f32,
    pub center: Vec2,
    pub i: f32,
}

impl Shape {
    pub fn radius(&self) -> f32 {
        match self {
            Shape::Circle { radius, .. } => *radius,
            Shape::Polygon(_) => POLYGON_RADIUS,
        }
    }

    pub fn aabb(&self, xf: Transform) -> Aabb {
        match self {
            Shape::Circle { p, radius } => {
                let c = xf.p + xf.q.apply(*p);
                Aabb {
                    lower: Vec2::new(c.x - radius, c.y - radius),
                    upper: Vec2::new(c.x + radius, c.y + radius),
                }
            }
            Shape::Polygon(poly) => {
                let mut lower = xf.apply(poly.vertices[0]);
                let mut upper = lower;
                for &v in &poly.vertices()[1..] {
                    let v = xf.apply(v);
                    lower = Vec2::new(min(lower.x, v.x), min(lower.y, v.y));
                    upper = Vec2::new(max(upper.x, v.x), max(upper.y, v.y));
                }
                let r = Vec2::new(POLYGON_RADIUS, POLYGON_RADIUS);
                Aabb {
                    lower: lower - r,
                    upper: upper + r,
                }
            }
        }
    }

    pub fn mass(&self, density: f32) -> MassData {
        match self {
            Shape::Circle { p, radius } => {
                let mass = density * std::f32::consts::PI * radius * radius;
                MassData {
                    mass,
                    center: *p,
                    i: mass * (0.5 * radius * radius + dot(*p, *p)),
                }
            }
            Shape::Polygon(poly) => polygon_mass(poly, density),
        }
    }
}

/// `b2PolygonShape::ComputeMass` of Box2D 2.3: triangles fanned from the vertices' mean.
fn polygon_mass(poly: &Polygon, density: f32) -> MassData {
    let vs = poly.vertices();
    let mut s = Vec2::ZERO;
    for &v in vs {
        s += v;
    }
    s *= 1.0 / vs.len() as f32;
    const INV3: f32 = 1.0 / 3.0;
    let mut center = Vec2::ZERO;
    let mut area = 0.0f32;
    let mut inertia = 0.0f32;
    for i in 0..vs.len() {
        let e1 = vs[i] - s;
        let e2 = (if i + 1 < vs.len() { vs[i + 1] } else { vs[0] }) - s;
        let d = cross(e1, e2);
        let triangle_area = 0.5 * d;
        area += triangle_area;
        center += triangle_area * INV3 * (e1 + e2);
        let intx2 = e1.x * e1.x + e2.x * e1.x + e2.x * e2.x;
        let inty2 = e1.y * e1.y + e2.y * e1.y + e2.y * e2.y;
        inertia += (0.25 * INV3 * d) * (intx2 + inty2);
    }
    let mass = density * area;
    center *= 1.0 / area;
    let c = center + s;
    MassData {
        mass,
        center: c,
        i: density * inertia + mass * (dot(c, c) - dot(center, center)),
    }
}
