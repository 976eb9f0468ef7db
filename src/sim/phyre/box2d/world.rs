//! Box2D 2.3's world (`b2World`, `b2Island`, `b2ContactManager`, `b2BroadPhase`): bodies and
//! fixtures, contacts found from fattened bounding boxes, islands solved and put to sleep, and
//! continuous collision of dynamic bodies against static ones.
//!
//! Box2D's linked lists put the newest element first; here they are vectors read from the
//! back. The order matters: it is the order in which the solver visits bodies and contacts,
//! and a ball resting between two bars drifts to one side or the other by it.

use super::collide::{collide_circles, collide_polygon_and_circle, collide_polygons, Manifold};
use super::distance::DistanceProxy;
use super::math::{Rot, Sweep, Transform, Vec2, EPSILON};
use super::shape::{max, min, Aabb, Shape, POLYGON_RADIUS};
use super::solver::{ContactInput, ContactSolver, Position, Velocity};
use super::toi::{time_of_impact, ToiState};

/// `b2_aabbExtension` (m): the margin of a proxy's fattened box.
const AABB_EXTENSION: f32 = 0.1;
/// `b2_aabbMultiplier` of Box2D 2.3: how far ahead a moving proxy's box reaches.
const AABB_MULTIPLIER: f32 = 2.0;
/// `b2_maxTranslation` (m per step).
const MAX_TRANSLATION: f32 = 2.0;
/// `b2_maxRotation` (rad per step).
const MAX_ROTATION: f32 = 0.5 * std::f32::consts::PI;
/// `b2_maxSubSteps`: time-of-impact events per contact and step.
const MAX_SUB_STEPS: u32 = 8;
/// `b2_linearSleepTolerance` (m/s).
const LINEAR_SLEEP_TOLERANCE: f32 = 0.01;
/// `b2_angularSleepTolerance` (rad/s).
const ANGULAR_SLEEP_TOLERANCE: f32 = 2.0 / 180.0 * std::f32::consts::PI;
/// `b2_timeToSleep` (s).
const TIME_TO_SLEEP: f32 = 0.5;

#[derive(Debug, Clone, Copy)]
pub struct BodyDef {
    pub dynamic: bool,
    pub position: Vec2,
    pub angle: f32,
    pub linear_damping: f32,
    pub angular_damping: f32,
}

#[derive(Debug, Clone)]
struct Body {
    dynamic: bool,
    xf: Transform,
    sweep: Sweep,
    v: Vec2,
    w: f32,
    inv_mass: f32,
    inv_i: f32,
    linear_damping: f32,
    angular_damping: f32,
    awake: bool,
    sleep_time: f32,
    island: bool,
    island_index: usize,
    /// Newest last.
    fixtures: Vec<usize>,
    /// Newest last.
    edges: Vec<Edge>,
}

#[derive(Debug, Clone, Copy)]
struct Edge {
    contact: usize,
    other: usize,
}

#[derive(Debug, Clone)]
struct Fixture {
    body: usize,
    shape: Shape,
    density: f32,
    friction: f32,
    restitution: f32,
    /// The broad phase's fattened box (`b2TreeNode::aabb`).
    fat: Aabb,
}

#[derive(Debug, Clone)]
struct Contact {
    fixture_a: usize,
    fixture_b: usize,
    manifold: Manifold,
    friction: f32,
    restitution: f32,
    touching: bool,
    enabled: bool,
    island: bool,
    toi_valid: bool,
    toi_count: u32,
    toi: f32,
}

#[derive(Debug, Clone, Copy)]
struct Step {
    dt: f32,
    velocity_iterations: usize,
    position_iterations: usize,
    dt_ratio: f32,
    warm_starting: bool,
}

/// A Box2D world with sleeping and continuous collision on, as PHYRE runs it.
#[derive(Debug, Clone)]
pub struct World {
    gravity: Vec2,
    bodies: Vec<Body>,
    fixtures: Vec<Fixture>,
    /// A slab: destroyed contacts leave `None`.
    contacts: Vec<Option<Contact>>,
    free: Vec<usize>,
    /// The world's contact list, newest last.
    contact_list: Vec<usize>,
    /// Proxies (fixture indices) whose box moved since the last pair search.
    moved: Vec<usize>,
    new_fixture: bool,
    step_complete: bool,
    inv_dt0: f32,
}

