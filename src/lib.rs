//! rpin: Region Proposal Interaction Networks (Qi et al., ICLR 2021) in Rust.
//!
//! Data flows one way: `sim` (physics worlds) -> `render` (pixels, boxes, masks) -> `data`
//! (model inputs and targets) -> `model` (burn) -> `train`, `eval`, `plan` -> the command line
//! and the page (`web`).

pub mod bytes;
pub mod data;
pub mod eval;
pub mod hash;
pub mod model;
pub mod plan;
pub mod render;
pub mod sim;

pub mod bench;
#[cfg(feature = "native")]
pub mod cli;
#[cfg(feature = "native")]
pub mod device;
#[cfg(feature = "native")]
pub mod io;
#[cfg(feature = "native")]
pub mod parity;
#[cfg(feature = "native")]
pub mod train;
#[cfg(target_arch = "wasm32")]
pub mod web;
