//! The firmware smoke clips (`fourd_core::engine::smoke`) and the output
//! checksums (`fourd_core::engine::checksum`): the clips are bit-for-bit
//! deterministic, follow the documented scene, fit the `tiny` config's
//! capacities (every point kept by the engine), and the checksums change
//! whenever one output (class, track id, confidence bit, layer value)
//! does. The int8 half runs `fourd firmware-expect`'s `run_smoke` on a
//! blob calibrated in the test, against a direct engine with 3 parts.

use fourd_core::config::Config;
use fourd_core::engine::checksum::{
    combine_checksums, fnv1a, output_checksum, outputs_checksum, LayerChecksum, FNV_OFFSET,
};
use fourd_core::engine::clip::{invert_rigid, mul4, rigid_pose};
use fourd_core::engine::smoke::{
    smoke_camera, smoke_camera_rgb, smoke_clip, smoke_fits, smoke_pose, smoke_scan_points,
    smoke_time, SMOKE_CLIPS, SMOKE_POINTS, SMOKE_RGB_BYTES,
};
use fourd_core::engine::{Clip, Engine, NetBackend, PointCounts, StepOutput};
use fourd_core::exec::Sequential;
use fourd_core::fixedpoint::QuantParams;
use fourd_core::graph::backend::{F32Backend, I8Backend, Observer, TensorView};
use fourd_core::model::{Model, Precision};
use fourd_core::track::StepSummary;
use fourd_core::Error;
use fourd_harness::firmware::run_smoke;
use proptest::prelude::*;

/// Frames 0..n of the smoke sequence: points and RGB.
fn frames(n: usize) -> Vec<(Vec<[f32; 4]>, Vec<u8>)> {
    (0..n)
        .map(|f| {
            let mut p = vec![[0.0f32; 4]; SMOKE_POINTS];
            assert_eq!(smoke_scan_points(f, &mut p).unwrap(), SMOKE_POINTS);
            let mut rgb = vec![0u8; SMOKE_RGB_BYTES];
            smoke_camera_rgb(f, &mut rgb).unwrap();
            (p, rgb)
        })
        .collect()
}

fn bits(p: &[[f32; 4]]) -> Vec<u32> {
    p.iter().flatten().map(|x| x.to_bits()).collect()
}

#[test]
fn smoke_points_are_deterministic_and_differ_per_frame() {
    let a = frames(SMOKE_CLIPS + 1);
    let b = frames(SMOKE_CLIPS + 1);
    for (f, (x, y)) in a.iter().zip(&b).enumerate() {
        assert_eq!(bits(&x.0), bits(&y.0), "frame {f} points");
        assert_eq!(x.1, y.1, "frame {f} rgb");
    }
    for f in 1..a.len() {
        assert_ne!(bits(&a[f].0), bits(&a[f - 1].0), "frames {f} and {}", f - 1);
        assert_ne!(a[f].1, a[f - 1].1, "rgb {f}");
    }
    // A longer buffer is written only in its first SMOKE_POINTS points.
    let mut long = vec![[7.0f32; 4]; SMOKE_POINTS + 3];
    smoke_scan_points(0, &mut long).unwrap();
    assert_eq!(bits(&long[..SMOKE_POINTS]), bits(&a[0].0));
    assert!(long[SMOKE_POINTS..].iter().flatten().all(|&x| x == 7.0));
}

/// World-frame coordinates of frame `f`'s sensor points (f64).
fn to_world(f: usize, p: &[[f32; 4]]) -> Vec<[f64; 3]> {
    let m = rigid_pose("pose", &smoke_pose(f)).unwrap();
    p.iter()
        .map(|q| {
            let (x, y, z) = (q[0] as f64, q[1] as f64, q[2] as f64);
            [0, 1, 2].map(|r| m[r][0] * x + m[r][1] * y + m[r][2] * z + m[r][3])
        })
        .collect()
}