impl World {
    pub fn new(gravity: Vec2) -> World {
        World {
            gravity,
            bodies: Vec::new(),
            fixtures: Vec::new(),
            contacts: Vec::new(),
            free: Vec::new(),
            contact_list: Vec::new(),
            moved: Vec::new(),
            new_fixture: false,
            step_complete: true,
            inv_dt0: 0.0,
        }
    }

    pub fn create_body(&mut self, def: &BodyDef) -> usize {
        let q = Rot::new(def.angle);
        self.bodies.push(Body {
            dynamic: def.dynamic,
            xf: Transform { p: def.position, q },
            sweep: Sweep {
                local_center: Vec2::ZERO,
                c0: def.position,
                c: def.position,
                a0: def.angle,
                a: def.angle,
                alpha0: 0.0,
            },
            v: Vec2::ZERO,
            w: 0.0,
            inv_mass: if def.dynamic { 1.0 } else { 0.0 },
            inv_i: 0.0,
            linear_damping: def.linear_damping,
            angular_damping: def.angular_damping,
            awake: true,
            sleep_time: 0.0,
            island: false,
            island_index: 0,
            fixtures: Vec::new(),
            edges: Vec::new(),
        });
        self.bodies.len() - 1
    }

    pub fn create_fixture(
        &mut self,
        body: usize,
        shape: Shape,
        density: f32,
        friction: f32,
        restitution: f32,
    ) {
        let aabb = shape.aabb(self.bodies[body].xf);
        let r = Vec2::new(AABB_EXTENSION, AABB_EXTENSION);
        self.fixtures.push(Fixture {
            body,
            shape,
            density,
            friction,
            restitution,
            fat: Aabb {
                lower: aabb.lower - r,
                upper: aabb.upper + r,
            },
        });
        let f = self.fixtures.len() - 1;
        self.moved.push(f);
        self.bodies[body].fixtures.push(f);
        if density > 0.0 {
            self.reset_mass_data(body);
        }
        self.new_fixture = true;
    }

    /// `b2Body::ResetMassData` of a dynamic body: mass, centre and inertia from its fixtures.
    fn reset_mass_data(&mut self, body: usize) {
        let mut mass = 0.0f32;
        let mut inertia = 0.0f32;
        let mut local_center = Vec2::ZERO;
        for &f in self.bodies[body].fixtures.iter().rev() {
            let fx = &self.fixtures[f];
            if fx.density == 0.0 {
                continue;
            }
            let md = fx.shape.mass(fx.density);
            mass += md.mass;
            local_center += md.mass * md.center;
            inertia += md.i;
        }
        let b = &mut self.bodies[body];
        if mass > 0.0 {
            b.inv_mass = 1.0 / mass;
            local_center *= b.inv_mass;
        } else {
            mass = 1.0;
            b.inv_mass = 1.0;
        }
        if inertia > 0.0 {
            inertia -= mass * super::math::dot(local_center, local_center);
            b.inv_i = 1.0 / inertia;
        } else {
            b.inv_i = 0.0;
        }
        let old_center = b.sweep.c;
        b.sweep.local_center = local_center;
        b.sweep.c = b.xf.apply(local_center);
        b.sweep.c0 = b.sweep.c;
        b.v += super::math::cross_sv(b.w, b.sweep.c - old_center);
    }

    /// A body's origin (m).
    pub fn position(&self, body: usize) -> Vec2 {
        self.bodies[body].xf.p
    }

    /// A body's angle (rad), continuous across turns.
    pub fn angle(&self, body: usize) -> f32 {
        self.bodies[body].sweep.a
    }

    /// No dynamic body is awake: nothing will move again.
    pub fn asleep(&self) -> bool {
        self.bodies.iter().all(|b| !b.dynamic || !b.awake)
    }

    /// Box2D's `IsTouching` for any contact between two bodies.
    pub fn touching(&self, a: usize, b: usize) -> bool {
        self.bodies[a]
            .edges
            .iter()
            .any(|e| e.other == b && self.contact(e.contact).touching)
    }

    fn contact(&self, id: usize) -> &Contact {
        self.contacts[id].as_ref().expect("live contact")
    }

    fn contact_mut(&mut self, id: usize) -> &mut Contact {
        self.contacts[id].as_mut().expect("live contact")
    }

    fn set_awake(&mut self, body: usize, awake: bool) {
        let b = &mut self.bodies[body];
        if awake {
            if !b.awake {
                b.awake = true;
                b.sleep_time = 0.0;
            }
        } else {
            b.awake = false;
            b.sleep_time = 0.0;
            b.v = Vec2::ZERO;
            b.w = 0.0;
        }
    }

