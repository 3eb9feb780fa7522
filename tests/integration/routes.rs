//! The default bundle's routes as `zsg ground` answers (the same core as the server): a
//! photograph's phrase goes to the composed route when its noun names a detector class, a noun
//! no part knows on a photograph is "not found" with a warning that says why, and a rendered
//! scene goes to the ZSG network; the server says so over HTTP and in `/info`.

use crate::common;

use std::path::Path;
use std::process::Command;

fn ground(image: &Path, query: &str) -> serde_json::Value {
    ground_with(image, query, &[])
}

fn ground_with(image: &Path, query: &str, more: &[&str]) -> serde_json::Value {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let out = Command::new(env!("CARGO_BIN_EXE_zsg")).current_dir(root).args(["ground", "--image", image.to_str().unwrap(), "--query", query]).args(more).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

fn photo(name: &str) -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/real_photos/val/rgb").join(name)
}

fn iou(a: &serde_json::Value, b: [f64; 4]) -> f64 {
    let f = |k: &str| a[k].as_f64().unwrap();
    let w = (f("x2").min(b[2]) - f("x1").max(b[0])).max(0.0);
    let h = (f("y2").min(b[3]) - f("y1").max(b[1])).max(0.0);
    w * h / ((f("x2") - f("x1")) * (f("y2") - f("y1")) + (b[2] - b[0]) * (b[3] - b[1]) - w * h)
}

#[test]
fn a_photographs_phrase_naming_a_detector_class_is_found_by_the_composed_route() {
    // Labels from tests/data/real_photos/val/samples.jsonl.
    let a = ground(&photo("basketball.jpg"), "the man on the left");
    assert_eq!((a["route"].as_str(), a["noun"].as_str(), a["found"].as_bool()), (Some("detector_class"), Some("man"), Some(true)), "{a}");
    assert_eq!(a["classes"], serde_json::json!(["person"]));
    assert!(iou(&a["boxes"][0], [40.0, 82.0, 162.0, 476.0]) >= 0.5, "{a}");
    let right = ground(&photo("basketball.jpg"), "the person on the right");
    assert!(iou(&right["boxes"][0], [430.0, 22.0, 640.0, 480.0]) >= 0.5, "{right}");
}

#[test]
fn a_photographs_noun_no_coco_class_names_is_found_by_the_imagenet_classifier() {
    // Labels from tests/data/real_photos/val/samples.jsonl.
    let a = ground(&photo("butterfly.jpg"), "the butterfly");
    assert_eq!((a["route"].as_str(), a["noun"].as_str(), a["found"].as_bool()), (Some("imagenet_class"), Some("butterfly"), Some(true)), "{a}");
    assert!(iou(&a["boxes"][0], [8.0, 28.0, 470.0, 300.0]) >= 0.5, "{a}");
    let classes: Vec<&str> = a["classes"].as_array().unwrap().iter().filter_map(|c| c.as_str()).collect();
    assert!(classes.iter().any(|c| ["monarch", "admiral", "ringlet", "cabbage butterfly", "sulphur butterfly", "lycaenid"].contains(c)), "{a}");
    assert!(a["timing_ms"]["classifier"].as_f64().unwrap() > 0.0, "{a}");
    // A noun ImageNet names that the photograph does not show is not found.
    let absent = ground(&photo("squirrel.jpg"), "the cereal box");
    assert_eq!((absent["route"].as_str(), absent["found"].as_bool()), (Some("imagenet_class"), Some(false)), "{absent}");
}

#[test]
fn an_answer_times_its_decode_and_a_part_no_one_needed_takes_no_time() {
    let a = ground(&photo("dog.jpg"), "the dog");
    assert!(a["timing_ms"]["decode"].as_f64().unwrap() > 0.0, "{a}");
    assert!(a["timing_ms"]["detector"].as_f64().unwrap() > 0.0, "{a}");
    // A COCO noun on a photograph needs neither the classifier, nor the trunk, nor the network.
    for part in ["classifier", "trunk", "network"] {
        assert_eq!(a["timing_ms"][part].as_f64(), Some(0.0), "{part}: {a}");
    }
}

