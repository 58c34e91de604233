//! `fourd trace` (fourd_harness::trace): a tiny simulated trace of 2 steps
//! round-trips through the safetensors file: every layer a plain observed
//! run of the same clips sees is there (the `#k` suffix for repeats), with
//! its element count and values, in the metadata's order; the inputs are
//! the clips'; the outputs equal a plain `step` run's. Bad arguments name
//! what is wrong.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::HashMap;
use std::path::PathBuf;

use fourd_core::engine::Engine;
use fourd_core::exec::SingleThread;
use fourd_core::graph::backend::{F32Backend, Observer, TensorView};
use fourd_core::model::{Model, Precision};
use fourd_harness::clips::{camera_inputs, CalibData};
use fourd_harness::cmd::trace::{
    parse as parse_trace_args, run as run_trace, trace_inputs, TraceArgs,
};
use fourd_harness::trace::{record_trace, write_trace, TRACE_FORMAT};
use fourd_testkit::data::data_dir;
use safetensors::tensor::{Dtype, SafeTensors};

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("fourd-trace-{}-{name}", std::process::id()))
}

/// Every observed layer of one step: (name, values), in order.
#[derive(Default)]
struct All(Vec<(String, Vec<f32>)>);

impl Observer for All {
    fn observe(&mut self, name: &str, t: TensorView<'_>) {
        let v = (0..t.len()).map(|i| t.real(i).unwrap()).collect();
        self.0.push((name.to_string(), v));
    }
}