    /// `b2World::Step`.
    pub fn step(&mut self, dt: f32, velocity_iterations: usize, position_iterations: usize) {
        if self.new_fixture {
            self.find_new_contacts();
            self.new_fixture = false;
        }
        let inv_dt = if dt > 0.0 { 1.0 / dt } else { 0.0 };
        let step = Step {
            dt,
            velocity_iterations,
            position_iterations,
            dt_ratio: self.inv_dt0 * dt,
            warm_starting: true,
        };
        self.collide();
        if self.step_complete && dt > 0.0 {
            self.solve(&step);
        }
        if dt > 0.0 {
            self.solve_toi(&step);
            self.inv_dt0 = inv_dt;
        }
    }

    /// `b2BroadPhase::UpdatePairs` of Box2D 2.3: every proxy overlapping a moved one, as pairs
    /// sorted by proxy and without duplicates, then `b2ContactManager::AddPair` on each.
    fn find_new_contacts(&mut self) {
        let mut pairs = Vec::new();
        for &q in &self.moved {
            let fat = self.fixtures[q].fat;
            for (p, f) in self.fixtures.iter().enumerate() {
                if p != q && f.fat.overlaps(&fat) {
                    pairs.push((p.min(q), p.max(q)));
                }
            }
        }
        self.moved.clear();
        pairs.sort_unstable();
        pairs.dedup();
        for (a, b) in pairs {
            self.add_pair(a, b);
        }
    }

    fn add_pair(&mut self, fa: usize, fb: usize) {
        let (body_a, body_b) = (self.fixtures[fa].body, self.fixtures[fb].body);
        if body_a == body_b {
            return;
        }
        let exists = self.bodies[body_b].edges.iter().any(|e| {
            let c = self.contact(e.contact);
            e.other == body_a
                && ((c.fixture_a == fa && c.fixture_b == fb)
                    || (c.fixture_a == fb && c.fixture_b == fa))
        });
        if exists || !(self.bodies[body_a].dynamic || self.bodies[body_b].dynamic) {
            return;
        }
        // Box2D's contact factory puts the polygon first in a polygon-circle pair.
        let circle = |f: usize| matches!(self.fixtures[f].shape, Shape::Circle { .. });
        let (fa, fb) = if circle(fa) && !circle(fb) {
            (fb, fa)
        } else {
            (fa, fb)
        };
        let (a, b) = (&self.fixtures[fa], &self.fixtures[fb]);
        let contact = Contact {
            fixture_a: fa,
            fixture_b: fb,
            manifold: Manifold::default(),
            friction: (a.friction * b.friction).sqrt(),
            restitution: max(a.restitution, b.restitution),
            touching: false,
            enabled: true,
            island: false,
            toi_valid: false,
            toi_count: 0,
            toi: 1.0,
        };
        let (body_a, body_b) = (a.body, b.body);
        let id = match self.free.pop() {
            Some(id) => {
                self.contacts[id] = Some(contact);
                id
            }
            None => {
                self.contacts.push(Some(contact));
                self.contacts.len() - 1
            }
        };
        self.contact_list.push(id);
        self.bodies[body_a].edges.push(Edge {
            contact: id,
            other: body_b,
        });
        self.bodies[body_b].edges.push(Edge {
            contact: id,
            other: body_a,
        });
    }

    fn destroy(&mut self, id: usize) {
        let c = self.contacts[id].take().expect("live contact");
        let (body_a, body_b) = (
            self.fixtures[c.fixture_a].body,
            self.fixtures[c.fixture_b].body,
        );
        if c.manifold.point_count > 0 {
            self.set_awake(body_a, true);
            self.set_awake(body_b, true);
        }
        self.contact_list.retain(|&k| k != id);
        self.bodies[body_a].edges.retain(|e| e.contact != id);
        self.bodies[body_b].edges.retain(|e| e.contact != id);
        self.free.push(id);
    }