#[test]
fn a_class_absent_from_a_photograph_is_not_found() {
    let a = ground(&photo("dog.jpg"), "the bicycle");
    assert_eq!((a["route"].as_str(), a["found"].as_bool()), (Some("detector_class"), Some(false)), "{a}");
    assert!(a["boxes"].as_array().unwrap().is_empty());
}

#[test]
fn a_noun_no_part_knows_is_not_searched_for_in_a_photograph_and_the_answer_says_why() {
    let a = ground(&photo("stuff.jpg"), "the zorbleflux");
    assert_eq!((a["route"].as_str(), a["found"].as_bool()), (Some("unknown_noun"), Some(false)), "{a}");
    assert!(a["warnings"][0].as_str().unwrap().contains("\"zorbleflux\""), "{a}");
}

#[test]
fn a_rendered_scene_is_answered_by_the_zsg_network() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("scenes");
    let st = Command::new(env!("CARGO_BIN_EXE_zsg")).args(["synth", "--out", out.to_str().unwrap(), "--scenes", "1", "--seed", "7"]).output().unwrap();
    assert!(st.status.success());
    let a = ground(&out.join("rgb/000000.png"), "the blue flashlight");
    assert_eq!(a["route"].as_str(), Some("zsg_network"), "{a}");
    assert!(a["noun"].is_null() && a.get("classes").is_none());
    // The gate's own probability is in the answer, and a warning says how to overrule it.
    assert!(a["render_probability"].as_f64().unwrap() >= 0.5, "{a}");
    assert!(a["warnings"][0].as_str().unwrap().contains("frames=photo"), "{a}");
    // Told the frames are a camera's, the photograph route answers, gate or not.
    let photo = ground_with(&out.join("rgb/000000.png"), "the blue flashlight", &["--frames", "photo"]);
    assert_ne!(photo["route"].as_str(), Some("zsg_network"), "{photo}");
    assert_eq!(photo["render_probability"], a["render_probability"], "the gate's reading is reported whoever answered");
}

#[test]
fn a_phrase_the_model_cannot_read_is_not_found_on_a_render_nor_on_a_photograph() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("scenes");
    let st = Command::new(env!("CARGO_BIN_EXE_zsg")).args(["synth", "--out", out.to_str().unwrap(), "--scenes", "1", "--seed", "7"]).output().unwrap();
    assert!(st.status.success());
    for image in [out.join("rgb/000000.png"), photo("basketball.jpg")] {
        for q in ["xyzzy", "青い懐中電灯", "красная кружка"] {
            let a = ground(&image, q);
            assert_eq!((a["route"].as_str(), a["found"].as_bool()), (Some("unknown_noun"), Some(false)), "{q} on {}: {a}", image.display());
            assert!(a["boxes"].as_array().unwrap().is_empty() && a["warnings"][0].as_str().is_some(), "{a}");
        }
    }
}

#[tokio::test]
async fn the_server_answers_a_photograph_through_the_composed_route_and_info_describes_it() {
    let server = common::Server::start_bundle(&Path::new(env!("CARGO_MANIFEST_DIR")).join(zsg_serve::config::DEFAULT_MODEL), &[], true);
    let client = reqwest::Client::new();
    let info: serde_json::Value = client.get(server.url("/info")).send().await.unwrap().json().await.unwrap();
    assert_eq!((info["composed"]["detector_size"].as_u64(), info["composed"]["gate"].as_bool()), (Some(320), Some(true)), "{info}");
    let image = std::fs::read(photo("dog.jpg")).unwrap();
    let form = common::form(image, "the dog");
    let a: serde_json::Value = client.post(server.url("/ground")).multipart(form).send().await.unwrap().json().await.unwrap();
    assert_eq!((a["route"].as_str(), a["found"].as_bool()), (Some("detector_class"), Some(true)), "{a}");
    assert!(iou(&a["boxes"][0], [0.0, 40.0, 512.0, 512.0]) >= 0.5, "{a}");
    assert!(a["render_probability"].as_f64().unwrap() < 0.5 && a.get("warnings").is_none(), "{a}");
    // A request may say what its frame is; a word that is no kind of frame is refused, naming the field.
    let image = std::fs::read(photo("dog.jpg")).unwrap();
    let r: serde_json::Value = client.post(server.url("/ground")).multipart(common::form(image.clone(), "the dog").text("frames", "render")).send().await.unwrap().json().await.unwrap();
    assert_eq!(r["route"].as_str(), Some("zsg_network"), "{r}");
    let bad = client.post(server.url("/ground")).multipart(common::form(image, "the dog").text("frames", "camera")).send().await.unwrap();
    assert_eq!(bad.status().as_u16(), 422);
    let body: serde_json::Value = bad.json().await.unwrap();
    assert!(body["error"].as_str().unwrap().contains("frames"), "{body}");
}

