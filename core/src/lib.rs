//! fourd-core: the int8 (and f32 reference) inference core of fourd.
//!
//! `#![no_std]` (unless the `std` feature, off by default, adds runtime
//! CPU feature detection: [`isa::Isa::detect`]) and no `alloc`: every byte of working memory comes from one
//! caller-provided [`arena::Arena`]. Kernels never panic on input; they check
//! shapes, strides and capacities first and return an [`Error`] naming what
//! mismatched.
//!
//! Module map:
//! - [`arena`]: typed, aligned slices carved from one byte buffer, scoped
//!   scratch frames and a const planner giving exact byte counts.
//! - [`exec`]: the executor trait that splits a kernel's rows into parts.
//! - [`fixedpoint`]: the int8 number formats: quantisation parameters, requantisation
//!   (Q0.31 multiplier + shift, single rounding), saturating casts, LUTs.
//! - [`fmath`]: accurate f32 elementary functions for no_std (exp, sqrt,
//!   tanh, erf, sin/cos, floor) used by the f32 reference and at load time.
//! - [`kernels`]: every operation of the network, f32 and int8, one per file;
//!   [`isa`] holds the per-ISA micro-kernels under them.
//! - [`error`]: the one error type and the details it carries; [`dtype`]:
//!   the element type of a stored tensor (`error` imports only `dtype`,
//!   which imports nothing, so every module may use both).
//! - [`model`]: the `Model` view of named weight tensors and their naming.
//! - [`graph`]: the network, generic over an f32 / int8 backend.
//! - [`engine`]: `Engine::new(&model, arena)` / `step(&clip, &exec)`: the
//!   whole network on one arena, with panoptic inference and tracking.
//! - [`track`]: TAM's association logic and the memory bank.
#![cfg_attr(not(feature = "std"), no_std)]
#![deny(unsafe_op_in_unsafe_fn)]
// SIMD intrinsics are the only unsafe code, all in `isa`.
#![deny(unsafe_code)]
#![warn(missing_docs)]
#![cfg_attr(test, allow(clippy::unwrap_used, clippy::expect_used, clippy::panic))]

pub mod arena;
pub mod config;
pub mod dtype;
pub mod engine;
pub mod error;
pub mod exec;
pub mod fixedpoint;
pub mod fmath;
pub mod graph;
#[allow(unsafe_code)]
pub mod isa;
pub mod kernels;
pub mod model;
pub mod track;

pub use error::{Error, Result};
