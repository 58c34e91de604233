//! The readable tables of `fourd bench` (the JSON is the serialised
//! results with the machine added, [`to_json`]).

use serde::Serialize;

use super::clip::ClipBench;
use super::kernels::KernelBench;
use super::MachineInfo;

/// Rows of each profile table.
pub const TOP: usize = 15;

/// The bench's result and machine as one JSON object (`mode`, the
/// result's fields, `machine`).
pub fn to_json<T: Serialize>(
    mode: &str,
    result: &T,
    machine: &MachineInfo,
) -> Result<serde_json::Value, String> {
    let mut v = serde_json::to_value(result).map_err(|e| e.to_string())?;
    let obj = v
        .as_object_mut()
        .ok_or("a bench result is not a JSON object")?;
    obj.insert("mode".into(), mode.into());
    obj.insert(
        "machine".into(),
        serde_json::to_value(machine).map_err(|e| e.to_string())?,
    );
    Ok(v)
}

fn machine_line(m: &MachineInfo) -> String {
    format!(
        "{} | {} logical CPUs ({}) | features: {} | kernels: {} | {}",
        m.cpu.as_deref().unwrap_or("unknown CPU"),
        m.logical_cpus,
        m.arch,
        if m.cpu_features.is_empty() {
            "-".to_string()
        } else {
            m.cpu_features.join(" ")
        },
        m.isa,
        m.date
    )
}

fn macs(x: u64) -> String {
    format!("{:.3} G", x as f64 / 1e9)
}

fn gmacs(x: f64) -> String {
    if x > 0.0 {
        format!("{x:.2}")
    } else {
        "-".to_string()
    }
}

/// The whole-clip table.
pub fn clip_table(b: &ClipBench, m: &MachineInfo) -> String {
    let l = &b.latency_ms;
    let mut s = format!(
        "fourd bench: {} {} on {} thread(s)\nmodel: {}\nclip: {} ({} + {} points, {} kept; {} \
         voxels at stride 1)\n{}\n",
        b.config,
        b.precision,
        b.threads,
        b.model,
        b.source,
        b.points[0],
        b.points[1],
        b.points_kept,
        b.geometry.voxels.first().copied().unwrap_or(0),
        machine_line(m)
    );
    for n in &b.notes {
        s += &format!("note: {n}\n");
    }
    s += &format!(
        "\nlatency over {} runs (after {} warm-up): p50 {:.1} ms | p90 {:.1} ms | max {:.1} ms | \
         min {:.1} ms\n",
        l.runs_ms.len(),
        b.warmup,
        l.p50,
        l.p90,
        l.max,
        l.min
    );
    s += &format!(
        "MACs per step {} | {} GMAC/s at p50 | arena {} bytes ({:.1} MiB) | weights {} bytes | \
         outputs identical over runs: {} ({})\n",
        macs(b.macs_per_step),
        gmacs(b.gmacs_per_s),
        b.arena_bytes,
        b.arena_bytes as f64 / (1 << 20) as f64,
        b.weight_bytes,
        if b.outputs_identical { "yes" } else { "NO" },
        b.output_checksum
    );
    let p = &b.profile;
    s += &format!(
        "\nprofile: {} observed run(s), {:.1} ms per step; a layer's time is the time since the \
         previous named output\n",
        p.runs, p.step_ms
    );
    s += &format!(
        "\n{:<48}{:>10}{:>7}{:>7}{:>11}{:>9}  op\n",
        "layer (top 15)", "ms", "%", "calls", "MAC", "GMAC/s"
    );
    for r in p.layers.iter().take(TOP) {
        s += &format!(
            "{:<48}{:>10.2}{:>7.1}{:>7}{:>11}{:>9}  {}\n",
            r.name,
            r.ms,
            r.percent,
            r.calls,
            macs(r.macs),
            gmacs(r.gmacs_per_s),
            r.op
        );
    }
    s += &format!(
        "\n{:<48}{:>10}{:>7}{:>7}{:>11}{:>9}\n",
        "op (top 15)", "ms", "%", "layers", "MAC", "GMAC/s"
    );
    for r in p.ops.iter().take(TOP) {
        s += &format!(
            "{:<48}{:>10.2}{:>7.1}{:>7}{:>11}{:>9}\n",
            r.op,
            r.ms,
            r.percent,
            r.layers,
            macs(r.macs),
            gmacs(r.gmacs_per_s)
        );
    }
    s
}

/// The `--kernels` table.
pub fn kernel_table(b: &KernelBench, m: &MachineInfo) -> String {
    let si = &b.sparse_input;
    let mut s = format!(
        "fourd bench --kernels: median of {} call(s) after {} warm-up{}\n{}\nsparse input: {} \
         ({} points, {} kept, {} voxels, {} subm k3 pairs)\n\n",
        b.runs,
        b.warmup,
        if b.scale < 1.0 {
            format!(", shapes scaled by {}", b.scale)
        } else {
            String::new()
        },
        machine_line(m),
        si.file,
        si.points,
        si.points_kept,
        si.voxels,
        si.pairs
    );
    s += &format!(
        "{:<20}{:<6}{:<46}{:>5}{:>11}{:>11}{:>9}\n",
        "kernel", "", "shape", "thr", "MAC", "median ms", "GMAC/s"
    );
    for r in &b.kernels {
        s += &format!(
            "{:<20}{:<6}{:<46}{:>5}{:>11}{:>11.2}{:>9}\n",
            r.kernel,
            r.precision,
            r.shape,
            r.threads,
            macs(r.macs),
            r.median_ms,
            gmacs(r.gmacs_per_s)
        );
    }
    s
}