#[tokio::test]
async fn a_bundle_whose_lexicon_or_gate_is_broken_is_refused_with_the_file_named() {
    let default = Path::new(env!("CARGO_MANIFEST_DIR")).join(zsg_serve::config::DEFAULT_MODEL);
    let roots = tempfile::tempdir().unwrap();
    let server = common::Server::start_bundle(&default, &["--bundle-roots", roots.path().to_str().unwrap()], true);
    let client = reqwest::Client::new();
    let before = client.get(server.url("/info")).send().await.unwrap().json::<serde_json::Value>().await.unwrap()["model"].clone();
    for (file, broken) in
        [("lexicon.json", "{\"format\":\"zsg-lexicon\""), ("gate.json", "{\"format\":\"zsg-gate\",\"format_version\":1,\"mean\":[0],\"scale\":[1],\"weights\":[1,2],\"bias\":0,\"min_render\":0.5}")]
    {
        let dir = roots.path().join(file.replace('.', "-"));
        std::fs::create_dir(&dir).unwrap();
        // The bundle's files (its eval/ reports are not part of it).
        for p in std::fs::read_dir(&default).unwrap().map(|e| e.unwrap().path()).filter(|p| p.is_file()) {
            std::fs::copy(&p, dir.join(p.file_name().unwrap())).unwrap();
        }
        std::fs::write(dir.join(file), broken).unwrap();
        let r = client.post(server.url("/model/reload")).json(&serde_json::json!({ "dir": dir })).send().await.unwrap();
        assert_eq!(r.status().as_u16(), 422);
        let body: serde_json::Value = r.json().await.unwrap();
        assert_eq!(body["error_type"].as_str(), Some("invalid_bundle"), "{body}");
        assert!(body["error"].as_str().unwrap().contains(file), "{file}: {body}");
        let now = client.get(server.url("/info")).send().await.unwrap().json::<serde_json::Value>().await.unwrap()["model"].clone();
        assert_eq!(now, before, "the serving model is unchanged");
    }
}

