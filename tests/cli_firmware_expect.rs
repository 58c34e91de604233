//! `fourd firmware-expect --isa` as the CLI runs it (the real clap
//! definitions and the command's `run`): every ISA this machine has prints
//! the same checksum lines as the default (the compiled ISA, what the
//! firmware runs) on a blob calibrated in the test; an ISA the machine
//! lacks prints "skipped" here and must be refused naming it; an unknown
//! name is refused naming it and the known ones.

use fourd_core::config::Config;
use fourd_core::engine::smoke::{
    smoke_camera, smoke_camera_rgb, smoke_clip, smoke_scan_points, SMOKE_CLIPS, SMOKE_POINTS,
    SMOKE_RGB_BYTES,
};
use fourd_core::engine::Clip;
use fourd_core::exec::Sequential;
use fourd_core::isa::{Isa, IsaKind};
use fourd_core::model::Precision;
use fourd_harness::cmd::firmware_expect::{run, FirmwareExpectArgs};
use fourd_harness::cmd::parse_args;

/// A `tiny` int8 blob calibrated on the smoke clips (as the firmware's is
/// on real scans), written to a temporary file.
fn blob_file() -> std::path::PathBuf {
    let cfg = Config::tiny();
    let float = fourd_quant::seeded_engine_model(&cfg, 1).unwrap();
    let frames: Vec<_> = (0..SMOKE_CLIPS)
        .map(|k| {
            let mut p = vec![[0.0f32; 4]; SMOKE_POINTS];
            smoke_scan_points(k, &mut p).unwrap();
            let mut rgb = vec![0u8; SMOKE_RGB_BYTES];
            smoke_camera_rgb(k, &mut rgb).unwrap();
            (p, rgb)
        })
        .collect();
    let cams: Vec<_> = frames.iter().map(|f| [smoke_camera(&f.1)]).collect();
    let clips: Vec<Clip<'_>> = (0..SMOKE_CLIPS)
        .map(|k| smoke_clip(k, &frames[k].0, &frames[k.saturating_sub(1)].0, &cams[k]).unwrap())
        .collect();
    let ranges = fourd_quant::calibrate_engine(&cfg, &float, &clips, &Sequential(2)).unwrap();
    let (int8, _) = fourd_quant::quantise_engine_model(&cfg, &float, &ranges).unwrap();
    let blob = fourd_quant::write_blob(&cfg, Precision::Int8, &int8).unwrap();
    let dir = std::env::temp_dir().join(format!("fourd-cli-fw-expect-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("tiny.fdm");
    std::fs::write(&path, blob).unwrap();
    path
}

fn expect(blob: &str, extra: &[&str]) -> Result<String, String> {
    let mut argv = vec!["--blob", blob];
    argv.extend_from_slice(extra);
    run(&parse_args::<FirmwareExpectArgs>("firmware-expect", &argv)?)
}

#[test]
fn every_isa_prints_the_same_lines_and_missing_ones_are_refused() {
    let path = blob_file();
    let blob = path.to_str().unwrap();
    let default = expect(blob, &[]).unwrap();
    assert_eq!(
        default.lines().count(),
        1 + 2 * SMOKE_CLIPS + 1,
        "{default}"
    );
    assert!(default.contains("checksum combined: 0x"), "{default}");
    let scalar = expect(blob, &["--isa", "scalar"]).unwrap();
    assert_eq!(scalar, default, "scalar vs the compiled ISA");
    assert_eq!(
        expect(blob, &["--isa", "native"]).unwrap(),
        default,
        "native"
    );
    for kind in IsaKind::ALL {
        let name = kind.name();
        let got = expect(blob, &["--isa", name]);
        if Isa::available(kind).is_some() {
            assert_eq!(got.unwrap(), default, "--isa {name}");
        } else {
            println!("--isa {name}: skipped (this CPU lacks it)");
            let e = got.expect_err(&format!("--isa {name} should be refused"));
            assert!(e.contains("--isa") && e.contains(name), "{e}");
        }
    }
    let e = expect(blob, &["--isa", "avx1024"]).unwrap_err();
    for want in ["--isa", "avx1024", "neon-dot", "native"] {
        assert!(e.contains(want), "{want} not in {e}");
    }
    std::fs::remove_dir_all(path.parent().unwrap()).ok();
}
