//! The command line as a user meets it: `zsg synth` never mixes a new dataset into an old one,
//! `zsg ground` piped into a reader that stops early exits quietly, and its errors name flags.
#![allow(clippy::unwrap_used)] // a failed unwrap in a test or benchmark is a failure, as it should be

mod common;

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
