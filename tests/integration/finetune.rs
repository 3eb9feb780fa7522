//! The server's side of fine-tuning jobs, with a stand-in trainer (a script that reports as
//! `python -m zsg_train fewshot` does, quickly): progress followed to the end, a better bundle
//! put in service under continuous requests with none failing, a worse one not, one job at a
//! time, cancelling, and a missing training environment. The real trainer runs in
//! tests/python/test_fewshot_job.py.

use crate::common;

use std::os::unix::fs::PermissionsExt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use common::{edited_fixture, form, png_with_square, Server};
use serde_json::{json, Value};

fn client() -> reqwest::Client {
    reqwest::Client::builder().timeout(Duration::from_secs(30)).build().unwrap()
}

/// A trainer that writes the progress file through the job's stages (pausing `pause` seconds
/// in training) and ends with a report saying `better`, naming `bundle`.
fn fake_trainer(dir: &std::path::Path, better: bool, bundle: &std::path::Path, pause: f32) -> std::path::PathBuf {
    let script = dir.join("python");
    let report = json!({"n": 4, "before": 0.25, "after": if better { 0.75 } else { 0.25 }, "gained": if better { 2 } else { 0 }, "lost": 0, "p_value": 0.5, "better": better, "bundle": bundle});
    let text = format!(
        r#"#!/bin/sh
echo "$@" > "$(dirname "$0")/args.txt"
while [ "$1" != "--work" ]; do shift; done
W="$2"
echo '{{"stage": "training", "step": 1, "steps": 2, "loss": 0.5, "images_per_s": 3.0, "eta_s": 1.0, "message": ""}}' > "$W/p.tmp" && mv "$W/p.tmp" "$W/progress.json"
sleep {pause}
echo '{{"stage": "done", "step": 2, "steps": 2, "message": "{verdict}", "report": {report}}}' > "$W/p.tmp" && mv "$W/p.tmp" "$W/progress.json"
"#,
        verdict = if better { "better: 2 held-out queries gained, 0 lost" } else { "not better (0 held-out queries gained, 0 lost): the serving model stays" },
    );
    std::fs::write(&script, text).unwrap();
    std::fs::set_permissions(&script, std::fs::Permissions::from_mode(0o755)).unwrap();
    script
}

async fn job(s: &Server) -> Value {
    client().get(s.url("/finetune")).send().await.unwrap().json().await.unwrap()
}

async fn until_done(s: &Server) -> (Value, Vec<Value>) {
    let mut seen = Vec::new();
    for _ in 0..200 {
        let j = job(s).await;
        seen.push(j.clone());
        if j["state"] != "running" {
            return (j, seen);
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!("the job never finished: {seen:?}");
}

#[tokio::test]
async fn a_better_bundle_from_a_job_goes_into_service_under_load_and_a_worse_one_does_not() {
    let tmp = tempfile::tempdir().unwrap();
    let tuned = edited_fixture(|m| m["name"] = "zsg-fixture-tuned".into());
    let trainer = fake_trainer(tmp.path(), true, tuned.path(), 1.0);
    let (captures, work) = (tmp.path().join("captures"), tmp.path().join("jobs"));
    let s = Server::start(&["--train-python", trainer.to_str().unwrap(), "--capture-dir", captures.to_str().unwrap(), "--finetune-dir", work.to_str().unwrap()]);
    let old = client().get(s.url("/info")).send().await.unwrap().json::<Value>().await.unwrap()["model"].as_str().unwrap().to_string();
    let stop = Arc::new(AtomicBool::new(false));
    let load = {
        let (url, stop) = (s.url("/ground"), stop.clone());
        tokio::spawn(async move {
            let mut answers = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                let r = client().post(&url).multipart(form(png_with_square(64, 48, 8, 8, 40, 40), "the square")).send().await.unwrap();
                let st = r.status().as_u16();
                answers.push((st, r.json::<Value>().await.unwrap_or(Value::Null)["model"].as_str().unwrap_or_default().to_string()));
            }
            answers
        })
    };
    let r = client().post(s.url("/finetune")).json(&json!({"steps": 2})).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 202);
    // One job at a time.
    let again = client().post(s.url("/finetune")).json(&json!({})).send().await.unwrap();
    assert_eq!(again.status().as_u16(), 409);
    assert_eq!(again.json::<Value>().await.unwrap()["error_type"], "job_running");
    let (end, seen) = until_done(&s).await;
    assert!(seen.iter().any(|j| j["progress"]["stage"] == "training" && j["progress"]["eta_s"].is_number()), "progress was readable while it ran: {seen:?}");
    assert_eq!(end["state"], "deployed", "{end}");
    assert_eq!(end["progress"]["report"]["gained"], 2);
    let new = end["new_model"].as_str().unwrap().to_string();
    assert!(new.starts_with("zsg-fixture-tuned@"), "{new}");
    tokio::time::sleep(Duration::from_millis(300)).await;
    stop.store(true, Ordering::Relaxed);
    let answers = load.await.unwrap();
    assert!(answers.iter().all(|(st, _)| *st == 200), "a request failed through the swap");
    assert_eq!(answers.first().map(|a| a.1.as_str()), Some(old.as_str()));
    assert_eq!(answers.last().map(|a| a.1.as_str()), Some(new.as_str()));
    // A job whose report says "not better" changes nothing.
    fake_trainer(tmp.path(), false, tuned.path(), 0.2);
    assert_eq!(client().post(s.url("/model/rollback")).send().await.unwrap().status().as_u16(), 200);
    assert_eq!(client().post(s.url("/finetune")).json(&json!({})).send().await.unwrap().status().as_u16(), 202);
    let (end, _) = until_done(&s).await;
    assert_eq!(end["state"], "rejected", "{end}");
    assert!(end["message"].as_str().unwrap().contains("not better"), "{end}");
    let info: Value = client().get(s.url("/info")).send().await.unwrap().json().await.unwrap();
    assert_eq!(info["model"].as_str(), Some(old.as_str()));
}

