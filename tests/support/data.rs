//! Readers for the real samples in `../shared/data` (never copied into the
//! repo). The location can be overridden with `FOURD_DATA`.

use std::path::PathBuf;

/// The shared data folder: `$FOURD_DATA` or `<workspace>/../shared/data`.
pub fn data_dir() -> PathBuf {
    match std::env::var_os("FOURD_DATA") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/data"),
    }
}

/// One SemanticKITTI scan: `[x, y, z, remission]` per point.
pub fn kitti_scan(frame: usize) -> Vec<[f32; 4]> {
    let path = data_dir().join(format!(
        "semantickitti/sequences/00/velodyne/{frame:06}.bin"
    ));
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    bytes
        .chunks_exact(16)
        .map(|c| {
            let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
            [f(0), f(4), f(8), f(12)]
        })
        .collect()
}

/// The per-point labels of a SemanticKITTI scan (`semantic | instance << 16`).
pub fn kitti_labels(frame: usize) -> Vec<u32> {
    let path = data_dir().join(format!(
        "semantickitti/sequences/00/labels/{frame:06}.label"
    ));
    let bytes = std::fs::read(&path).unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    bytes
        .chunks_exact(4)
        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect()
}

/// The nuScenes LIDAR_TOP sample: `[x, y, z, intensity, ring]` per point.
pub fn nuscenes_lidar() -> Vec<[f32; 5]> {
    let dir = data_dir().join("nuscenes/samples");
    let entry = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("reading {}: {e}", dir.display()))
        .filter_map(|e| e.ok())
        .find(|e| e.file_name().to_string_lossy().ends_with(".pcd.bin"))
        .unwrap_or_else(|| panic!("no .pcd.bin in {}", dir.display()));
    let bytes = std::fs::read(entry.path()).expect("reading nuScenes lidar");
    bytes
        .chunks_exact(20)
        .map(|c| {
            let f = |i: usize| f32::from_le_bytes([c[i], c[i + 1], c[i + 2], c[i + 3]]);
            [f(0), f(4), f(8), f(12), f(16)]
        })
        .collect()
}
