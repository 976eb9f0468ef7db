//! Contact manifolds between circles and polygons (`b2Collide*`, `b2WorldManifold`).

use super::math::{cross_vs, distance_squared, dot, Transform, Vec2, EPSILON};
use super::shape::{Polygon, POLYGON_RADIUS};
use super::LINEAR_SLOP;

/// `b2_maxManifoldPoints`.
pub const MAX_MANIFOLD_POINTS: usize = 2;

/// The features that meet at a contact point (`b2ContactFeature`): matched from step to step
/// to carry the impulses over.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ContactId {
    pub index_a: u8,
    pub index_b: u8,
    pub type_a: u8,
    pub type_b: u8,
}

const VERTEX: u8 = 0;
const FACE: u8 = 1;

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ManifoldPoint {
    pub local_point: Vec2,
    pub normal_impulse: f32,
    pub tangent_impulse: f32,
    pub id: ContactId,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum ManifoldType {
    #[default]
    Circles,
    FaceA,
    FaceB,
}

#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Manifold {
    pub points: [ManifoldPoint; MAX_MANIFOLD_POINTS],
    pub local_normal: Vec2,
    pub local_point: Vec2,
    pub kind: ManifoldType,
    pub point_count: usize,
}

pub fn collide_circles(
    p_a_local: Vec2,
    radius_a: f32,
    xf_a: Transform,
    p_b_local: Vec2,
    radius_b: f32,
    xf_b: Transform,
) -> Manifold {
    let mut m = Manifold::default();
    let p_a = xf_a.apply(p_a_local);
    let p_b = xf_b.apply(p_b_local);
    let d = p_b - p_a;
    let dist_sqr = dot(d, d);
    let radius = radius_a + radius_b;
    if dist_sqr > radius * radius {
        return m;
    }
    m.kind = ManifoldType::Circles;
    m.local_point = p_a_local;
    m.point_count = 1;
    m.points[0].local_point = p_b_local;
    m
}

pub fn collide_polygon_and_circle(
    poly: &Polygon,
    xf_a: Transform,
    p_local: Vec2,
    circle_radius: f32,
    xf_b: Transform,
) -> Manifold {
    let mut m = Manifold::default();
    let c = xf_b.apply(p_local);
    let c_local = xf_a.apply_t(c);
    let mut normal_index = 0;
    let mut separation = -f32::MAX;
    let radius = POLYGON_RADIUS + circle_radius;
    let vertices = poly.vertices();
    let normals = &poly.normals;
    for (i, &v) in vertices.iter().enumerate() {
        let s = dot(normals[i], c_local - v);
        if s > radius {
            return m;
        }
        if s > separation {
            separation = s;
            normal_index = i;
        }
    }
    let i1 = normal_index;
    let i2 = if i1 + 1 < vertices.len() { i1 + 1 } else { 0 };
    let (v1, v2) = (vertices[i1], vertices[i2]);
    m.kind = ManifoldType::FaceA;
    m.points[0].local_point = p_local;
    if separation < EPSILON {
        m.point_count = 1;
        m.local_normal = normals[normal_index];
        m.local_point = 0.5 * (v1 + v2);
        return m;
    }
    let u1 = dot(c_local - v1, v2 - v1);
    let u2 = dot(c_local - v2, v1 - v2);
    if u1 <= 0.0 {
        if distance_squared(c_local, v1) > radius * radius {
            return m;
        }
        m.point_count = 1;
        m.local_normal = c_local - v1;
        m.local_normal.normalize();
        m.local_point = v1;
    } else if u2 <= 0.0 {
        if distance_squared(c_local, v2) > radius * radius {
            return m;
        }
        m.point_count = 1;
        m.local_normal = c_local - v2;
        m.local_normal.normalize();
        m.local_point = v2;
    } else {
        let face_center = 0.5 * (v1 + v2);
        let s = dot(c_local - face_center, normals[i1]);
        if s > radius {
            return m;
        }
        m.point_count = 1;
        m.local_normal = normals[i1];
        m.local_point = face_center;
    }
    m
}