    /// `b2ContactManager::Collide`: drop contacts whose boxes parted, update the others.
    fn collide(&mut self) {
        for k in (0..self.contact_list.len()).rev() {
            let Some(&id) = self.contact_list.get(k) else {
                continue;
            };
            let c = self.contact(id);
            let (fa, fb) = (c.fixture_a, c.fixture_b);
            let active = |b: &Body| b.awake && b.dynamic;
            if !active(&self.bodies[self.fixtures[fa].body])
                && !active(&self.bodies[self.fixtures[fb].body])
            {
                continue;
            }
            if !self.fixtures[fa].fat.overlaps(&self.fixtures[fb].fat) {
                self.destroy(id);
                continue;
            }
            self.update(id);
        }
    }

    /// `b2Contact::Update`: a new manifold at the current poses, keeping the impulses of the
    /// points that persist.
    fn update(&mut self, id: usize) {
        let c = self.contact(id);
        let old = c.manifold;
        let was_touching = c.touching;
        let (fa, fb) = (&self.fixtures[c.fixture_a], &self.fixtures[c.fixture_b]);
        let (xf_a, xf_b) = (self.bodies[fa.body].xf, self.bodies[fb.body].xf);
        let mut m = match (&fa.shape, &fb.shape) {
            (Shape::Circle { p: pa, radius: ra }, Shape::Circle { p: pb, radius: rb }) => {
                collide_circles(*pa, *ra, xf_a, *pb, *rb, xf_b)
            }
            (Shape::Polygon(poly), Shape::Circle { p, radius }) => {
                collide_polygon_and_circle(poly, xf_a, *p, *radius, xf_b)
            }
            (Shape::Polygon(pa), Shape::Polygon(pb)) => collide_polygons(pa, xf_a, pb, xf_b),
            (Shape::Circle { .. }, Shape::Polygon(_)) => {
                unreachable!("the factory orders polygon first")
            }
        };
        for i in 0..m.point_count {
            let mp2 = &mut m.points[i];
            mp2.normal_impulse = 0.0;
            mp2.tangent_impulse = 0.0;
            if let Some(mp1) = old.points[..old.point_count]
                .iter()
                .find(|p| p.id == mp2.id)
            {
                mp2.normal_impulse = mp1.normal_impulse;
                mp2.tangent_impulse = mp1.tangent_impulse;
            }
        }
        let touching = m.point_count > 0;
        let (body_a, body_b) = (fa.body, fb.body);
        let c = self.contact_mut(id);
        c.manifold = m;
        c.enabled = true;
        c.touching = touching;
        if touching != was_touching {
            self.set_awake(body_a, true);
            self.set_awake(body_b, true);
        }
    }

    fn contact_input(&self, id: usize) -> ContactInput {
        let c = self.contact(id);
        let (fa, fb) = (&self.fixtures[c.fixture_a], &self.fixtures[c.fixture_b]);
        let (a, b) = (&self.bodies[fa.body], &self.bodies[fb.body]);
        ContactInput {
            manifold: c.manifold,
            friction: c.friction,
            restitution: c.restitution,
            index_a: a.island_index,
            index_b: b.island_index,
            inv_mass_a: a.inv_mass,
            inv_mass_b: b.inv_mass,
            inv_i_a: a.inv_i,
            inv_i_b: b.inv_i,
            local_center_a: a.sweep.local_center,
            local_center_b: b.sweep.local_center,
            radius_a: fa.shape.radius(),
            radius_b: fb.shape.radius(),
        }
    }

    fn store_impulses(&mut self, contacts: &[usize], solver: &ContactSolver) {
        for (i, j, normal, tangent) in solver.impulses() {
            let p = &mut self.contact_mut(contacts[i]).manifold.points[j];
            p.normal_impulse = normal;
            p.tangent_impulse = tangent;
        }
    }

    /// `b2World::Solve`: islands of awake bodies joined by touching contacts, found depth
    /// first from the body list, each solved on its own.
    fn solve(&mut self, step: &Step) {
        for b in &mut self.bodies {
            b.island = false;
        }
        for c in self.contacts.iter_mut().flatten() {
            c.island = false;
        }
        let mut stack = Vec::new();
        let mut island_bodies = Vec::new();
        let mut island_contacts = Vec::new();
        for seed in (0..self.bodies.len()).rev() {
            let s = &self.bodies[seed];
            if s.island || !s.awake || !s.dynamic {
                continue;
            }
            island_bodies.clear();
            island_contacts.clear();
            stack.push(seed);
            self.bodies[seed].island = true;
            while let Some(b) = stack.pop() {
                self.bodies[b].island_index = island_bodies.len();
                island_bodies.push(b);
                self.set_awake(b, true);
                // Islands do not propagate across static bodies.
                if !self.bodies[b].dynamic {
                    continue;
                }
                for k in (0..self.bodies[b].edges.len()).rev() {
                    let Edge { contact, other } = self.bodies[b].edges[k];
                    let c = self.contact_mut(contact);
                    if c.island || !c.enabled || !c.touching {
                        continue;
                    }
                    c.island = true;
                    island_contacts.push(contact);
                    if self.bodies[other].island {
                        continue;
                    }
                    stack.push(other);
                    self.bodies[other].island = true;
                }
            }
            self.solve_island(step, &island_bodies, &island_contacts);
            // Static bodies may join other islands.
            for &b in &island_bodies {
                if !self.bodies[b].dynamic {
                    self.bodies[b].island = false;
                }
            }
        }
        for b in (0..self.bodies.len()).rev() {
            if self.bodies[b].island && self.bodies[b].dynamic {
                self.synchronize_fixtures(b);
            }
        }
        self.find_new_contacts();
    }