#[tokio::test]
async fn a_running_job_can_be_stopped_and_a_missing_training_environment_is_named() {
    let tmp = tempfile::tempdir().unwrap();
    let trainer = fake_trainer(tmp.path(), true, tmp.path(), 30.0);
    let work = tmp.path().join("jobs");
    let s = Server::start(&["--train-python", trainer.to_str().unwrap(), "--finetune-dir", work.to_str().unwrap()]);
    assert_eq!(job(&s).await["error_type"], "not_found");
    assert_eq!(client().post(s.url("/finetune")).json(&json!({"steps": 2})).send().await.unwrap().status().as_u16(), 202);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let r = client().delete(s.url("/finetune")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    let (end, _) = until_done(&s).await;
    assert_eq!(end["state"], "cancelled", "{end}");
    let bad = client().post(s.url("/finetune")).json(&json!({"steps": 0})).send().await.unwrap();
    assert_eq!(bad.status().as_u16(), 422);
    let none = Server::start(&["--train-python", "/nonexistent/python"]);
    let r = client().post(none.url("/finetune")).json(&json!({})).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 503);
    let body: Value = r.json().await.unwrap();
    assert_eq!(body["error_type"], "training_unavailable");
    let msg = body["error"].as_str().unwrap();
    assert!(msg.contains("make finetune-env") && msg.contains("/nonexistent/python"), "the set path is named: {body}");
    // The serving image: told how to fine-tune outside it.
    let image = Server::start(&["--serving-image"]);
    let body: Value = client().post(image.url("/finetune")).json(&json!({})).send().await.unwrap().json().await.unwrap();
    assert!(body["error"].as_str().unwrap().contains("/model/reload"), "{body}");
}

#[tokio::test]
async fn a_job_starts_with_no_body_its_progress_is_always_an_object_and_a_small_check_set_is_warned_about() {
    let tmp = tempfile::tempdir().unwrap();
    let trainer = fake_trainer(tmp.path(), true, tmp.path(), 30.0);
    let s = Server::start(&["--train-python", trainer.to_str().unwrap(), "--finetune-dir", tmp.path().join("jobs").to_str().unwrap(), "--capture-dir", tmp.path().join("c").to_str().unwrap()]);
    // No body (and so no content type) means the defaults, as `{}` does.
    let r = client().post(s.url("/finetune")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 202);
    let started: Value = r.json().await.unwrap();
    // Before the job writes its first progress the answer's progress is still an object.
    assert!(started["progress"].is_object(), "{started}");
    // No captures: a check set of 0 queries cannot show a few points.
    let w = started["warnings"][0].as_str().unwrap_or_else(|| panic!("no warning: {started}"));
    assert!(w.contains("0 queries") && w.contains("holdout"), "{started}");
    assert_eq!(client().delete(s.url("/finetune")).send().await.unwrap().status().as_u16(), 200);
    until_done(&s).await;
    // A body that is not JSON: refused, saying to send JSON or nothing.
    let r = client().post(s.url("/finetune")).body("steps=3").send().await.unwrap();
    assert_eq!(r.status().as_u16(), 422);
    assert!(r.json::<Value>().await.unwrap()["error"].as_str().unwrap().contains("no body"));
}

