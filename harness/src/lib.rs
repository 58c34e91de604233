//! fourd-harness: data readers, simulator, metrics, golden comparison and the
//! `fourd` CLI.
//!
//! - [`cmd`]: one module per `fourd` subcommand (its options and `run`),
//!   on top of the library modules below, which never import it;
//! - inputs: readers ([`data`]), owned scans and the clips borrowing them
//!   ([`clips`]), the simulator ([`sim`]), label files ([`labels`]);
//! - models: model files ([`models`]), calibration into the int8 blob
//!   ([`mod@calibrate`]), the firmware's smoke run ([`firmware`]);
//! - comparisons: the f32-vs-int8 lockstep ([`compare`]), the eval
//!   pipeline and report ([`eval`]), the no-data demo on it ([`demo`]), the
//!   devkit metrics ([`metrics`]), the golden results ([`golden`]),
//!   reference traces for the PyTorch implementation ([`trace`]), pictures
//!   ([`render`]);
//! - speed: `fourd bench`, whole-clip latency and profile, the standard
//!   kernel shapes ([`mod@bench`]);
//! - leaves: option names ([`options`]), a config as JSON
//!   ([`mod@config_json`]). The std-thread executor is the
//!   `fourd-threads` crate (`fourd_threads::ThreadPool`).

pub use fourd_core as core;

pub use config_json::config_json;

pub mod bench;
pub mod calibrate;
pub mod clips;
pub mod cmd;
pub mod compare;
pub mod config_json;
pub mod data;
pub mod demo;
pub mod eval;
pub mod firmware;
pub mod golden;
pub mod labels;
pub mod metrics;
pub mod models;
pub mod options;
pub mod render;
pub mod sim;
pub mod trace;