    /// `b2Island::Solve`.
    fn solve_island(&mut self, step: &Step, bodies: &[usize], contacts: &[usize]) {
        let h = step.dt;
        let mut positions = Vec::with_capacity(bodies.len());
        let mut velocities = Vec::with_capacity(bodies.len());
        for &i in bodies {
            let gravity = self.gravity;
            let b = &mut self.bodies[i];
            let (c, a) = (b.sweep.c, b.sweep.a);
            let (mut v, mut w) = (b.v, b.w);
            b.sweep.c0 = b.sweep.c;
            b.sweep.a0 = b.sweep.a;
            if b.dynamic {
                // No forces or torques act besides gravity.
                v += h * gravity;
                v *= 1.0 / (1.0 + h * b.linear_damping);
                w *= 1.0 / (1.0 + h * b.angular_damping);
            }
            positions.push(Position { c, a });
            velocities.push(Velocity { v, w });
        }
        let inputs = contacts.iter().map(|&c| self.contact_input(c)).collect();
        let mut solver = ContactSolver::new(inputs, step.warm_starting, step.dt_ratio);
        solver.initialize_velocity_constraints(&positions, &velocities);
        if step.warm_starting {
            solver.warm_start(&mut velocities);
        }
        for _ in 0..step.velocity_iterations {
            solver.solve_velocity_constraints(&mut velocities);
        }
        self.store_impulses(contacts, &solver);
        for (p, v) in positions.iter_mut().zip(velocities.iter_mut()) {
            integrate(p, v, h);
        }
        let mut position_solved = false;
        for _ in 0..step.position_iterations {
            if solver.solve_position_constraints(&mut positions) {
                position_solved = true;
                break;
            }
        }
        for (k, &i) in bodies.iter().enumerate() {
            set_state(&mut self.bodies[i], positions[k], velocities[k]);
        }
        let mut min_sleep_time = f32::MAX;
        let lin_tol_sqr = LINEAR_SLEEP_TOLERANCE * LINEAR_SLEEP_TOLERANCE;
        let ang_tol_sqr = ANGULAR_SLEEP_TOLERANCE * ANGULAR_SLEEP_TOLERANCE;
        for &i in bodies {
            let b = &mut self.bodies[i];
            if !b.dynamic {
                continue;
            }
            if b.w * b.w > ang_tol_sqr || super::math::dot(b.v, b.v) > lin_tol_sqr {
                b.sleep_time = 0.0;
                min_sleep_time = 0.0;
            } else {
                b.sleep_time += h;
                min_sleep_time = min(min_sleep_time, b.sleep_time);
            }
        }
        if min_sleep_time >= TIME_TO_SLEEP && position_solved {
            for &i in bodies {
                self.set_awake(i, false);
            }
        }
    }

    /// `b2Body::SynchronizeFixtures`: each proxy's box covers the body's motion over the step.
    fn synchronize_fixtures(&mut self, body: usize) {
        let b = &self.bodies[body];
        let q1 = Rot::new(b.sweep.a0);
        let xf1 = Transform {
            p: b.sweep.c0 - q1.apply(b.sweep.local_center),
            q: q1,
        };
        let xf2 = b.xf;
        for k in (0..b.fixtures.len()).rev() {
            let f = self.bodies[body].fixtures[k];
            let shape = &self.fixtures[f].shape;
            let aabb = Aabb::combine(&shape.aabb(xf1), &shape.aabb(xf2));
            self.move_proxy(f, aabb, xf2.p - xf1.p);
        }
    }