/// The largest separation of `poly2` from the edge normals of `poly1`, and that edge.
fn find_max_separation(
    poly1: &Polygon,
    xf1: Transform,
    poly2: &Polygon,
    xf2: Transform,
) -> (usize, f32) {
    let xf = xf2.mul_t(xf1);
    let mut best_index = 0;
    let mut max_separation = -f32::MAX;
    for i in 0..poly1.count {
        let n = xf.q.apply(poly1.normals[i]);
        let v1 = xf.apply(poly1.vertices[i]);
        let mut si = f32::MAX;
        for &v2 in poly2.vertices() {
            let sij = dot(n, v2 - v1);
            if sij < si {
                si = sij;
            }
        }
        if si > max_separation {
            max_separation = si;
            best_index = i;
        }
    }
    (best_index, max_separation)
}

#[derive(Debug, Clone, Copy, Default)]
struct ClipVertex {
    v: Vec2,
    id: ContactId,
}

fn find_incident_edge(
    poly1: &Polygon,
    xf1: Transform,
    edge1: usize,
    poly2: &Polygon,
    xf2: Transform,
) -> [ClipVertex; 2] {
    let normal1 = xf2.q.apply_t(xf1.q.apply(poly1.normals[edge1]));
    let mut index = 0;
    let mut min_dot = f32::MAX;
    for i in 0..poly2.count {
        let d = dot(normal1, poly2.normals[i]);
        if d < min_dot {
            min_dot = d;
            index = i;
        }
    }
    let i1 = index;
    let i2 = if i1 + 1 < poly2.count { i1 + 1 } else { 0 };
    let at = |i: usize| ClipVertex {
        v: xf2.apply(poly2.vertices[i]),
        id: ContactId {
            index_a: edge1 as u8,
            index_b: i as u8,
            type_a: FACE,
            type_b: VERTEX,
        },
    };
    [at(i1), at(i2)]
}

/// Sutherland-Hodgman clipping of a segment against the half-plane `normal . x <= offset`.
fn clip_segment_to_line(
    v_in: [ClipVertex; 2],
    normal: Vec2,
    offset: f32,
    vertex_index_a: usize,
) -> ([ClipVertex; 2], usize) {
    let mut v_out = [ClipVertex::default(); 2];
    let mut count = 0;
    let distance0 = dot(normal, v_in[0].v) - offset;
    let distance1 = dot(normal, v_in[1].v) - offset;
    if distance0 <= 0.0 {
        v_out[count] = v_in[0];
        count += 1;
    }
    if distance1 <= 0.0 {
        v_out[count] = v_in[1];
        count += 1;
    }
    if distance0 * distance1 < 0.0 {
        let interp = distance0 / (distance0 - distance1);
        v_out[count].v = v_in[0].v + interp * (v_in[1].v - v_in[0].v);
        v_out[count].id = ContactId {
            index_a: vertex_index_a as u8,
            index_b: v_in[0].id.index_b,
            type_a: VERTEX,
            type_b: FACE,
        };
        count += 1;
    }
    (v_out, count)
}

