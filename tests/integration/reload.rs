//! Hot swap: another bundle put in service while requests keep coming, none failing; versions
//! in `/info` and in every answer; rollback; bundles that must be refused, the old model
//! answering on.

use crate::common;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use common::{edited_fixture, form, png_with_square, Server};
use serde_json::{json, Value};

fn client() -> reqwest::Client {
    reqwest::Client::builder().timeout(Duration::from_secs(30)).build().unwrap()
}

async fn reload(s: &Server, body: Value) -> (u16, Value) {
    let r = client().post(s.url("/model/reload")).json(&body).send().await.unwrap();
    (r.status().as_u16(), r.json().await.unwrap())
}

async fn info(s: &Server) -> Value {
    client().get(s.url("/info")).send().await.unwrap().json().await.unwrap()
}

#[tokio::test]
async fn a_new_bundle_goes_into_service_under_load_without_a_failed_request_and_rolls_back() {
    let s = Server::start(&["--bundle-roots", std::env::temp_dir().to_str().unwrap()]);
    let old = info(&s).await["model"].as_str().unwrap().to_string();
    assert!(old.starts_with("zsg-fixture@"), "{old}");
    let renamed = edited_fixture(|m| m["name"] = "zsg-fixture-tuned".into());
    // A client asking all the time, through the swap.
    let stop = Arc::new(AtomicBool::new(false));
    let load = {
        let (url, stop) = (s.url("/ground"), stop.clone());
        tokio::spawn(async move {
            let mut answers: Vec<(u16, String)> = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                let r = client().post(&url).multipart(form(png_with_square(64, 48, 8, 8, 40, 40), "the square")).send().await.unwrap();
                let status = r.status().as_u16();
                let body: Value = r.json().await.unwrap_or(Value::Null);
                answers.push((status, body["model"].as_str().unwrap_or_default().to_string()));
            }
            answers
        })
    };
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (st, body) = reload(&s, json!({"dir": renamed.path()})).await;
    assert_eq!(st, 200, "{body}");
    let new = body["model"].as_str().unwrap().to_string();
    assert!(new.starts_with("zsg-fixture-tuned@"), "{new}");
    tokio::time::sleep(Duration::from_millis(300)).await;
    stop.store(true, Ordering::Relaxed);
    let answers = load.await.unwrap();
    assert!(answers.iter().all(|(st, _)| *st == 200), "a request failed through the swap: {:?}", answers.iter().filter(|a| a.0 != 200).collect::<Vec<_>>());
    let first_new = answers.iter().position(|(_, m)| *m == new).expect("no answer came from the new model");
    assert!(answers[..first_new].iter().all(|(_, m)| *m == old) && answers[first_new..].iter().all(|(_, m)| *m == new), "answers switch once, from old to new");
    assert!(first_new > 0, "answers before the swap came from the old model");
    let i = info(&s).await;
    assert_eq!((i["model"].as_str(), i["previous_model"].as_str()), (Some(new.as_str()), Some(old.as_str())));
    // One call back.
    let r = client().post(s.url("/model/rollback")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(info(&s).await["model"].as_str(), Some(old.as_str()));
}

#[tokio::test]
async fn a_bundle_that_cannot_serve_is_refused_with_the_reason_and_the_old_model_answers_on() {
    let s = Server::start(&["--bundle-roots", std::env::temp_dir().to_str().unwrap()]);
    let old = info(&s).await["model"].as_str().unwrap().to_string();
    let truncated = edited_fixture(|_| {});
    let graph = truncated.path().join("model.onnx");
    let bytes = std::fs::read(&graph).unwrap();
    std::fs::write(&graph, &bytes[..bytes.len() / 2]).unwrap();
    // The manifest promises a different anchor layout than the graph produces.
    let mismatched = edited_fixture(|m| m["anchors"]["feature_maps"] = json!([[3, 3]]));
    let missing = tempfile::tempdir().unwrap();
    let cases = [(truncated.path().to_path_buf(), "model.onnx"), (mismatched.path().to_path_buf(), "does not match the manifest"), (missing.path().to_path_buf(), "manifest")];
    for (dir, says) in cases {
        let (st, body) = reload(&s, json!({ "dir": dir })).await;
        assert_eq!((st, body["error_type"].as_str()), (422, Some("invalid_bundle")), "{body}");
        let why = body["error"].as_str().unwrap().to_lowercase();
        assert!(why.contains("serving model is unchanged") && why.contains(says), "{says}: {why}");
        assert_eq!(info(&s).await["model"].as_str(), Some(old.as_str()));
        let r = client().post(s.url("/ground")).multipart(form(png_with_square(64, 48, 8, 8, 40, 40), "the square")).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 200);
        assert_eq!(r.json::<Value>().await.unwrap()["model"].as_str(), Some(old.as_str()));
    }
    let (st, body) = reload(&s, json!({"dir": 3})).await;
    assert_eq!((st, body["error_type"].as_str()), (422, Some("invalid_field")), "{body}");
    // Not an object: serde alone would read `[null]` as `{}` and reload the serving bundle.
    for not_an_object in [json!([null]), json!([]), json!("dir"), json!(null)] {
        let (st, body) = reload(&s, not_an_object.clone()).await;
        assert_eq!((st, body["error_type"].as_str()), (422, Some("invalid_field")), "{not_an_object}: {body}");
    }
    let r = client().post(s.url("/model/rollback")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 409, "nothing to roll back to");
    assert_eq!(r.json::<Value>().await.unwrap()["error_type"], "no_previous_model");
}

#[tokio::test]
async fn reload_names_only_bundles_inside_the_bundle_roots_and_says_nothing_of_what_lies_outside() {
    let roots = tempfile::tempdir().unwrap();
    let good = roots.path().join("good");
    let renamed = edited_fixture(|m| m["name"] = "zsg-fixture-inside".into());
    std::fs::rename(renamed.path(), &good).unwrap(); // both under the temporary directory
    let outside = edited_fixture(|m| m["name"] = "zsg-fixture-outside".into());
    std::os::unix::fs::symlink(outside.path(), roots.path().join("link")).unwrap();
    let s = Server::start(&["--bundle-roots", roots.path().to_str().unwrap()]);
    let old = info(&s).await["model"].as_str().unwrap().to_string();
    let escapes = [
        format!("{}/../{}", roots.path().display(), outside.path().file_name().unwrap().to_string_lossy()),
        outside.path().display().to_string(),
        "/etc".into(),
        "/no/such/place".into(),
        roots.path().join("link").display().to_string(),
    ];
    let mut said = Vec::new();
    for dir in &escapes {
        let (st, body) = reload(&s, json!({ "dir": dir })).await;
        assert_eq!((st, body["error_type"].as_str()), (422, Some("invalid_field")), "{dir}: {body}");
        said.push(body["error"].as_str().unwrap().to_string());
    }
    // A real bundle, /etc, a missing path and a symlink out all get the same words: nothing
    // tells a client what exists outside the roots.
    assert!(said.iter().all(|w| w == &said[0] && w.contains("ZSG_BUNDLE_ROOTS")), "{said:#?}");
    assert_eq!(info(&s).await["model"].as_str(), Some(old.as_str()), "no refused path was loaded");
    let (st, body) = reload(&s, json!({ "dir": good })).await;
    assert_eq!(st, 200, "{body}");
    assert!(body["model"].as_str().unwrap().starts_with("zsg-fixture-inside@"), "{body}");
}