    /// `b2DynamicTree::MoveProxy` of Box2D 2.3: a new fattened box, stretched along the
    /// motion, once the old one no longer contains the shape.
    fn move_proxy(&mut self, f: usize, aabb: Aabb, displacement: Vec2) {
        let fixture = &mut self.fixtures[f];
        if fixture.fat.contains(&aabb) {
            return;
        }
        let r = Vec2::new(AABB_EXTENSION, AABB_EXTENSION);
        let mut b = Aabb {
            lower: aabb.lower - r,
            upper: aabb.upper + r,
        };
        let d = AABB_MULTIPLIER * displacement;
        if d.x < 0.0 {
            b.lower.x += d.x;
        } else {
            b.upper.x += d.x;
        }
        if d.y < 0.0 {
            b.lower.y += d.y;
        } else {
            b.upper.y += d.y;
        }
        fixture.fat = b;
        self.moved.push(f);
    }

    fn advance(&mut self, body: usize, alpha: f32) {
        let b = &mut self.bodies[body];
        b.sweep.advance(alpha);
        b.sweep.c = b.sweep.c0;
        b.sweep.a = b.sweep.a0;
        synchronize_transform(b);
    }

    fn proxy(&self, f: usize) -> DistanceProxy {
        match &self.fixtures[f].shape {
            Shape::Circle { p, radius } => DistanceProxy::new(&[*p], *radius),
            Shape::Polygon(poly) => DistanceProxy::new(poly.vertices(), POLYGON_RADIUS),
        }
    }

    /// The contact's time of impact as a fraction of the step, or 1 (`b2World::SolveTOI`).
    fn contact_toi(&mut self, id: usize) -> Option<f32> {
        let c = self.contact(id);
        if !c.enabled || c.toi_count > MAX_SUB_STEPS {
            return None;
        }
        if c.toi_valid {
            return Some(c.toi);
        }
        let (fa, fb) = (c.fixture_a, c.fixture_b);
        let (ba, bb) = (self.fixtures[fa].body, self.fixtures[fb].body);
        let (a, b) = (&self.bodies[ba], &self.bodies[bb]);
        let active = |b: &Body| b.awake && b.dynamic;
        if !active(a) && !active(b) {
            return None;
        }
        // Continuous collision only between a dynamic body and a static one.
        if a.dynamic && b.dynamic {
            return None;
        }
        let mut alpha0 = a.sweep.alpha0;
        if a.sweep.alpha0 < b.sweep.alpha0 {
            alpha0 = b.sweep.alpha0;
            self.bodies[ba].sweep.advance(alpha0);
        } else if b.sweep.alpha0 < a.sweep.alpha0 {
            alpha0 = a.sweep.alpha0;
            self.bodies[bb].sweep.advance(alpha0);
        }
        let (state, beta) = time_of_impact(
            &self.proxy(fa),
            &self.proxy(fb),
            self.bodies[ba].sweep,
            self.bodies[bb].sweep,
            1.0,
        );
        let alpha = if state == ToiState::Touching {
            min(alpha0 + (1.0 - alpha0) * beta, 1.0)
        } else {
            1.0
        };
        let c = self.contact_mut(id);
        c.toi = alpha;
        c.toi_valid = true;
        Some(alpha)
    }