pub fn collide_polygons(
    poly_a: &Polygon,
    xf_a: Transform,
    poly_b: &Polygon,
    xf_b: Transform,
) -> Manifold {
    let mut m = Manifold::default();
    let total_radius = 2.0 * POLYGON_RADIUS;
    let (edge_a, separation_a) = find_max_separation(poly_a, xf_a, poly_b, xf_b);
    if separation_a > total_radius {
        return m;
    }
    let (edge_b, separation_b) = find_max_separation(poly_b, xf_b, poly_a, xf_a);
    if separation_b > total_radius {
        return m;
    }
    const TOL: f32 = 0.1 * LINEAR_SLOP;
    let (poly1, poly2, xf1, xf2, edge1, flip) = if separation_b > separation_a + TOL {
        m.kind = ManifoldType::FaceB;
        (poly_b, poly_a, xf_b, xf_a, edge_b, true)
    } else {
        m.kind = ManifoldType::FaceA;
        (poly_a, poly_b, xf_a, xf_b, edge_a, false)
    };
    let incident_edge = find_incident_edge(poly1, xf1, edge1, poly2, xf2);
    let iv1 = edge1;
    let iv2 = if edge1 + 1 < poly1.count {
        edge1 + 1
    } else {
        0
    };
    let mut v11 = poly1.vertices[iv1];
    let mut v12 = poly1.vertices[iv2];
    let mut local_tangent = v12 - v11;
    local_tangent.normalize();
    let local_normal = cross_vs(local_tangent, 1.0);
    let plane_point = 0.5 * (v11 + v12);
    let tangent = xf1.q.apply(local_tangent);
    let normal = cross_vs(tangent, 1.0);
    v11 = xf1.apply(v11);
    v12 = xf1.apply(v12);
    let front_offset = dot(normal, v11);
    let side_offset1 = -dot(tangent, v11) + total_radius;
    let side_offset2 = dot(tangent, v12) + total_radius;
    let (clip1, np) = clip_segment_to_line(incident_edge, -tangent, side_offset1, iv1);
    if np < 2 {
        return m;
    }
    let (clip2, np) = clip_segment_to_line(clip1, tangent, side_offset2, iv2);
    if np < 2 {
        return m;
    }
    m.local_normal = local_normal;
    m.local_point = plane_point;
    let mut point_count = 0;
    for cv in clip2 {
        let separation = dot(normal, cv.v) - front_offset;
        if separation <= total_radius {
            let cp = &mut m.points[point_count];
            cp.local_point = xf2.apply_t(cv.v);
            cp.id = if flip {
                ContactId {
                    index_a: cv.id.index_b,
                    index_b: cv.id.index_a,
                    type_a: cv.id.type_b,
                    type_b: cv.id.type_a,
                }
            } else {
                cv.id
            };
            point_count += 1;
        }
    }
    m.point_count = point_count;
    m
}

/// World-frame normal (from A to B), points and separations of a manifold.
#[derive(Debug, Clone, Copy, Default)]
pub struct WorldManifold {
    pub normal: Vec2,
    pub points: [Vec2; MAX_MANIFOLD_POINTS],
    pub separations: [f32; MAX_MANIFOLD_POINTS],
}

impl WorldManifold {
    pub fn new(
        manifold: &Manifold,
        xf_a: Transform,
        radius_a: f32,
        xf_b: Transform,
        radius_b: f32,
    ) -> WorldManifold {
        let mut w = WorldManifold::default();
        if manifold.point_count == 0 {
            return w;
        }
        match manifold.kind {
            ManifoldType::Circles => {
                w.normal = Vec2::new(1.0, 0.0);
                let point_a = xf_a.apply(manifold.local_point);
                let point_b = xf_b.apply(manifold.points[0].local_point);
                if distance_squared(point_a, point_b) > EPSILON * EPSILON {
                    w.normal = point_b - point_a;
                    w.normal.normalize();
                }
                let c_a = point_a + radius_a * w.normal;
                let c_b = point_b - radius_b * w.normal;
                w.points[0] = 0.5 * (c_a + c_b);
                w.separations[0] = dot(c_b - c_a, w.normal);
            }
            ManifoldType::FaceA => {
                w.normal = xf_a.q.apply(manifold.local_normal);
                w.face_points(manifold, xf_a, radius_a, xf_b, radius_b);
            }
            ManifoldType::FaceB => {
                w.normal = xf_b.q.apply(manifold.local_normal);
                w.face_points(manifold, xf_b, radius_b, xf_a, radius_a);
                w.normal = -w.normal;
            }
        }
        w
    }

    /// The points of a face manifold, halfway between the reference face (pushed out by its
    /// radius) and the incident shape's surface; separations along the face normal.
    fn face_points(
        &mut self,
        manifold: &Manifold,
        xf_ref: Transform,
        radius_ref: f32,
        xf_inc: Transform,
        radius_inc: f32,
    ) {
        let plane_point = xf_ref.apply(manifold.local_point);
        for i in 0..manifold.point_count {
            let clip_point = xf_inc.apply(manifold.points[i].local_point);
            let c_ref = clip_point
                + (radius_ref - dot(clip_point - plane_point, self.normal)) * self.normal;
            let c_inc = clip_point - radius_inc * self.normal;
            self.points[i] = 0.5 * (c_ref + c_inc);
            self.separations[i] = dot(c_inc - c_ref, self.normal);
        }
    }
}
