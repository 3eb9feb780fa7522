//! The capture set over HTTP: recording samples, listing, fetching and deleting them, the checks
//! on what is recorded, the limits, and durability when the server is killed mid-write.

use crate::common;

use std::time::Duration;

use common::{png_with_square, Server};
use reqwest::multipart::{Form, Part};
use serde_json::Value;
use zsg_serve::dataset::{read_jsonl, Sample};

fn client() -> reqwest::Client {
    reqwest::Client::builder().timeout(Duration::from_secs(30)).build().unwrap()
}

fn capture_form(image: Vec<u8>, query: &str, boxes: &str) -> Form {
    Form::new().part("image", Part::bytes(image).file_name("frame.png")).text("query", query.to_string()).text("boxes", boxes.to_string())
}

async fn capture(s: &Server, f: Form) -> (u16, Value) {
    let r = client().post(s.url("/captures")).multipart(f).send().await.unwrap();
    (r.status().as_u16(), r.json().await.unwrap_or(Value::Null))
}

#[tokio::test]
async fn captured_samples_are_stored_as_a_dataset_listed_fetched_and_deleted() {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start(&["--capture-dir", dir.path().to_str().unwrap()]);
    let frame = png_with_square(64, 48, 10, 10, 30, 30);
    let (st, a) = capture(&s, capture_form(frame.clone(), "the white square", "[[10, 10, 30, 30]]")).await;
    assert_eq!(st, 201, "{a}");
    assert_eq!((a["id"].as_str(), a["width"].as_u64(), a["boxes"][0][2].as_f64()), (Some("cap-000001"), Some(64), Some(30.0)));
    let (st, b) = capture(&s, capture_form(frame.clone(), "the red mug", "[]")).await;
    assert_eq!(st, 201, "{b}");
    // On disk: the dataset format, readable by the training side.
    let samples: Vec<Sample> = read_jsonl(&dir.path().join("samples.jsonl")).unwrap();
    assert_eq!(samples.len(), 2);
    assert!(samples[1].absent && samples[1].boxes.is_empty());
    assert_eq!(std::fs::read(dir.path().join(&samples[0].image)).unwrap(), frame);
    let list: Value = client().get(s.url("/captures")).send().await.unwrap().json().await.unwrap();
    assert_eq!((list["count"].as_u64(), list["samples"][1]["query"].as_str()), (Some(2), Some("the red mug")));
    let image = client().get(s.url("/captures/cap-000001/image")).send().await.unwrap();
    assert_eq!(image.headers()["content-type"], "image/png");
    assert_eq!(image.bytes().await.unwrap().to_vec(), frame);
    assert_eq!(client().delete(s.url("/captures/cap-000001")).send().await.unwrap().status().as_u16(), 204);
    let gone = client().get(s.url("/captures/cap-000001")).send().await.unwrap();
    assert_eq!(gone.status().as_u16(), 404);
    assert_eq!(gone.json::<Value>().await.unwrap()["error_type"], "not_found");
    assert_eq!(read_jsonl::<Sample>(&dir.path().join("samples.jsonl")).unwrap().len(), 1);
}

#[tokio::test]
async fn what_cannot_be_a_sample_is_refused_with_the_reason_and_a_full_set_says_so() {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start(&["--capture-dir", dir.path().to_str().unwrap(), "--capture-max-samples", "1"]);
    let frame = png_with_square(64, 48, 10, 10, 30, 30);
    let cases = [
        (capture_form(frame.clone(), "the square", "[[10, 10, 70, 30]]"), 422, "invalid_field", "outside"),
        (capture_form(frame.clone(), "the square", "[[10, 10, 5, 30]]"), 422, "invalid_field", "x2 > x1"),
        (capture_form(frame.clone(), "the square", "a box"), 422, "invalid_field", "not JSON"),
        (capture_form(b"not an image".to_vec(), "the square", "[[1, 1, 2, 2]]"), 422, "invalid_image", "PNG or JPEG"),
        (capture_form(frame.clone(), "   ", "[[1, 1, 2, 2]]"), 422, "empty_query", "empty"),
        (Form::new().part("image", Part::bytes(frame.clone())).text("query", "the square"), 400, "missing_field", "boxes"),
    ];
    for (form, status, kind, says) in cases {
        let (st, body) = capture(&s, form).await;
        assert_eq!((st, body["error_type"].as_str()), (status, Some(kind)), "{body}");
        assert!(body["error"].as_str().unwrap().contains(says), "{body}");
    }
    assert!(!dir.path().join("samples.jsonl").exists(), "nothing refused was recorded");
    assert_eq!(capture(&s, capture_form(frame.clone(), "the square", "[[10, 10, 30, 30]]")).await.0, 201);
    let (st, body) = capture(&s, capture_form(frame, "the square", "[[10, 10, 30, 30]]")).await;
    assert_eq!((st, body["error_type"].as_str()), (409, Some("capture_full")), "{body}");
    assert!(body["error"].as_str().unwrap().contains("ZSG_CAPTURE_MAX_SAMPLES"), "{body}");
}

