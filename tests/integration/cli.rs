//! The command line as a user meets it: `zsg synth` never mixes a new dataset into an old one,
//! `zsg ground` piped into a reader that stops early exits quietly, and its errors name flags.

use crate::common;

use std::io::Read;
use std::process::{Command, Stdio};

use common::fixture_bundle;

fn zsg(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_zsg")).args(args).output().unwrap()
}

#[test]
fn synth_refuses_a_directory_that_is_not_empty_and_force_clears_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("data");
    let out_s = out.display().to_string();
    assert!(zsg(&["synth", "--out", &out_s, "--scenes", "2", "--size", "64x48"]).status.success());
    std::fs::write(out.join("rgb/stale.png"), b"old").unwrap();
    let again = zsg(&["synth", "--out", &out_s, "--scenes", "2", "--size", "64x48"]);
    assert!(!again.status.success());
    let msg = String::from_utf8_lossy(&again.stderr);
    assert!(msg.contains("not empty") && msg.contains("--force"), "{msg}");
    assert!(out.join("rgb/stale.png").exists(), "a refused run must not touch the directory");
    assert!(zsg(&["synth", "--out", &out_s, "--scenes", "2", "--size", "64x48", "--force"]).status.success());
    assert!(!out.join("rgb/stale.png").exists(), "--force clears the old frames");
    assert_eq!(std::fs::read_dir(out.join("rgb")).unwrap().count(), 2);
}

#[test]
fn ground_into_a_closed_pipe_exits_quietly_and_its_errors_name_flags() {
    let dir = tempfile::tempdir().unwrap();
    let image = dir.path().join("frame.png");
    image::RgbImage::from_pixel(64, 48, image::Rgb([200, 30, 30])).save(&image).unwrap();
    let model = fixture_bundle().display().to_string();
    let args = ["ground", "--model", &model, "--image", image.to_str().unwrap(), "--query", "the red square"];
    // `zsg ground ... | head -c 0`: the reader is gone before the answer is written.
    let mut child = Command::new(env!("CARGO_BIN_EXE_zsg")).args(args).stdout(Stdio::piped()).stderr(Stdio::piped()).spawn().unwrap();
    drop(child.stdout.take());
    let status = child.wait().unwrap();
    let mut err = String::new();
    child.stderr.take().unwrap().read_to_string(&mut err).unwrap();
    assert!(status.success() && !err.contains("panicked"), "{status}: {err}");
    // An input error speaks of the flag, not of a form field.
    let empty = zsg(&["ground", "--model", &model, "--image", image.to_str().unwrap(), "--query", "  "]);
    let msg = String::from_utf8_lossy(&empty.stderr);
    assert!(!empty.status.success() && msg.contains("--query") && !msg.contains("field"), "{msg}");
}

#[test]
fn ground_never_finds_a_phrase_whose_noun_it_cannot_read() {
    let dir = tempfile::tempdir().unwrap();
    let image = dir.path().join("frame.png");
    image::RgbImage::from_pixel(64, 48, image::Rgb([200, 30, 30])).save(&image).unwrap();
    let model = fixture_bundle().display().to_string();
    let answer = |query: &str| -> serde_json::Value {
        let out = zsg(&["ground", "--model", &model, "--image", image.to_str().unwrap(), "--query", query]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    assert_eq!(answer("the red square")["found"].as_bool(), Some(true));
    for q in ["xyzzy", "青い懐中電灯", "красная кружка"] {
        let a = answer(q);
        assert_eq!((a["found"].as_bool(), a["boxes"].as_array().map(Vec::len)), (Some(false), Some(0)), "{q}: {a}");
        assert!(a["warnings"][0].as_str().is_some_and(|w| w.contains(&format!("\"{}\"", a["unknown_words"][0].as_str().unwrap()))), "{q}: {a}");
    }
}

#[test]
fn ground_reads_a_camera_info_for_another_size_scaled_as_the_server_does() {
    let dir = tempfile::tempdir().unwrap();
    let (image, depth, info) = (dir.path().join("frame.png"), dir.path().join("depth.png"), dir.path().join("info.json"));
    image::RgbImage::from_fn(640, 480, |x, y| if (280..360).contains(&x) && (200..280).contains(&y) { image::Rgb([220, 30, 30]) } else { image::Rgb([90, 90, 90]) }).save(&image).unwrap();
    image::ImageBuffer::from_fn(640, 480, |x, y| image::Luma([if (280..360).contains(&x) && (200..280).contains(&y) { 900u16 } else { 1000u16 }])).save(&depth).unwrap();
    std::fs::write(&info, r#"{"width": 1280, "height": 960, "K": [1140.6, 0, 640, 0, 1140.6, 480, 0, 0, 1]}"#).unwrap();
    let model = fixture_bundle().display().to_string();
    let base = ["ground", "--model", &model, "--image", image.to_str().unwrap(), "--depth", depth.to_str().unwrap(), "--query", "the red square"];
    let answer = |extra: &[&str]| -> serde_json::Value {
        let out = zsg(&[&base[..], extra].concat());
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        serde_json::from_slice(&out.stdout).unwrap()
    };
    let native = answer(&["--intrinsics", "570.3,570.3,320,240"]);
    let scaled = answer(&["--camera-info", info.to_str().unwrap()]);
    let c = |a: &serde_json::Value| a["boxes"][0]["cloud"]["centroid"].clone();
    assert!(c(&native).is_array(), "no cloud: {native}");
    for k in 0..3 {
        assert!((c(&native)[k].as_f64().unwrap() - c(&scaled)[k].as_f64().unwrap()).abs() < 1e-4, "{native} vs {scaled}");
    }
}