#[tokio::test]
async fn a_capture_teaches_a_noun_no_part_found_at_once_and_deleting_it_forgets_it() {
    let dir = tempfile::tempdir().unwrap();
    let bundle = Path::new(env!("CARGO_MANIFEST_DIR")).join(zsg_serve::config::DEFAULT_MODEL);
    let flag = [0.0, 0.0, 182.0, 380.0]; // tests/data/real_photos/val/samples.jsonl, real-grace_hopper-4
    let image = std::fs::read(photo("grace_hopper.jpg")).unwrap();
    let client = reqwest::Client::new();
    let ask =
        async |server: &common::Server| -> serde_json::Value { client.post(server.url("/ground")).multipart(common::form(image.clone(), "the flag")).send().await.unwrap().json().await.unwrap() };
    let server = common::Server::start_bundle(&bundle, &["--capture-dir", dir.path().to_str().unwrap()], true);
    // No detector class names a flag; ImageNet's classes reach it only by a climb, and nothing is found.
    let before = ask(&server).await;
    assert_eq!((before["route"].as_str(), before["found"].as_bool()), (Some("imagenet_class"), Some(false)), "{before}");
    let form = common::form(image.clone(), "the flag").text("boxes", serde_json::json!([flag]).to_string());
    let captured: serde_json::Value = client.post(server.url("/captures")).multipart(form).send().await.unwrap().json().await.unwrap();
    assert_eq!(captured["taught"].as_str(), Some("flag"), "{captured}");
    let after = ask(&server).await;
    assert_eq!((after["route"].as_str(), after["noun"].as_str(), after["found"].as_bool()), (Some("prototype"), Some("flag"), Some(true)), "{after}");
    assert!(iou(&after["boxes"][0], flag) >= 0.5, "{after}");
    // What was taught is kept with the captures: a restarted server still knows it.
    drop(server);
    let server = common::Server::start_bundle(&bundle, &["--capture-dir", dir.path().to_str().unwrap()], true);
    assert_eq!(ask(&server).await["route"].as_str(), Some("prototype"));
    let id = captured["id"].as_str().unwrap();
    assert_eq!(client.delete(server.url(&format!("/captures/{id}"))).send().await.unwrap().status(), 204);
    let forgotten = ask(&server).await;
    assert_eq!((forgotten["route"].as_str(), forgotten["found"].as_bool()), (Some("imagenet_class"), Some(false)), "{forgotten}");
}

#[tokio::test]
async fn several_phrases_of_one_frame_are_answered_in_order_and_the_frame_is_read_once() {
    let server = common::Server::start_bundle(&Path::new(env!("CARGO_MANIFEST_DIR")).join(zsg_serve::config::DEFAULT_MODEL), &[], true);
    let client = reqwest::Client::new();
    let image = std::fs::read(photo("basketball.jpg")).unwrap();
    let form = common::form(image.clone(), "the man on the left").text("query", "the zorbleflux").text("query", "the person on the right");
    let a: serde_json::Value = client.post(server.url("/ground")).multipart(form).send().await.unwrap().json().await.unwrap();
    let answers = a["answers"].as_array().unwrap_or_else(|| panic!("{a}"));
    let queries: Vec<&str> = answers.iter().map(|x| x["query"].as_str().unwrap()).collect();
    assert_eq!(queries, ["the man on the left", "the zorbleflux", "the person on the right"]);
    assert!(iou(&answers[0]["boxes"][0], [40.0, 82.0, 162.0, 476.0]) >= 0.5, "{a}");
    assert_eq!(answers[1]["route"].as_str(), Some("unknown_noun"));
    assert!(iou(&answers[2]["boxes"][0], [430.0, 22.0, 640.0, 480.0]) >= 0.5, "{a}");
    // The detector ran for the first phrase only: the others were answered from its maps.
    assert!(answers[0]["timing_ms"]["detector"].as_f64().unwrap() > 0.0, "{a}");
    for later in &answers[1..] {
        assert_eq!((later["batch_size"].as_u64(), later["timing_ms"]["inference"].as_f64()), (Some(0), Some(0.0)), "{later}");
    }
    // The same frame asked again in another request: its features are still known.
    let again: serde_json::Value = client.post(server.url("/ground")).multipart(common::form(image.clone(), "the ball")).send().await.unwrap().json().await.unwrap();
    assert_eq!(again["batch_size"].as_u64(), Some(0), "{again}");
    // A PLY answers one phrase; and one request asks at most 16.
    let ply = client.post(server.url("/ground?format=ply")).multipart(common::form(image.clone(), "the ball").text("query", "the man")).send().await.unwrap();
    assert_eq!(ply.status(), 422);
    let mut many = common::form(image, "the ball");
    for _ in 0..16 {
        many = many.text("query", "the man");
    }
    let refused = client.post(server.url("/ground")).multipart(many).send().await.unwrap();
    assert_eq!(refused.status(), 422);
    let body: serde_json::Value = refused.json().await.unwrap();
    assert!(body["error"].as_str().unwrap().contains("at most 16"), "{body}");
}
