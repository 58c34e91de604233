//! fourd-harness: data readers, simulator, metrics, golden comparison and the
//! `fourd` CLI: readers ([`data`]), the f32-vs-int8 lockstep comparison
//! ([`compare`]) and `fourd init-model` / `fourd calibrate`
//! ([`quantise_cmd`]). The simulator, metrics and `fourd demo` come with the
//! harness issue.

pub use fourd_core as core;

pub use config_json::config_json;

pub mod compare;
pub mod config_json;
pub mod data;
pub mod demo_cmd;
pub mod eval;
pub mod eval_cmd;
pub mod firmware_cmd;
pub mod golden;
pub mod labels;
pub mod metrics;
pub mod metrics_cmd;
pub mod quantise_cmd;
pub mod render;
pub mod sim;
pub mod threads;
pub mod trace;
