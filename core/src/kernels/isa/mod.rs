//! Per-ISA micro-kernels (placeholder on this branch: only the aarch64 file;
//! the real `mod.rs` with `Isa`, packing and dispatch comes from the x86 branch).

#[cfg(target_arch = "aarch64")]
#[allow(dead_code)] // no dispatch on this branch yet
pub(crate) mod aarch64;