#[test]
fn smoke_scene_is_the_documented_one() {
    for (f, (p, _)) in frames(SMOKE_CLIPS).iter().enumerate() {
        let w = to_world(f, p);
        let tol = 1e-3; // f32 rounding of coordinates below ~60 m
        for (i, (q, s)) in w.iter().zip(p).enumerate() {
            assert!((0.0..1.0).contains(&s[3]), "frame {f} point {i} intensity");
            match i % 10 {
                0..=5 => assert!(
                    q[2] > -1.75 - tol && q[2] < -1.71 + tol,
                    "ground point {i} at z {}",
                    q[2]
                ),
                k @ 6..=8 => {
                    let j = (k - 6) as f64;
                    let c = [8.0 + 5.0 * j + 0.8 * f as f64, -4.0 + 4.0 * j, -0.98];
                    let h = [2.0, 0.9, 0.75];
                    let d: Vec<f64> = (0..3).map(|a| (q[a] - c[a]).abs() / h[a]).collect();
                    // On the box surface: inside, and on one face (bottom excluded).
                    assert!(
                        d.iter().all(|&x| x <= 1.0 + tol),
                        "box {k} point {i}: {d:?}"
                    );
                    let on_face = d.iter().any(|&x| (x - 1.0).abs() < tol);
                    assert!(on_face, "box point {i} not on a face: {d:?}");
                    assert!(q[2] > c[2] - h[2] + tol || d[0] > 1.0 - tol || d[1] > 1.0 - tol);
                }
                _ => assert!((q[1] - 18.0).abs() < tol, "wall point {i} at y {}", q[1]),
            }
        }
    }
}

#[test]
fn smoke_poses_are_rigid_and_times_spaced() {
    for f in 0..16 {
        rigid_pose("smoke pose", &smoke_pose(f)).unwrap();
        assert_eq!(smoke_time(f), f as f64 * 0.1);
    }
    assert_eq!(smoke_pose(0)[0][0], 1.0);
    // One step is the (99, 20, 101) Pythagorean rotation.
    let p1 = smoke_pose(1);
    assert_eq!((p1[0][0], p1[1][0]), (99.0 / 101.0, 20.0 / 101.0));
}

#[test]
fn smoke_clips_fit_tiny_capacities() {
    let cfg = Config::tiny();
    smoke_fits(&cfg).unwrap();
    let c = &cfg.capacities;
    // A clip holds two scans: voxels and projections never exceed points.
    assert!(SMOKE_POINTS <= c.max_points);
    for (s, &v) in c.max_voxels.iter().enumerate() {
        assert!(2 * SMOKE_POINTS <= v, "stride {s}: {v} voxels");
    }
    assert!(2 * SMOKE_POINTS <= c.max_projections);
    let fr = frames(SMOKE_CLIPS);
    for k in 0..SMOKE_CLIPS {
        // Both scans in scan k's frame: inside the range (none dropped).
        let inv = invert_rigid(&rigid_pose("pose", &smoke_pose(k)).unwrap());
        for (f, (pts, _)) in fr.iter().enumerate().take(k + 1).skip(k.saturating_sub(1)) {
            let to_k = mul4(&inv, &rigid_pose("pose", &smoke_pose(f)).unwrap());
            for p in pts {
                assert!(p.iter().all(|x| x.is_finite()));
                let q: Vec<f64> = (0..3)
                    .map(|r| (0..3).map(|a| to_k[r][a] * p[a] as f64).sum::<f64>() + to_k[r][3])
                    .collect();
                let r = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
                assert!(
                    r < cfg.max_range as f64 - 1.0,
                    "clip {k} scan {f}: range {r}"
                );
            }
        }
    }
    // Another image size does not fit.
    assert!(matches!(
        smoke_fits(&Config::embedded()),
        Err(Error::ShapeMismatch {
            what: "smoke.camera.width",
            ..
        })
    ));
}

#[test]
fn smoke_buffers_are_checked() {
    let mut short = vec![[0.0f32; 4]; SMOKE_POINTS - 1];
    assert!(matches!(
        smoke_scan_points(0, &mut short),
        Err(Error::CapacityExceeded {
            what: "smoke.points",
            ..
        })
    ));
    assert!(
        short.iter().flatten().all(|&x| x == 0.0),
        "written on error"
    );
    let mut rgb = vec![0u8; SMOKE_RGB_BYTES + 1];
    assert!(matches!(
        smoke_camera_rgb(0, &mut rgb),
        Err(Error::ShapeMismatch {
            what: "smoke.rgb",
            ..
        })
    ));
    let ok = vec![[0.0f32; 4]; SMOKE_POINTS];
    assert!(
        smoke_clip(0, &ok, &short, &[]).is_ok(),
        "clip 0 has no previous"
    );
    assert!(smoke_clip(1, &ok, &short, &[]).is_err());
    assert!(smoke_clip(1, &short, &ok, &[]).is_err());
}

/// The reference FNV-1a 32 (one byte at a time).
fn fnv_ref(bytes: &[u8]) -> u32 {
    let mut h: u32 = 2_166_136_261;
    for &b in bytes {
        h = (h ^ u32::from(b)).wrapping_mul(16_777_619);
    }
    h
}

