//! Simulated drives as files (issue 12, part 1): `fourd sim`'s
//! SemanticKITTI sequence folders read back bit-exactly by the harness's
//! reader (points, labels, poses to f32 rounding, camera intrinsics and
//! extrinsics, images); the HDL-64E-like sensor's rings, elevations and
//! range; its SemanticKITTI labels through the real learning map; every
//! class in both class sets; bad folders give errors naming the file; and
//! `fourd eval --semantickitti` takes a written drive with its cameras.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use fourd_core::config::ClassSet;
use fourd_harness::data::{read_kitti_drive, read_kitti_sequence, read_sim_json, DriveRead};
use fourd_harness::eval::sources::read_semantickitti_with;
use fourd_harness::labels::{read_labels, semantic};
use fourd_harness::metrics::classes as devkit;
use fourd_harness::sim::files::{relative_lidar_pose, write_drive};
use fourd_harness::sim::{classes, LidarModel, SimConfig, Simulator};

/// A fresh empty folder under the target dir (tests never write the repo).
fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fourd_sim_files_{}_{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn write(cfg: &SimConfig, dir: &Path) {
    write_drive(cfg, dir, 2, &indicatif::ProgressBar::hidden()).unwrap();
}

fn small(lidar: LidarModel, seed: u64, frames: usize, cameras: usize) -> SimConfig {
    SimConfig {
        seed,
        frames,
        cameras,
        image: (96, 64),
        ..SimConfig::with_lidar(lidar)
    }
}

/// Every frame, with up to `max_cameras` cameras resized to `image`.
fn cameras(image: Option<(u32, u32)>, max_cameras: usize) -> DriveRead {
    DriveRead {
        frames: None,
        image,
        max_cameras,
    }
}

#[test]
fn write_then_read_is_bit_exact() {
    for lidar in [LidarModel::Hdl32, LidarModel::Hdl64] {
        let cfg = small(lidar, 3, 3, 2);
        let dir = tmp(&format!("roundtrip_{}", lidar.name()));
        write(&cfg, &dir);
        let sim = Simulator::new(&cfg).unwrap();
        let meta = read_sim_json(&dir).unwrap().unwrap();
        assert_eq!(meta.classes, lidar.class_set());
        assert_eq!((meta.seed, meta.frames, meta.cameras), (3, 3, 2));
        assert_eq!(meta.lidar, lidar.name());
        assert_eq!(meta.image, (96, 64));
        assert_eq!(meta.frame_dt, lidar.frame_dt());
        let drive = read_kitti_drive(&dir, cameras(None, 6)).unwrap();
        assert_eq!(drive.set, lidar.class_set());
        assert_eq!(drive.scans.len(), 3);
        for k in 0..3 {
            let f = sim.frame(k).unwrap();
            let (s, cams) = (&drive.scans[k], &drive.cameras[k]);
            // Points and labels: binary, bit-exact.
            let bits =
                |p: &[[f32; 4]]| -> Vec<u32> { p.iter().flatten().map(|x| x.to_bits()).collect() };
            assert_eq!(bits(&s.points), bits(&f.scan.points));
            let labels = read_labels(&dir.join(format!("labels/{k:06}.label"))).unwrap();
            assert_eq!(labels, f.labels);
            // Times: shortest round-trip decimals, bit-exact.
            assert_eq!(s.time.to_bits(), f.scan.time.to_bits());
            // Poses: Tr^-1 P Tr in f64 from bit-exact P and Tr, then f32:
            // the relative pose to 1 f32 ulp (f64 rounding can only flip a
            // value sitting on an f32 rounding boundary).
            let want = relative_lidar_pose(&sim, k);
            for (i, (grow, wrow)) in s.pose.iter().zip(&want).enumerate() {
                for (j, (&got, &w)) in grow.iter().zip(wrow).enumerate() {
                    let w = w as f32;
                    let ulp = (got.to_bits() as i64 - w.to_bits() as i64).abs();
                    assert!(
                        ulp <= 1 || (got - w).abs() < 1e-12,
                        "{} frame {k} pose[{i}][{j}]: {got} vs {w}",
                        lidar.name()
                    );
                }
            }
            // Cameras: intrinsics and extrinsics bit-exact, pixels exact
            // (PNG), names in rig order.
            assert_eq!(cams.len(), 2);
            for (c, g) in cams.iter().zip(&f.cameras) {
                assert_eq!(c.name, g.name);
                assert_eq!((c.width, c.height), (96, 64));
                assert_eq!(
                    c.intrinsic.map(|r| r.map(f32::to_bits)),
                    g.intrinsic.map(|r| r.map(f32::to_bits))
                );
                assert_eq!(
                    c.lidar_to_camera.map(|r| r.map(f32::to_bits)),
                    g.lidar_to_camera.map(|r| r.map(f32::to_bits))
                );
                assert_eq!(c.rgb, g.rgb);
            }
        }
        // Frame 0 is the world origin (KITTI's P_0 = I).
        for (i, row) in drive.scans[0].pose.iter().enumerate() {
            for (j, &x) in row.iter().enumerate() {
                assert!((x - (i == j) as u8 as f32).abs() < 1e-6);
            }
        }
        // The LiDAR-only reader gives the same scans.
        let scans = read_kitti_sequence(&dir, Some(2)).unwrap();
        assert_eq!(scans.len(), 2);
        assert_eq!(scans[1].points, drive.scans[1].points);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

#[test]
fn the_reader_takes_real_kitti_style_camera_calibration() {
    // Real KITTI: P2 = K [I | t] and no Tr2, so lidar->camera 2 is
    // [I | K^-1 t] Tr. The shared sequence's calib.txt with a written
    // image_2 frame.
    let real = fourd_testkit::data::data_dir().join("semantickitti/sequences/00");
    let dir = tmp("real_calib");
    std::fs::create_dir_all(dir.join("velodyne")).unwrap();
    std::fs::create_dir_all(dir.join("image_2")).unwrap();
    for f in ["calib.txt", "poses.txt", "times.txt"] {
        std::fs::copy(real.join(f), dir.join(f)).unwrap();
    }
    std::fs::copy(
        real.join("velodyne/000000.bin"),
        dir.join("velodyne/000000.bin"),
    )
    .unwrap();
    image::save_buffer(
        dir.join("image_2/000000.png"),
        &vec![128u8; 124 * 38 * 3],
        124,
        38,
        image::ExtendedColorType::Rgb8,
    )
    .unwrap();
    let d = read_kitti_drive(&dir, cameras(None, 6)).unwrap();
    assert!(d.sim.is_none() && d.set == ClassSet::SemanticKitti);
    let c = &d.cameras[0][0];
    assert_eq!(c.name, "image_2");
    let p2: [f64; 12] = [
        7.188560e+02,
        0.0,
        6.071928e+02,
        4.538225e+01,
        0.0,
        7.188560e+02,
        1.852157e+02,
        -1.130887e-01,
        0.0,
        0.0,
        1.0,
        3.779761e-03,
    ];
    let tr: [f64; 12] = [
        4.276802385584e-04,
        -9.999672484946e-01,
        -8.084491683471e-03,
        -1.198459927713e-02,
        -7.210626507497e-03,
        8.081198471645e-03,
        -9.999413164504e-01,
        -5.403984729748e-02,
        9.999738645903e-01,
        4.859485810390e-04,
        -7.206933692422e-03,
        -2.921968648686e-01,
    ];
    assert_eq!(c.intrinsic[0][0], p2[0] as f32);
    assert_eq!(c.intrinsic[1][2], p2[6] as f32);
    // K^-1 t for an upper-triangular K with zero skew.
    let tz = p2[11];
    let ty = (p2[7] - p2[6] * tz) / p2[5];
    let tx = (p2[3] - p2[2] * tz) / p2[0];
    for (i, t) in [tx, ty, tz].into_iter().enumerate() {
        for j in 0..3 {
            assert_eq!(c.lidar_to_camera[i][j], tr[4 * i + j] as f32);
        }
        let want = (tr[4 * i + 3] + t) as f32;
        assert!((c.lidar_to_camera[i][3] - want).abs() < 1e-6, "row {i}");
    }
    // Camera 2 is 6 cm left of camera 0.
    assert!((tx - 0.0599).abs() < 1e-4, "{tx}");
    // Resized to the engine's size, intrinsics scaled per axis.
    let d = read_kitti_drive(&dir, cameras(Some((62, 19)), 6)).unwrap();
    let c = &d.cameras[0][0];
    assert_eq!((c.width, c.height, c.rgb.len()), (62, 19, 62 * 19 * 3));
    assert_eq!(c.intrinsic[0][0], (p2[0] * 0.5) as f32);
    assert_eq!(c.intrinsic[1][1], (p2[5] * 0.5) as f32);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn hdl64_has_64_rings_its_elevations_and_120_m() {
    let cfg = SimConfig {
        frames: 1,
        cameras: 0,
        ..SimConfig::with_lidar(LidarModel::Hdl64)
    };
    assert_eq!(
        (cfg.azimuth_steps, cfg.max_range, cfg.frame_dt),
        (2083, 120.0, 0.1)
    );
    let f = Simulator::new(&cfg).unwrap().frame(0).unwrap();
    let pts = &f.scan.points;
    // KITTI scans hold ~120k points; most of the 133k rays return.
    assert!(
        pts.len() > 90_000 && pts.len() <= 64 * 2083,
        "{}",
        pts.len()
    );
    let step = (2.0 + 24.9) / 63.0;
    let (mut rings, mut far) = (BTreeSet::new(), 0usize);
    let mut max_r = 0f64;
    for p in pts {
        let (x, y, z) = (p[0] as f64, p[1] as f64, p[2] as f64);
        let r = (x * x + y * y + z * z).sqrt();
        max_r = max_r.max(r);
        far += (r > 70.0) as usize;
        let el = z.atan2(x.hypot(y)).to_degrees();
        // Range noise moves a point along its ray only: the elevation is
        // the beam's, to f32 rounding.
        let ring = (el + 24.9) / step;
        assert!(
            (ring - ring.round()).abs() < 0.01,
            "elevation {el} between rings"
        );
        assert!((-24.9 - 1e-3..=2.0 + 1e-3).contains(&el), "elevation {el}");
        rings.insert(ring.round() as i64);
    }
    assert!(max_r <= 120.0 + 1e-3, "{max_r}");
    // Returns beyond the HDL-32E's 70 m: the 120 m sensor sees farther.
    assert!(far > 100, "{far} points beyond 70 m");
    // Every ring returns something (the upper ones hit buildings).
    assert_eq!(rings.len(), 64, "{rings:?}");
    // KITTI velodyne frame: the ground is 1.73 m below the sensor, and
    // +x is forward (the ego lane ahead is road).
    let ground: Vec<f64> = pts
        .iter()
        .zip(&f.labels)
        .filter(|(_, &l)| semantic(l) == classes::kitti::ROAD)
        .map(|(p, _)| p[2] as f64)
        .collect();
    let mean = ground.iter().sum::<f64>() / ground.len() as f64;
    assert!((mean + 1.73).abs() < 0.02, "road at z {mean}");
    let ahead_road = pts
        .iter()
        .zip(&f.labels)
        .filter(|(p, &l)| {
            p[0] > 5.0 && p[0] < 15.0 && p[1].abs() < 1.0 && semantic(l) == classes::kitti::ROAD
        })
        .count();
    assert!(ahead_road > 200, "{ahead_road}");
}

#[test]
fn hdl64_labels_are_raw_semantickitti_through_the_learning_map() {
    let cfg = SimConfig {
        seed: 2,
        frames: 4,
        cameras: 0,
        ..SimConfig::with_lidar(LidarModel::Hdl64)
    };
    let sim = Simulator::new(&cfg).unwrap();
    let set = ClassSet::SemanticKitti;
    let mut seen = BTreeSet::new();
    let mut ego = 0usize;
    for k in 0..cfg.frames {
        let f = sim.frame(k).unwrap();
        for &l in &f.labels {
            let raw = semantic(l);
            // Every raw id is in the real learning map (no silent 0).
            let id = devkit::class_id(set, raw)
                .unwrap_or_else(|| panic!("raw id {raw} not in semantic-kitti.yaml"));
            // Instances on KITTI things only.
            assert_eq!(
                devkit::is_thing(set, id),
                fourd_harness::labels::instance(l) != 0,
                "raw {raw}"
            );
            ego += (raw == 0) as usize;
            seen.insert(id);
        }
    }
    assert!(ego > 0, "no ego-body returns");
    // Every learning class but the rider-less bicycle (never simulated).
    let names: Vec<&str> = (1..=19u16)
        .filter(|id| !seen.contains(id))
        .map(|id| devkit::class_name(set, id))
        .collect();
    assert_eq!(names, ["bicycle"], "learning classes missing");
}

#[test]
fn every_class_in_a_written_hdl32_drive_and_ego_is_label_0() {
    let cfg = small(LidarModel::Hdl32, 9, 8, 0);
    let dir = tmp("classes32");
    write(&cfg, &dir);
    let seq = read_semantickitti_with(&dir, DriveRead::lidar(None)).unwrap();
    assert_eq!(seq.set, ClassSet::NuScenes);
    let gt = seq.gt.as_ref().unwrap();
    let mut seen = BTreeSet::new();
    for (s, g) in seq.scans.iter().zip(gt) {
        for (p, &l) in s.points.iter().zip(g) {
            seen.insert(semantic(l));
            // Ego returns: label 0, within the car's footprint under the
            // sensor (LIDAR_TOP frame: x right, y forward).
            if semantic(l) == 0 {
                assert!(
                    p[0].abs() < 1.1 && p[1] > -2.1 && p[1] < 3.0 && p[2] < 0.0,
                    "{p:?}"
                );
                assert_eq!(l, 0);
            }
        }
    }
    assert_eq!(seen, (0..=16u16).collect::<BTreeSet<_>>());
    std::fs::remove_dir_all(&dir).unwrap();
}

fn expect_err(dir: &Path, needle: &str) {
    let e = read_semantickitti_with(dir, cameras(Some((96, 64)), 6)).unwrap_err();
    assert!(e.contains(needle), "{e:?} does not name {needle:?}");
}

#[test]
fn bad_folders_give_errors_naming_the_file() {
    let cfg = small(LidarModel::Hdl32, 4, 2, 1);
    let good = tmp("bad_base");
    write(&cfg, &good);
    let copy = |name: &str| {
        let d = tmp(name);
        copy_dir(&good, &d);
        d
    };
    // Truncated scan.
    let d = copy("bad_bin");
    let bin = d.join("velodyne/000001.bin");
    let b = std::fs::read(&bin).unwrap();
    std::fs::write(&bin, &b[..b.len() - 3]).unwrap();
    expect_err(&d, "velodyne/000001.bin");
    // Labels of another length.
    let d = copy("bad_label");
    let lab = d.join("labels/000000.label");
    let b = std::fs::read(&lab).unwrap();
    std::fs::write(&lab, &b[..b.len() - 4]).unwrap();
    expect_err(&d, "labels/000000.label");
    // A calib row of 11 values, and a missing camera row.
    let d = copy("bad_calib");
    let c = std::fs::read_to_string(d.join("calib.txt")).unwrap();
    let broken: String = c
        .lines()
        .map(|l| {
            if l.starts_with("Tr2:") {
                l.rsplit_once(' ').unwrap().0.to_string()
            } else {
                l.to_string()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(d.join("calib.txt"), broken).unwrap();
    expect_err(&d, "calib.txt line 3: Tr2 has 11 values");
    let no_p2: String = c
        .lines()
        .filter(|l| !l.starts_with("P2:"))
        .map(|l| format!("{l}\n"))
        .collect();
    std::fs::write(d.join("calib.txt"), no_p2).unwrap();
    expect_err(&d, "no P2 line");
    // A missing image, and a missing camera folder sim.json promises.
    let d = copy("bad_image");
    std::fs::remove_file(d.join("image_2/000001.png")).unwrap();
    expect_err(&d, "image_2/000001.png");
    std::fs::remove_dir_all(d.join("image_2")).unwrap();
    expect_err(&d, "image_2: missing");
    // sim.json: an unknown format or class set, a missing frame.
    let d = copy("bad_json");
    let j = std::fs::read_to_string(d.join("sim.json")).unwrap();
    std::fs::write(d.join("sim.json"), j.replace("fourd-sim/1", "fourd-sim/9")).unwrap();
    expect_err(&d, "sim.json: format");
    std::fs::write(d.join("sim.json"), j.replace("\"nuscenes\"", "\"waymo\"")).unwrap();
    expect_err(&d, "sim.json: unknown dataset");
    std::fs::write(d.join("sim.json"), "{not json").unwrap();
    expect_err(&d, "sim.json");
    std::fs::write(d.join("sim.json"), &j).unwrap();
    std::fs::remove_file(d.join("velodyne/000001.bin")).unwrap();
    expect_err(&d, "velodyne/000001.bin: missing (sim.json says 2 frames)");
    // A bad pose row and time.
    let d = copy("bad_pose");
    std::fs::write(d.join("poses.txt"), "1 0 0\n").unwrap();
    expect_err(&d, "poses.txt line 1: 3 values");
    std::fs::copy(good.join("poses.txt"), d.join("poses.txt")).unwrap();
    std::fs::write(d.join("times.txt"), "0\nsoon\n").unwrap();
    expect_err(&d, "times.txt line 2");
    // The writer refuses a non-empty folder and bad configs.
    let e = write_drive(&cfg, &good, 1, &indicatif::ProgressBar::hidden()).unwrap_err();
    assert!(e.contains("not an empty folder"), "{e}");
    let e = write_drive(
        &SimConfig {
            cameras: 7,
            ..cfg.clone()
        },
        &tmp("never"),
        1,
        &indicatif::ProgressBar::hidden(),
    )
    .unwrap_err();
    assert!(e.contains("cameras"), "{e}");
    for name in [
        "bad_bin",
        "bad_label",
        "bad_calib",
        "bad_image",
        "bad_json",
        "bad_pose",
        "bad_base",
    ] {
        let _ = std::fs::remove_dir_all(tmp(name));
    }
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let p = e.path();
        if p.is_dir() {
            copy_dir(&p, &to.join(e.file_name()));
        } else {
            std::fs::copy(&p, to.join(e.file_name())).unwrap();
        }
    }
}

#[test]
fn the_written_drive_is_independent_of_the_thread_count() {
    let cfg = small(LidarModel::Hdl32, 5, 3, 1);
    let (a, b) = (tmp("threads1"), tmp("threads3"));
    write_drive(&cfg, &a, 1, &indicatif::ProgressBar::hidden()).unwrap();
    write_drive(&cfg, &b, 3, &indicatif::ProgressBar::hidden()).unwrap();
    for f in [
        "sim.json",
        "calib.txt",
        "poses.txt",
        "times.txt",
        "velodyne/000002.bin",
        "labels/000001.label",
        "image_2/000002.png",
    ] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f}"
        );
    }
    std::fs::remove_dir_all(&a).unwrap();
    std::fs::remove_dir_all(&b).unwrap();
}

#[test]
fn fourd_eval_takes_a_written_drive_with_its_cameras_and_classes() {
    use fourd_harness::cmd::eval::{eval, EvalArgs};
    // The tiny preset: one 64 x 48 camera, nuScenes classes.
    let cfg = SimConfig {
        image: (64, 48),
        ..small(LidarModel::Hdl32, 6, 2, 1)
    };
    let dir = tmp("eval_drive");
    write(&cfg, &dir);
    let out = tmp("eval_out");
    let mut args = EvalArgs::new(out.clone());
    args.source.semantickitti = Some(dir.clone());
    args.config = Some("tiny".into());
    let (_, json, _) = eval(&args, false).unwrap();
    let src = json["source"].as_str().unwrap_or_default().to_string();
    assert!(
        src.contains("simulated hdl32 drive") && src.contains("1 camera(s)"),
        "{src}"
    );
    // The drive's class set (nuScenes, from sim.json) for the model and
    // the ground truth: metrics against it were computed.
    assert_eq!(json["config"]["classes"], "nuscenes");
    assert_eq!(json["ground_truth"], true);
    assert!(json["metrics"]["float"].is_object(), "{}", json["metrics"]);
    assert_eq!(json["frames"], 2);
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_dir_all(&out).unwrap();
}
