//! The part of Box2D 2.3 that PHYRE's ball tier uses, ported operation for operation so that a
//! simulation reproduces PHYRE's own, float for float: circles and convex polygons on static
//! and dynamic bodies, the sequential-impulse contact solver, islands and sleeping, and
//! continuous collision against static shapes.
//!
//! Box2D 2.3 differs from 2.4 (and from box2d-rs, a port of 2.4) in ways PHYRE's outcomes
//! depend on: the broad phase hands new pairs to the contact manager sorted by proxy, which
//! fixes the order in which the solver visits contacts; fattened boxes reach twice the
//! displacement ahead; polygon mass sums triangles from the vertices' mean; gravity enters the
//! velocity as `h * g`.

pub mod collide;
pub mod distance;
pub mod math;
pub mod shape;
pub mod solver;
pub mod toi;
pub mod world;

pub use math::{Rot, Sweep, Transform, Vec2};
pub use shape::{Polygon, Shape};
pub use world::{BodyDef, World};

/// `b2_linearSlop` (m): the collision and constraint tolerance.
pub const LINEAR_SLOP: f32 = 0.005;