#[test]
fn checksum_known_vectors_and_layout() {
    // Published FNV-1a 32 test vectors.
    assert_eq!(fnv1a(FNV_OFFSET, b""), 0x811c_9dc5);
    assert_eq!(fnv1a(FNV_OFFSET, b"a"), 0xe40c_292c);
    assert_eq!(fnv1a(FNV_OFFSET, b"foobar"), 0xbf9c_f968);
    // The documented byte layout: count, classes, ids, confidence bits.
    let (c, t, x) = ([3u16, 0xffff], [0u32, 7], [0.25f32, 1.0]);
    let mut bytes = 2u32.to_le_bytes().to_vec();
    c.iter().for_each(|v| bytes.extend(v.to_le_bytes()));
    t.iter().for_each(|v| bytes.extend(v.to_le_bytes()));
    x.iter()
        .for_each(|v| bytes.extend(v.to_bits().to_le_bytes()));
    assert_eq!(outputs_checksum(&c, &t, &x), fnv_ref(&bytes));
    assert_eq!(outputs_checksum(&[], &[], &[]), fnv_ref(&[0; 4]));
    let sums = [0xdead_beefu32, 1];
    let mut b = sums[0].to_le_bytes().to_vec();
    b.extend(sums[1].to_le_bytes());
    assert_eq!(combine_checksums(&sums), fnv_ref(&b));
    assert_ne!(
        combine_checksums(&sums),
        combine_checksums(&[1, 0xdead_beef])
    );
}

fn step_output<'a>(c: &'a [u16], t: &'a [u32], x: &'a [f32]) -> StepOutput<'a> {
    StepOutput {
        class: c,
        track_id: t,
        confidence: x,
        points: PointCounts::default(),
        tracking: StepSummary {
            matched: 0,
            new: 0,
            expired: 0,
            tracks: 0,
        },
        frame: 0,
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(128))]

    /// Changing any one output (a class, a track id, one confidence bit)
    /// changes the checksum; `output_checksum` hashes the output's slices.
    #[test]
    fn checksum_changes_when_one_output_changes(
        c in prop::collection::vec(any::<u16>(), 1..64),
        seed in any::<u32>(),
        pick in any::<prop::sample::Index>(),
        field in 0usize..3,
        flip in 0u32..32,
    ) {
        let n = c.len();
        let t: Vec<u32> = (0..n as u32).map(|i| i.wrapping_mul(seed)).collect();
        let x: Vec<f32> = (0..n).map(|i| (i as f32 + 0.5) / n as f32).collect();
        let base = outputs_checksum(&c, &t, &x);
        prop_assert_eq!(output_checksum(&step_output(&c, &t, &x)), base);
        let i = pick.index(n);
        let (mut c2, mut t2, mut x2) = (c.clone(), t.clone(), x.clone());
        match field {
            0 => c2[i] ^= 1 << (flip % 16),
            1 => t2[i] ^= 1 << flip,
            _ => x2[i] = f32::from_bits(x2[i].to_bits() ^ (1 << flip)),
        }
        // One bit flipped = one input byte changed: FNV-1a's step
        // `(h ^ b) * p` (p odd) maps distinct bytes to distinct states and
        // every later step is a bijection of the state, so the result
        // must differ (no collision is possible for one changed byte).
        prop_assert_ne!(outputs_checksum(&c2, &t2, &x2), base);
    }
}

#[test]
fn layer_checksum_sees_names_shapes_values_and_params() {
    let p = QuantParams {
        scale: 0.5,
        zero_point: 3,
    };
    let run = |name: &str, d: &[i8], shape: &[usize], p: QuantParams, f: &[f32]| {
        let mut o = LayerChecksum::new();
        o.observe(
            name,
            TensorView::I8 {
                data: d,
                params: p,
                shape,
            },
        );
        o.observe("f", TensorView::F32 { data: f, shape });
        (o.hash, o.layers)
    };
    let base = run("a.b", &[1, -2], &[2], p, &[0.5, -1.0]);
    assert_eq!(base.1, 2);
    for other in [
        run("a.c", &[1, -2], &[2], p, &[0.5, -1.0]),
        run("a.b", &[1, -3], &[2], p, &[0.5, -1.0]),
        run("a.b", &[1, -2], &[1, 2], p, &[0.5, -1.0]),
        run(
            "a.b",
            &[1, -2],
            &[2],
            QuantParams { zero_point: 4, ..p },
            &[0.5, -1.0],
        ),
        run(
            "a.b",
            &[1, -2],
            &[2],
            QuantParams { scale: 0.25, ..p },
            &[0.5, -1.0],
        ),
        run("a.b", &[1, -2], &[2], p, &[0.5, -0.999_999_9]),
    ] {
        assert_ne!(other.0, base.0);
    }
}

