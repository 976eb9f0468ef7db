//! PHYRE ball tier (Bakhtin et al. 2019, data from phyre 0.2.2) on rapier2d.
//!
//! * [`load_tasks`] decodes the 2500 shipped tasks (`assets/phyre/tasks.bin`);
//!   [`TaskSet::get`] looks one up (`"00000:000"`; instance numbers are not
//!   contiguous).
//! * [`Action`] -> red ball with PHYRE's exact mapping ([`action_to_ball`],
//!   [`place_ball`]): float32 scaling, inside-scene check on unquantised
//!   values, ties-to-even radius, truncated centre, occlusion test against
//!   every body (walls included) with PHYRE's 1e-5 px tolerance.
//! * [`simulate`] runs PHYRE's loop: up to 1000 steps of 1/60 s, SOLVED once
//!   the goal (TOUCHING) held for 180 consecutive steps; two single-circle goal
//!   bodies touch when their centres are closer than `r1 + r2 + 0.1 px`, other
//!   pairs when their core shapes are within Box2D's polygon skins
//!   (`IsTouching`).
//!
//! # Bad input vs INVALID_INPUT
//! A NaN/infinite action component is a typed error
//! ([`SimError::InvalidAction`](crate::sim::SimError)); a finite component
//! outside `[0,1]`, a ball outside the scene or a ball overlapping a body is
//! PHYRE's [`Status::InvalidInput`] (not an error). A literal ball with a
//! zero/negative radius ([`simulate_user_ball`]) is a typed error.
//!
//! # Box2D mimicry (rapier settings, see [`SimParams::default`])
//! Units are metres (6 px per metre), gravity -9.8, density 0.25 (dynamic),
//! friction 0.5 (geometric mean), restitution 0.2 (max), angular damping 0.01.
//! One rapier substep with 15 PGS + 15 relax iterations (Box2D: 15 velocity /
//! 20 position iterations, and exact Box2D free fall), 60 Hz critically
//! damped contacts, a 0.01 m contact skin on polygons (Box2D's polygon
//! radius), Box2D's 1 m/s restitution threshold and "no speculative contacts
//! between dynamic bodies" applied with a contact-modification hook, rapier's
//! own sleeping off (it froze bodies Box2D keeps moving) and Box2D's island
//! sleeping done here instead (a group of touching bodies, all still for 0.5 s,
//! stops until an awake body touches it), with an exact early exit once the
//! whole world sleeps.
//!
//! Impacts on static shapes follow Box2D's continuous collision (`b2World::SolveTOI`, module
//! `world::toi`): rapier only solves contacts that (nearly) touch at the start of a step, so a
//! falling ball sank into a bar for one step and bounced a step late, 0.4-1.4 px deeper than
//! Box2D, which changed every later bounce off pegs and ledges (a ball dropped on a peg left it
//! at another angle). After rapier's step each dynamic body that would pass Box2D's TOI
//! target distance of a static shape is moved back to the time of impact, its contacts there
//! are solved as Box2D's TOI step does (position push-out, restitution from the full approach
//! speed, friction, no warm start) and the rest of the step is integrated.
//!
//! Known gap: in one substep a ball rolling down a ramp slips, the more the
//! faster it spins (spin over speed 0.984 at 73 px/s on 00016:399, where
//! Box2D's rolls at 1.003), so it reaches what it hits with too little spin.
//! Two substeps roll it (0.999); `gravity_before_step` then keeps Box2D's free
//! fall. Both together cost 0.65x the speed and move the agreement figures
//! (`rpin phyre-agree --sim`), so they are not the defaults.
//!
//! Known gap: stacked impacts. Where a falling ball knocks a resting one against what it
//! rests on (00015: the heavy red ball onto the green one in a V of two 5-degree bars), the
//! step's contacts form a chain that Box2D's 15 sequential-impulse iterations do not
//! converge on. Rapier's solve leaves the green ball moving 5.8 px/s into its bar (Box2D's
//! moves along it), and the next step's friction takes 4 px/s off (00015:280, action 393:
//! 20.7 then 16.7 px/s, Box2D 25.5 then 24.9), so it stops short of the rim. Box2D's own
//! solved set moves there too: with 30 velocity iterations it keeps solved F1 0.948 against
//! its 15-iteration labels on `labels_dev.json` but 0.838 on `labels_extra.json` (00015 0.806,
//! 00018 0.375; `scripts/box2d-labels.py ... --check LABELS 30`).

pub mod action;
pub mod tasks;
pub mod world;

pub use action::{
    action_to_ball, ball_occludes_body, check_ball, place_ball, round_half_even, Action, Invalid,
    UserBall,
};
pub use tasks::{
    default_actions, load_tasks, parse_tasks, Body, Color, Goal, PhyreTask, Shape, ShapeType,
    TaskSet, Template, PALETTE, SCENE_SIZE,
};
pub use world::{
    pose_bodies, scene_with_ball, simulate, simulate_bodies, simulate_user_ball, simulate_with,
    trajectory_hash, BodyState, Frame, Outcome, PhyreWorld, SimParams, Status, FPS, MAX_STEPS,
    PIXELS_IN_METER, STEPS_FOR_SOLUTION,
};