/// `zsg finetune` with `args`, against `s`: exit code, stdout, stderr.
fn finetune_cli(s: &Server, args: &[&str]) -> (Option<i32>, String, String) {
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_zsg")).arg("finetune").args(["--server", &s.url(""), "--poll-s", "0.1"]).args(args).output().unwrap();
    (out.status.code(), String::from_utf8_lossy(&out.stdout).into_owned(), String::from_utf8_lossy(&out.stderr).into_owned())
}

#[test]
fn zsg_finetune_follows_a_job_to_its_end_and_exits_by_what_became_of_it() {
    let tmp = tempfile::tempdir().unwrap();
    let tuned = edited_fixture(|m| m["name"] = "zsg-fixture-tuned".into());
    let trainer = fake_trainer(tmp.path(), true, tuned.path(), 0.5);
    let check = tmp.path().join("check");
    std::fs::create_dir_all(&check).unwrap();
    std::fs::write(check.join("samples.jsonl"), "").unwrap();
    let s = Server::start(&[
        "--train-python",
        trainer.to_str().unwrap(),
        "--capture-dir",
        tmp.path().join("c").to_str().unwrap(),
        "--finetune-dir",
        tmp.path().join("jobs").to_str().unwrap(),
        "--dataset-roots",
        check.to_str().unwrap(),
    ]);
    let (code, stdout, stderr) = finetune_cli(&s, &["--steps", "7", "--holdout", check.to_str().unwrap()]);
    assert_eq!(code, Some(0), "{stderr}");
    let end: Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(end["state"], "deployed");
    assert!(stderr.contains("training step 1/2, loss 0.500"), "progress shown: {stderr}");
    let args = std::fs::read_to_string(tmp.path().join("args.txt")).unwrap();
    assert!(args.contains("--steps 7") && args.contains(&format!("--holdout {}", check.display())), "the job got the settings: {args}");
    fake_trainer(tmp.path(), false, tuned.path(), 0.1);
    let (code, _, stderr) = finetune_cli(&s, &[]);
    assert_eq!(code, Some(3), "not better exits 3: {stderr}");
    assert!(stderr.contains("rejected: not better"), "{stderr}");
    // Detached: it starts the job, prints it and returns at once.
    let (code, stdout, _) = finetune_cli(&s, &["--detach"]);
    assert_eq!(code, Some(0));
    let started: Value = serde_json::from_str(stdout.trim()).unwrap();
    assert_eq!(started["state"], "running", "{started}");
    std::thread::sleep(Duration::from_millis(500));
    // A check set outside the dataset roots, or not a dataset, is refused before anything
    // starts, with the reason.
    let (code, _, stderr) = finetune_cli(&s, &["--holdout", "/nonexistent"]);
    assert_eq!(code, Some(1));
    assert!(stderr.contains("422") && stderr.contains("must lie inside") && stderr.contains("ZSG_DATASET_ROOTS"), "{stderr}");
    std::fs::create_dir_all(check.join("empty")).unwrap();
    let (code, _, stderr) = finetune_cli(&s, &["--holdout", check.join("empty").to_str().unwrap()]);
    assert_eq!(code, Some(1));
    assert!(stderr.contains("422") && stderr.contains("holds no samples.jsonl"), "{stderr}");
}

#[tokio::test]
async fn a_training_environment_installed_after_the_server_started_is_found_by_the_next_job() {
    let tmp = tempfile::tempdir().unwrap();
    let home = tmp.path().join("home");
    std::fs::create_dir_all(&home).unwrap();
    // The ONNX Runtime library stays where the real home's cache has it.
    let ort = std::env::var_os("ZSG_ORT_LIB").unwrap_or_else(|| zsg_serve::config::default_ort_library().into_os_string());
    let env = [("HOME", home.as_os_str()), ("ZSG_ORT_LIB", ort.as_os_str())];
    let s = Server::start_env(&common::fixture_bundle(), &["--finetune-dir", tmp.path().join("jobs").to_str().unwrap()], &env, true);
    let r = client().post(s.url("/finetune")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 503, "no environment yet");
    // `make finetune-env` now: a venv-train-* with its .ok mark under ~/.cache/zsg-serve.
    let venv = home.join(".cache/zsg-serve/venv-train-0123456789abcdef");
    std::fs::create_dir_all(venv.join("bin")).unwrap();
    let trainer = fake_trainer(tmp.path(), true, tmp.path(), 30.0);
    std::fs::copy(&trainer, venv.join("bin/python")).unwrap();
    std::fs::write(venv.join(".ok"), b"").unwrap();
    let r = client().post(s.url("/finetune")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 202, "the new environment was not found: {}", r.text().await.unwrap());
    assert_eq!(client().delete(s.url("/finetune")).send().await.unwrap().status().as_u16(), 200);
    until_done(&s).await;
}