    /// `b2World::SolveTOI`: advance to the earliest impact of a dynamic body on a static one,
    /// resolve it in a small island, and repeat until the step is done.
    fn solve_toi(&mut self, step: &Step) {
        if self.step_complete {
            for b in &mut self.bodies {
                b.island = false;
                b.sweep.alpha0 = 0.0;
            }
            for c in self.contacts.iter_mut().flatten() {
                c.toi_valid = false;
                c.island = false;
                c.toi_count = 0;
                c.toi = 1.0;
            }
        }
        loop {
            let mut min_contact = None;
            let mut min_alpha = 1.0f32;
            for k in (0..self.contact_list.len()).rev() {
                let id = self.contact_list[k];
                if let Some(alpha) = self.contact_toi(id) {
                    if alpha < min_alpha {
                        min_contact = Some(id);
                        min_alpha = alpha;
                    }
                }
            }
            let Some(min_id) = min_contact.filter(|_| 1.0 - 10.0 * EPSILON >= min_alpha) else {
                self.step_complete = true;
                break;
            };
            let c = self.contact(min_id);
            let (ba, bb) = (
                self.fixtures[c.fixture_a].body,
                self.fixtures[c.fixture_b].body,
            );
            let (backup_a, backup_b) = (self.bodies[ba].sweep, self.bodies[bb].sweep);
            self.advance(ba, min_alpha);
            self.advance(bb, min_alpha);
            self.update(min_id);
            let c = self.contact_mut(min_id);
            c.toi_valid = false;
            c.toi_count += 1;
            if !c.enabled || !c.touching {
                c.enabled = false;
                for (b, backup) in [(ba, backup_a), (bb, backup_b)] {
                    self.bodies[b].sweep = backup;
                    synchronize_transform(&mut self.bodies[b]);
                }
                continue;
            }
            self.set_awake(ba, true);
            self.set_awake(bb, true);
            let mut island_bodies = vec![ba, bb];
            let mut island_contacts = vec![min_id];
            self.bodies[ba].island = true;
            self.bodies[bb].island = true;
            self.contact_mut(min_id).island = true;
            for body in [ba, bb] {
                if !self.bodies[body].dynamic {
                    continue;
                }
                for k in (0..self.bodies[body].edges.len()).rev() {
                    let Edge { contact, other } = self.bodies[body].edges[k];
                    if self.contact(contact).island || self.bodies[other].dynamic {
                        continue;
                    }
                    let backup = self.bodies[other].sweep;
                    if !self.bodies[other].island {
                        self.advance(other, min_alpha);
                    }
                    self.update(contact);
                    let c = self.contact(contact);
                    if !c.enabled || !c.touching {
                        self.bodies[other].sweep = backup;
                        synchronize_transform(&mut self.bodies[other]);
                        continue;
                    }
                    self.contact_mut(contact).island = true;
                    island_contacts.push(contact);
                    if self.bodies[other].island {
                        continue;
                    }
                    self.bodies[other].island = true;
                    island_bodies.push(other);
                }
            }
            for (k, &b) in island_bodies.iter().enumerate() {
                self.bodies[b].island_index = k;
            }
            let dt = (1.0 - min_alpha) * step.dt;
            self.solve_toi_island(
                dt,
                step.velocity_iterations,
                &island_bodies,
                &island_contacts,
            );
            for &b in &island_bodies {
                self.bodies[b].island = false;
                if !self.bodies[b].dynamic {
                    continue;
                }
                self.synchronize_fixtures(b);
                for k in 0..self.bodies[b].edges.len() {
                    let id = self.bodies[b].edges[k].contact;
                    let c = self.contact_mut(id);
                    c.toi_valid = false;
                    c.island = false;
                }
            }
            // Commit the moved proxies so that new contacts are created.
            self.find_new_contacts();
        }
    }

    /// `b2Island::SolveTOI`: push the impact's two bodies apart, then one velocity solve and
    /// the rest of the step's motion, without warm starting.
    fn solve_toi_island(
        &mut self,
        dt: f32,
        velocity_iterations: usize,
        bodies: &[usize],
        contacts: &[usize],
    ) {
        let mut positions: Vec<Position> = bodies
            .iter()
            .map(|&i| Position {
                c: self.bodies[i].sweep.c,
                a: self.bodies[i].sweep.a,
            })
            .collect();
        let mut velocities: Vec<Velocity> = bodies
            .iter()
            .map(|&i| Velocity {
                v: self.bodies[i].v,
                w: self.bodies[i].w,
            })
            .collect();
        let inputs = contacts.iter().map(|&c| self.contact_input(c)).collect();
        let mut solver = ContactSolver::new(inputs, false, 1.0);
        // Box2D's TOI position iterations.
        for _ in 0..20 {
            if solver.solve_toi_position_constraints(&mut positions, 0, 1) {
                break;
            }
        }
        // The new safe start of the two bodies' sweeps.
        for k in 0..2 {
            let s = &mut self.bodies[bodies[k]].sweep;
            s.c0 = positions[k].c;
            s.a0 = positions[k].a;
        }
        solver.initialize_velocity_constraints(&positions, &velocities);
        for _ in 0..velocity_iterations {
            solver.solve_velocity_constraints(&mut velocities);
        }
        for (k, &i) in bodies.iter().enumerate() {
            integrate(&mut positions[k], &mut velocities[k], dt);
            set_state(&mut self.bodies[i], positions[k], velocities[k]);
        }
    }
}