/// Runs the smoke clips through a fresh engine of `B` with `parts` parts:
/// per clip the output checksum, the layer checksum and the point counts.
fn run_engine<B: NetBackend>(model: &Model<'_>, parts: usize) -> Vec<(u32, u32, PointCounts)> {
    let cfg = *model.config();
    let mut buf = vec![0u8; Engine::<B>::arena_bytes_for(&cfg, parts) + 64];
    let mut eng = Engine::<B>::with_parts(model, &mut buf, parts).unwrap();
    let fr = frames(SMOKE_CLIPS);
    let mut out = Vec::new();
    for k in 0..SMOKE_CLIPS {
        let cams = [smoke_camera(&fr[k].1)];
        let prev = &fr[k.saturating_sub(1)].0;
        let clip: Clip<'_> = smoke_clip(k, &fr[k].0, prev, &cams).unwrap();
        let mut obs = LayerChecksum::new();
        let o = eng
            .step_observed(&clip, &Sequential(parts), &mut obs)
            .unwrap();
        out.push((output_checksum(&o), obs.hash, o.points));
    }
    out
}

#[test]
fn smoke_clips_run_on_the_engine_deterministically() {
    let cfg = Config::tiny();
    let float = fourd_quant::seeded_engine_model(&cfg, 1).unwrap();
    let fm = Model::new(cfg, Precision::F32, &float).unwrap();
    let f1 = run_engine::<F32Backend>(&fm, 1);
    assert_eq!(f1, run_engine::<F32Backend>(&fm, 1), "f32 rerun");
    assert_eq!(f1, run_engine::<F32Backend>(&fm, 3), "f32 3 parts");
    for (k, (_, _, p)) in f1.iter().enumerate() {
        let want = if k == 0 {
            [SMOKE_POINTS, 0]
        } else {
            [SMOKE_POINTS; 2]
        };
        assert_eq!(p.input, want, "clip {k}");
        assert_eq!(p.kept, want, "clip {k}: points dropped");
    }

    // int8: the blob path of `fourd firmware-expect` vs a 3-part engine.
    let fr = frames(SMOKE_CLIPS);
    let cams: Vec<_> = fr.iter().map(|f| [smoke_camera(&f.1)]).collect();
    let clips: Vec<Clip<'_>> = (0..SMOKE_CLIPS)
        .map(|k| smoke_clip(k, &fr[k].0, &fr[k.saturating_sub(1)].0, &cams[k]).unwrap())
        .collect();
    let ranges = fourd_quant::calibrate_engine(&cfg, &float, &clips, &Sequential(2)).unwrap();
    let (int8, _) = fourd_quant::quantise_engine_model(&cfg, &float, &ranges).unwrap();
    let blob = fourd_quant::write_blob(&cfg, Precision::Int8, &int8).unwrap();
    let host = run_smoke(&blob, &cfg, "test blob").unwrap();
    assert_eq!(host, run_smoke(&blob, &cfg, "test blob").unwrap());
    let im = Model::new(cfg, Precision::Int8, &int8).unwrap();
    let i3 = run_engine::<I8Backend>(&im, 3);
    let sums: Vec<u32> = i3.iter().map(|r| r.0).collect();
    let layers: Vec<u32> = i3.iter().map(|r| r.1).collect();
    assert_eq!(host.clips, sums, "firmware-expect vs 3-part int8 engine");
    assert_eq!(host.layers.iter().map(|l| l.0).collect::<Vec<_>>(), layers);
    assert_eq!(host.combined, combine_checksums(&sums));
    assert!(host.layers.iter().all(|l| l.1 > 100), "{:?}", host.layers);
    let lines = host.checksum_lines();
    assert_eq!(lines.lines().count(), 2 * SMOKE_CLIPS + 1);
    assert!(lines.ends_with(&format!("checksum combined: {:#010x}", host.combined)));

    // A blob for another config is refused with the field named.
    let kitti = cfg.with_classes(fourd_core::config::ClassSet::SemanticKitti);
    let e = run_smoke(&blob, &kitti, "test blob").unwrap_err();
    assert!(e.contains("config.classes"), "{e}");
    let e = run_smoke(&blob[..100], &cfg, "short blob").unwrap_err();
    assert!(e.starts_with("short blob: not a valid model blob"), "{e}");
}