fn f32s(b: &[u8]) -> Vec<f32> {
    b.chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

fn i64s(b: &[u8]) -> Vec<i64> {
    b.chunks_exact(8)
        .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

fn f64s(b: &[u8]) -> Vec<f64> {
    b.chunks_exact(8)
        .map(|c| f64::from_le_bytes(c.try_into().unwrap()))
        .collect()
}

#[test]
fn tiny_sim_trace_round_trips() {
    let out = tmp("tiny_sim.safetensors");
    let args = parse_trace_args(&[
        "--config",
        "tiny",
        "--sim",
        "7",
        "--frames",
        "2",
        "--seed",
        "3",
        "--out",
        out.to_str().unwrap(),
    ])
    .unwrap();
    let inputs = trace_inputs(&args).unwrap();
    let trace = record_trace(&inputs, false).unwrap();
    write_trace(&trace, &out).unwrap();
    let bytes = std::fs::read(&out).unwrap();
    let _ = std::fs::remove_file(&out);
    // Byte-stable: the metadata keys are written sorted (the crate's
    // HashMap order would vary between writes).
    for _ in 0..3 {
        write_trace(&trace, &out).unwrap();
        assert!(
            std::fs::read(&out).unwrap() == bytes,
            "trace bytes differ between writes"
        );
    }
    let _ = std::fs::remove_file(&out);
    let head = String::from_utf8_lossy(&bytes[8..200]).to_string();
    assert!(
        head.starts_with("{\"__metadata__\":{\"fourd.config\":"),
        "{head}"
    );
    let (_, header) = SafeTensors::read_metadata(&bytes).unwrap();
    let meta = header.metadata().clone().unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    assert_eq!(meta["fourd.format"], TRACE_FORMAT);
    let cfg_json: serde_json::Value = serde_json::from_str(&meta["fourd.config"]).unwrap();
    assert_eq!(cfg_json["name"], "tiny");
    assert_eq!(cfg_json["score_threshold"].as_f64(), Some(0.05));
    let tj: serde_json::Value = serde_json::from_str(&meta["fourd.trace"]).unwrap();
    assert_eq!(tj["steps"], 2);
    assert_eq!(tj["score_threshold"].as_f64(), Some(0.05));
    assert_eq!(tj["cameras"], serde_json::json!([1, 1]));
    // The same clips, run again: observed (layers) and plain (outputs).
    let cfg = inputs.config;
    assert_eq!(cfg.score_threshold, 0.05);
    let data = CalibData {
        scans: inputs.seq.scans.clone(),
        cameras: inputs.seq.cameras.clone(),
    };
    let cams: Vec<Vec<_>> = data.cameras.iter().map(|c| camera_inputs(c)).collect();
    let clips = data.clips(&cams);
    assert_eq!(clips.len(), 2);
    let model = Model::new(cfg, Precision::F32, &inputs.model).unwrap();
    let bytes_needed = Engine::<F32Backend>::arena_bytes(&cfg);
    let mut buf_a = fourd_quant::engine_models::arena_buffer(bytes_needed);
    let mut buf_b = fourd_quant::engine_models::arena_buffer(bytes_needed);
    let mut observed = Engine::<F32Backend>::new(&model, &mut buf_a).unwrap();
    let mut plain = Engine::<F32Backend>::new(&model, &mut buf_b).unwrap();
    let mut total_layers = 0;
    for (i, clip) in clips.iter().enumerate() {
        let mut all = All::default();
        observed
            .step_observed(clip, &SingleThread, &mut all)
            .unwrap();
        let out = plain.step(clip, &SingleThread).unwrap();
        // Layers: the metadata's list is the observed order, with #k for
        // repeats; each tensor has the layer's values (f32 is
        // bit-identical across part counts, so 1 thread here and 2 in the
        // trace agree exactly).
        let listed: Vec<String> = tj["layers"][i]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap().to_string())
            .collect();
        let mut seen: HashMap<&str, usize> = HashMap::new();
        let mut want = Vec::new();
        for (name, _) in &all.0 {
            let n = seen.entry(name).or_insert(0);
            want.push(if *n == 0 {
                name.clone()
            } else {
                format!("{name}#{n}")
            });
            *n += 1;
        }
        assert_eq!(listed, want, "step {i}");
        assert!(listed.iter().any(|n| n == "image.stem"), "step {i}");
        assert!(listed.iter().any(|n| n == "decoder.head4.class_logits"));
        for (key, (name, values)) in want.iter().zip(&all.0) {
            let t = st.tensor(&format!("s{i}.layer.{key}")).unwrap();
            assert_eq!(t.dtype(), Dtype::F32, "{key}");
            assert_eq!(t.shape().iter().product::<usize>(), values.len(), "{key}");
            let got = f32s(t.data());
            let same = got
                .iter()
                .zip(values)
                .all(|(a, b)| a.to_bits() == b.to_bits());
            assert!(same, "step {i} layer {name}: values differ");
        }
        total_layers += want.len();
        // Outputs equal the plain step's.
        let class = i64s(st.tensor(&format!("s{i}.out.class")).unwrap().data());
        let want_class: Vec<i64> = out
            .class
            .iter()
            .map(|&c| if c == u16::MAX { -1 } else { c as i64 })
            .collect();
        assert_eq!(class, want_class, "step {i}");
        assert!(class.iter().any(|&c| c >= 0), "step {i}: all void");
        let ids = i64s(st.tensor(&format!("s{i}.out.track_id")).unwrap().data());
        assert_eq!(
            ids,
            out.track_id.iter().map(|&t| t as i64).collect::<Vec<_>>()
        );
        let conf = f32s(st.tensor(&format!("s{i}.out.confidence")).unwrap().data());
        assert_eq!(
            conf.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            out.confidence
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        );
        let n_prev = clip.previous.as_ref().map_or(0, |p| p.points.len());
        assert_eq!(class.len(), clip.current.points.len() + n_prev);
        // Inputs are the clip's.
        let pts = st.tensor(&format!("s{i}.current.points")).unwrap();
        assert_eq!(pts.shape(), [clip.current.points.len(), 4]);
        let flat: Vec<f32> = clip.current.points.iter().flatten().copied().collect();
        assert_eq!(f32s(pts.data()), flat);
        let pose = f64s(st.tensor(&format!("s{i}.current.pose")).unwrap().data());
        assert_eq!(pose[3], clip.current.pose[0][3] as f64);
        assert_eq!(
            f64s(st.tensor(&format!("s{i}.current.time")).unwrap().data()),
            [clip.current.time]
        );
        assert_eq!(
            st.tensor(&format!("s{i}.previous.points")).is_ok(),
            i > 0,
            "step {i}: previous scan present only after the first step"
        );
        let rgb = st.tensor(&format!("s{i}.camera0.rgb")).unwrap();
        assert_eq!(
            (rgb.dtype(), rgb.shape()),
            (Dtype::U8, &[48usize, 64, 3][..])
        );
        assert_eq!(rgb.data(), &data.cameras[i][0].rgb[..]);
        let k = f32s(
            st.tensor(&format!("s{i}.camera0.intrinsic"))
                .unwrap()
                .data(),
        );
        assert_eq!(k[0], data.cameras[i][0].intrinsic[0][0]);
        // Rendered cameras have no source image.
        assert!(st.tensor(&format!("s{i}.camera0.source")).is_err());
    }
    assert_eq!(
        trace.layers.iter().map(Vec::len).sum::<usize>(),
        total_layers
    );
    // Nothing but the documented tensors.
    let per_step_inputs = |i: usize| 3 * (1 + usize::from(i > 0)) + 3;
    assert_eq!(
        st.len(),
        total_layers + (0..2).map(per_step_inputs).sum::<usize>() + 2 * 3
    );
}

#[test]
fn nuscenes_keeps_the_source_image() {
    let out = tmp("tiny_nusc.safetensors");
    let nusc = data_dir().join("nuscenes");
    let mut args = TraceArgs::new(out.clone());
    args.config = "tiny".into();
    args.source.nuscenes = Some(nusc);
    let inputs = trace_inputs(&args).unwrap();
    assert_eq!(inputs.seq.scans.len(), 1);
    let cam = &inputs.seq.cameras[0][0];
    assert_eq!(cam.name, "CAM_FRONT");
    let src = cam.source.as_ref().unwrap();
    assert!(src.width > 64 && src.height > 48);
    assert_eq!(src.rgb.len(), (src.width * src.height * 3) as usize);
    let trace = record_trace(&inputs, false).unwrap();
    let t = &trace.tensors["s0.camera0.source"];
    assert_eq!(t.shape, [src.height as usize, src.width as usize, 3]);
    assert_eq!(trace.tensors["s0.camera0.rgb"].shape, [48, 64, 3]);
    assert!(!trace.tensors.contains_key("s0.previous.points"));
}

#[test]
fn bad_arguments_name_the_problem() {
    let out = tmp("bad.safetensors");
    let o = out.to_str().unwrap();
    let err = |argv: &[&str]| {
        let mut v = argv.to_vec();
        v.extend(["--out", o]);
        run_trace(&parse_trace_args(&v).unwrap()).unwrap_err()
    };
    let e = err(&["--config", "tiny", "--sim", "1", "--max-points", "5000"]);
    assert!(e.contains("--max-points 5000") && e.contains("4096"), "{e}");
    let e = err(&["--config", "tiny", "--sim", "1", "--cameras", "2"]);
    assert!(e.contains("--cameras 2"), "{e}");
    let e = err(&["--config", "tiny", "--sim", "1", "--score-threshold", "1.5"]);
    assert!(e.contains("--score-threshold"), "{e}");
    let e = err(&["--config", "tiny", "--sim", "1", "--classes", "kitti"]);
    assert!(
        e.contains("--classes") && e.contains("semantickitti"),
        "{e}"
    );
    let nusc = data_dir().join("nuscenes");
    let e = err(&[
        "--config",
        "tiny",
        "--nuscenes",
        nusc.to_str().unwrap(),
        "--frames",
        "2",
    ]);
    assert!(e.contains("--frames 2") && e.contains("one sample"), "{e}");
    let e = err(&["--config", "tiny", "--semantickitti", "/nonexistent/seq"]);
    assert!(e.contains("/nonexistent/seq"), "{e}");
    let e = err(&[
        "--config",
        "tiny",
        "--sim",
        "1",
        "--model",
        "/nonexistent/m.safetensors",
    ]);
    assert!(e.contains("--model /nonexistent/m.safetensors"), "{e}");
    // A model of the other class set: the class head does not fit.
    let m = tmp("kitti_model.safetensors");
    fourd_harness::models::init_model(
        &fourd_core::config::Config::tiny()
            .with_classes(fourd_core::config::ClassSet::SemanticKitti),
        1,
        &m,
    )
    .unwrap();
    let e = err(&[
        "--config",
        "tiny",
        "--sim",
        "1",
        "--model",
        m.to_str().unwrap(),
    ]);
    let _ = std::fs::remove_file(&m);
    assert!(e.contains("class_logits") && e.contains("--classes"), "{e}");
    // Exactly one source (clap's group).
    assert!(parse_trace_args(&["--out", o]).is_err());
    assert!(!out.exists());
}

/// `--inputs-only` writes the same step inputs as a full trace and nothing
/// of the engine (the PyTorch golden writer's input source).
#[test]
fn inputs_only_trace_has_the_inputs_and_no_layers() {
    let args = parse_trace_args(&[
        "--config",
        "tiny",
        "--sim",
        "7",
        "--frames",
        "2",
        "--inputs-only",
        "--out",
        "unused",
    ])
    .unwrap();
    assert!(args.inputs_only);
    let inputs = trace_inputs(&args).unwrap();
    let full = record_trace(&inputs, false).unwrap();
    let only = record_trace(&inputs, true).unwrap();
    assert!(only.layers.iter().all(Vec::is_empty));
    assert!(only
        .tensors
        .keys()
        .all(|k| !k.contains(".layer.") && !k.contains(".out.")));
    let inputs_of = |t: &fourd_harness::trace::Trace| -> Vec<String> {
        t.tensors
            .keys()
            .filter(|k| !k.contains(".layer.") && !k.contains(".out."))
            .cloned()
            .collect()
    };
    assert_eq!(inputs_of(&only), inputs_of(&full));
    for k in inputs_of(&only) {
        assert_eq!(only.tensors[&k].data, full.tensors[&k].data, "{k}");
    }
}