/// One step of position from velocity, with Box2D's limits on the motion per step.
fn integrate(p: &mut Position, v: &mut Velocity, h: f32) {
    let translation = h * v.v;
    if super::math::dot(translation, translation) > MAX_TRANSLATION * MAX_TRANSLATION {
        let ratio = MAX_TRANSLATION / translation.length();
        v.v *= ratio;
    }
    let rotation = h * v.w;
    if rotation * rotation > MAX_ROTATION * MAX_ROTATION {
        let ratio = MAX_ROTATION / rotation.abs();
        v.w *= ratio;
    }
    p.c += h * v.v;
    p.a += h * v.w;
}

/// A body's pose and velocity from the solver's arrays.
fn set_state(b: &mut Body, p: Position, v: Velocity) {
    b.sweep.c = p.c;
    b.sweep.a = p.a;
    b.v = v.v;
    b.w = v.w;
    synchronize_transform(b);
}

fn synchronize_transform(b: &mut Body) {
    b.xf.q = Rot::new(b.sweep.a);
    b.xf.p = b.sweep.c - b.xf.q.apply(b.sweep.local_center);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::phyre::box2d::Polygon;

    fn square(h: f32) -> Polygon {
        let p = [(-h, -h), (h, -h), (h, h), (-h, h)].map(|(x, y)| Vec2::new(x, y));
        Polygon::new(&p).unwrap()
    }

    #[test]
    fn polygons_are_counter_clockwise_hulls_and_degenerate_ones_are_refused() {
        // Given clockwise, with an inner point: the hull starts at the rightmost-lowest vertex.
        let pts = [
            (1.0, 1.0),
            (1.0, -1.0),
            (0.0, 0.0),
            (-1.0, -1.0),
            (-1.0, 1.0),
        ];
        let p = Polygon::new(&pts.map(|(x, y)| Vec2::new(x, y))).unwrap();
        assert_eq!(p.count, 4);
        assert_eq!(p.vertices[0], Vec2::new(1.0, -1.0));
        assert_eq!(p.vertices[1], Vec2::new(1.0, 1.0));
        assert_eq!(p.normals[0], Vec2::new(1.0, 0.0));
        let line = [(0.0, 0.0), (1.0, 0.0), (2.0, 0.0)];
        assert!(Polygon::new(&line.map(|(x, y)| Vec2::new(x, y))).is_none());
    }

    #[test]
    fn a_box_has_the_mass_and_inertia_of_a_rectangle() {
        let md = Shape::Polygon(square(0.5)).mass(2.0);
        assert!((md.mass - 2.0).abs() < 1e-6, "{md:?}");
        // m (w^2 + h^2) / 12 about its centre, the origin.
        assert!((md.i - 2.0 * 2.0 / 12.0).abs() < 1e-6, "{md:?}");
        assert!(md.center.length() < 1e-7);
    }

    #[test]
    fn a_dropped_ball_bounces_settles_touches_and_sleeps() {
        let mut w = World::new(Vec2::new(0.0, -9.8));
        let ground = w.create_body(&BodyDef {
            dynamic: false,
            position: Vec2::ZERO,
            angle: 0.0,
            linear_damping: 0.0,
            angular_damping: 0.0,
        });
        w.create_fixture(ground, Shape::Polygon(square(1.0)), 0.0, 0.5, 0.2);
        let ball = w.create_body(&BodyDef {
            dynamic: true,
            position: Vec2::new(0.0, 3.0),
            angle: 0.0,
            linear_damping: 0.0,
            angular_damping: 0.01,
        });
        let circle = Shape::Circle {
            p: Vec2::ZERO,
            radius: 0.5,
        };
        w.create_fixture(ball, circle, 0.25, 0.5, 0.2);
        let mut lowest = f32::MAX;
        let mut steps = 0;
        while !w.asleep() && steps < 600 {
            w.step(1.0 / 60.0, 15, 20);
            lowest = lowest.min(w.position(ball).y);
            steps += 1;
        }
        // It rests on the box's top face (y = 1) within Box2D's slop, never far inside it.
        let y = w.position(ball).y;
        assert!((y - 1.5).abs() < 0.02, "rests at {y}");
        assert!(lowest > 1.5 - 0.05, "sank to {lowest}");
        assert!(w.touching(ball, ground) && w.touching(ground, ball));
        // Asleep after the bounce died out and half a second of stillness.
        assert!(w.asleep() && steps > 30 && steps < 600, "{steps} steps");
    }
}