#[tokio::test]
async fn every_acknowledged_sample_survives_a_kill_mid_write() {
    let dir = tempfile::tempdir().unwrap();
    let frame = png_with_square(320, 240, 10, 10, 200, 200);
    let mut acknowledged = Vec::new();
    for round in 0..3 {
        let mut s = Server::start(&["--capture-dir", dir.path().to_str().unwrap()]);
        let senders: Vec<_> = (0..4)
            .map(|k| {
                let (url, frame) = (s.url("/captures"), frame.clone());
                tokio::spawn(async move {
                    let mut ids = Vec::new();
                    for i in 0..200 {
                        let f = capture_form(frame.clone(), &format!("object {round} {k} {i}"), "[[10, 10, 200, 200]]");
                        match client().post(&url).multipart(f).send().await {
                            Ok(r) if r.status().as_u16() == 201 => ids.push(r.json::<Value>().await.unwrap()["id"].as_str().unwrap().to_string()),
                            _ => break,
                        }
                    }
                    ids
                })
            })
            .collect();
        tokio::time::sleep(Duration::from_millis(400 + 150 * round as u64)).await;
        s.child.kill().unwrap(); // SIGKILL, mid-write
        s.child.wait().unwrap();
        for t in senders {
            acknowledged.extend(t.await.unwrap());
        }
    }
    assert!(acknowledged.len() > 20, "only {} captures were acknowledged", acknowledged.len());
    // Reopened: the record file parses, every acknowledged sample is there with its frame whole,
    // and no record names a missing or partial file.
    let s = Server::start(&["--capture-dir", dir.path().to_str().unwrap()]);
    let list: Value = client().get(s.url("/captures")).send().await.unwrap().json().await.unwrap();
    let samples: Vec<Sample> = read_jsonl(&dir.path().join("samples.jsonl")).unwrap();
    assert_eq!(list["count"].as_u64(), Some(samples.len() as u64));
    for id in &acknowledged {
        assert!(samples.iter().any(|x| &x.id == id), "acknowledged sample {id} was lost");
    }
    for x in &samples {
        assert_eq!(std::fs::read(dir.path().join(&x.image)).unwrap(), frame, "{} is not whole", x.image);
    }
    let ids: std::collections::HashSet<&str> = samples.iter().map(|x| x.id.as_str()).collect();
    assert_eq!(ids.len(), samples.len(), "ids are unique across restarts");
}

#[tokio::test]
async fn one_box_may_be_sent_bare_as_the_documentation_says() {
    let dir = tempfile::tempdir().unwrap();
    let s = Server::start(&["--capture-dir", dir.path().to_str().unwrap()]);
    let (st, a) = capture(&s, capture_form(png_with_square(64, 48, 10, 10, 30, 30), "the white square", "[10, 10, 30, 30]")).await;
    assert_eq!((st, a["boxes"].clone()), (201, serde_json::json!([[10.0, 10.0, 30.0, 30.0]])), "{a}");
    let spec: Value = client().get(s.url("/openapi.json")).send().await.unwrap().json().await.unwrap();
    let said = spec["components"]["schemas"]["CaptureFormDoc"]["properties"]["boxes"]["description"].as_str().unwrap_or_default().to_string();
    assert!(said.contains("sent bare, `[x1, y1, x2, y2]`"), "the form's documentation names the bare box: {said:?}");
}
