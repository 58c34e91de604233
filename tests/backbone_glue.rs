//! The backbone's kernels working together on a real scan: voxelisation into
//! the arena hash, point-to-voxel scatter-mean through the voxel lists, and
//! voxel-to-point trilinear interpolation whose corners are looked up in the
//! same arena hash (checked against a std HashMap lookup), at strides 1 and 2.

use fourd_core::arena::Arena;
use fourd_core::exec::{Sequential, SingleThread};
use fourd_core::kernels::scatter_mean::{scatter_mean, ScatterMeanF32, VoxelPoints};
use fourd_core::kernels::sparse::hash::{hash_bytes, CoordHash};
use fourd_core::kernels::sparse::voxelize::{downsample2, voxelize, VoxelGrid};
use fourd_core::kernels::trilinear::{
    trilinear_f32, trilinear_weights_f32, TrilinearCorners, NO_VOXEL,
};
use fourd_testkit::data::kitti_scan;
use std::collections::HashMap;

#[test]
fn kitti_voxelise_p2v_v2p_through_the_arena_hash() {
    let scan = kitti_scan(0);
    let n = scan.len();
    let flat: Vec<f32> = scan.iter().flatten().copied().collect();
    let max_voxels = 80_000;
    let mut buf = vec![0u8; 2 * hash_bytes(max_voxels) + 4096];
    let mut arena = Arena::new(&mut buf);
    let mut hash = CoordHash::in_arena(&mut arena, max_voxels).unwrap();
    let grid = VoxelGrid::new(0.1, [-100.0, -100.0, -10.0], [100.0, 100.0, 10.0]).unwrap();
    let mut coords = vec![[0i32; 3]; max_voxels];
    let mut point_voxel = vec![0u32; n];
    let stats = voxelize(&flat, 4, &grid, &mut hash, &mut coords, &mut point_voxel).unwrap();
    let v = stats.voxels;
    // Dropped exactly the points outside the grid (KITTI has a few far returns).
    let outside = scan
        .iter()
        .filter(|p| !(p[0].abs() < 100.0 && p[1].abs() < 100.0 && p[2].abs() < 10.0))
        .count();
    assert_eq!(stats.out_of_range, outside);
    assert_eq!(stats.non_finite, 0);
    coords.truncate(v);

    // p2v: mean xyz per voxel (the feature is the coordinate itself).
    let mut scratch = vec![0u32; n + v + 1];
    let lists = VoxelPoints::build(&point_voxel, v, &mut scratch).unwrap();
    let mut voxel_xyz = vec![0f32; v * 3];
    let xyz: Vec<f32> = scan.iter().flat_map(|p| [p[0], p[1], p[2]]).collect();
    scatter_mean(
        &SingleThread,
        &ScatterMeanF32,
        &lists,
        &xyz,
        3,
        &mut voxel_xyz,
    )
    .unwrap();

    // Every voxel's mean lies inside its cell.
    for (c, m) in coords.iter().zip(voxel_xyz.chunks_exact(3)) {
        for a in 0..3 {
            let lo = c[a] as f32 * 0.1;
            assert!(m[a] >= lo - 1e-4 && m[a] <= lo + 0.1 + 1e-4, "{c:?} {m:?}");
        }
    }

    // v2p corners via the arena hash == via a std HashMap of the same coords.
    let map: HashMap<[i32; 3], u32> = coords
        .iter()
        .enumerate()
        .map(|(i, c)| (*c, i as u32))
        .collect();
    let std_lookup = |c: [i32; 3]| map.get(&c).copied();
    let mut t_hash = vec![TrilinearCorners::zeroed(); n];
    let mut t_std = vec![TrilinearCorners::zeroed(); n];
    trilinear_weights_f32(&Sequential(3), &xyz, 3, 0.1, v, &hash, &mut t_hash).unwrap();
    trilinear_weights_f32(&SingleThread, &xyz, 3, 0.1, v, &std_lookup, &mut t_std).unwrap();
    assert!(
        t_hash == t_std,
        "arena-hash and HashMap corner tables differ"
    );
    // Each point's own voxel is one of its corners.
    for (p, t) in t_hash.iter().enumerate() {
        if point_voxel[p] != NO_VOXEL {
            assert!(
                t.index.contains(&point_voxel[p]),
                "point {p} lost its voxel"
            );
        }
    }
    let mut back = vec![0f32; n * 3];
    trilinear_f32(&SingleThread, &t_hash, &voxel_xyz, v, 3, &mut back).unwrap();
    // Interpolated centroids stay within one voxel diagonal of the point.
    for ((p, b), pv) in xyz
        .chunks_exact(3)
        .zip(back.chunks_exact(3))
        .zip(&point_voxel)
    {
        if *pv == NO_VOXEL {
            continue;
        }
        let d2: f32 = (0..3).map(|a| (p[a] - b[a]).powi(2)).sum();
        assert!(d2.sqrt() <= 0.1 * 3f32.sqrt() + 1e-4);
    }

    // Stride 2: downsample into a second arena hash; corners at 0.2 m.
    let mut hash2 = CoordHash::in_arena(&mut arena, max_voxels).unwrap();
    let mut coarse = vec![[0i32; 3]; v];
    let mut parent = vec![0u32; v];
    let v2 = downsample2(&coords, &mut hash2, &mut coarse, &mut parent).unwrap();
    coarse.truncate(v2);
    let mut t2 = vec![TrilinearCorners::zeroed(); n];
    trilinear_weights_f32(&SingleThread, &xyz, 3, 0.2, v2, &hash2, &mut t2).unwrap();
    for (p, t) in t2.iter().enumerate() {
        if point_voxel[p] == NO_VOXEL {
            continue;
        }
        let own = parent[point_voxel[p] as usize];
        assert!(t.index.contains(&own), "point {p} lost its stride-2 voxel");
        assert!(t.index.iter().all(|&i| i == NO_VOXEL || (i as usize) < v2));
    }
    eprintln!("scan 0: {n} points, {v} voxels at 0.1 m, {v2} at 0.2 m");
}

trait Zeroed {
    fn zeroed() -> Self;
}
impl Zeroed for TrilinearCorners {
    fn zeroed() -> Self {
        TrilinearCorners {
            index: [NO_VOXEL; 8],
            weight: [0.0; 8],
        }
    }
}
