//! HTTP integration tests: the real `zsg serve` binary, real ONNX Runtime, the fixture bundle.

use crate::common;

use std::time::{Duration, Instant};

use common::{edited_fixture, fixture_bundle, form, jpeg_with_square, png_header_claiming, png_with_square, Server};
use reqwest::multipart::{Form, Part};
use serde_json::Value;

fn client() -> reqwest::Client {
    reqwest::Client::builder().timeout(Duration::from_secs(30)).build().unwrap()
}

async fn post(s: &Server, f: Form) -> (u16, Value, reqwest::header::HeaderMap) {
    let r = client().post(s.url("/ground")).multipart(f).send().await.unwrap();
    let status = r.status().as_u16();
    let headers = r.headers().clone();
    let body: Value = r.json().await.unwrap_or(Value::Null);
    (status, body, headers)
}

fn square() -> Vec<u8> {
    // Exactly the fixture's grid cell (column 2, row 2) of a 4×4 grid over 640×480.
    png_with_square(640, 480, 320, 240, 480, 360)
}

fn assert_box(b: &Value, want: [f64; 4]) {
    let got = [b["x1"].as_f64().unwrap(), b["y1"].as_f64().unwrap(), b["x2"].as_f64().unwrap(), b["y2"].as_f64().unwrap()];
    assert!(got.iter().zip(want).all(|(g, w)| (g - w).abs() < 0.5), "box {got:?}, expected {want:?}");
}

#[tokio::test]
async fn grounding_returns_the_documented_json_with_boxes_in_image_pixels() {
    let s = Server::start(&[]);
    // The fixture picks the anchor scale from the word count: 1 word → scale 1, 3 words → 2^(2/3).
    let (st, body, _) = post(&s, form(square(), "mug")).await;
    assert_eq!(st, 200, "{body}");
    for key in ["query", "tokens", "unknown_words", "image", "boxes", "model", "timing_ms"] {
        assert!(body.get(key).is_some(), "missing {key} in {body}");
    }
    assert_eq!(body["image"], serde_json::json!({"width": 640, "height": 480}));
    assert!(body["model"].as_str().is_some_and(|m| m.starts_with("zsg-fixture@")), "the answer names the bundle version: {body}");
    assert_box(&body["boxes"][0], [320.0, 240.0, 480.0, 360.0]);
    let score = body["boxes"][0]["score"].as_f64().unwrap();
    assert!(score > 0.99 && score <= 1.0);
    for k in ["preprocess", "queue", "inference", "total"] {
        assert!(body["timing_ms"][k].as_f64().unwrap() >= 0.0);
    }
    let s3 = 2f64.powf(2.0 / 3.0);
    let (_, body, _) = post(&s, form(jpeg_with_square(640, 480, 320, 240, 480, 360), "the red mug")).await;
    assert_box(&body["boxes"][0], [400.0 - 80.0 * s3, 300.0 - 60.0 * s3, 400.0 + 80.0 * s3, 300.0 + 60.0 * s3]);
    assert_eq!(body["tokens"], serde_json::json!(["the", "red", "mug"]));
    // Unknown words are listed back; top_k returns distinct boxes best first; min_score filters.
    let f = form(square(), "zqxjkw mug").text("top_k", "3");
    let (_, body, _) = post(&s, f).await;
    assert_eq!(body["unknown_words"], serde_json::json!(["zqxjkw"]));
    let boxes = body["boxes"].as_array().unwrap();
    assert_eq!(boxes.len(), 3);
    assert!(boxes.windows(2).all(|w| w[0]["score"].as_f64() >= w[1]["score"].as_f64()));
    let (_, body, _) = post(&s, form(square(), "mug").text("top_k", "5").text("min_score", "0.9")).await;
    assert!(body["boxes"].as_array().unwrap().iter().all(|b| b["score"].as_f64().unwrap() >= 0.9));
    // Moving the square moves the box: cell (column 0, row 1).
    let (_, body, _) = post(&s, form(png_with_square(640, 480, 0, 120, 160, 240), "mug").text("clahe", "false")).await;
    assert_box(&body["boxes"][0], [0.0, 120.0, 160.0, 240.0]);
}

#[tokio::test]
async fn a_phrase_whose_noun_the_model_cannot_read_is_never_found_whatever_its_script() {
    let s = Server::start(&[]);
    let (_, known, _) = post(&s, form(square(), "the red mug")).await;
    assert_eq!(known["found"].as_bool(), Some(true), "the known phrase is found: {known}");
    // The fixture has no calibration: every box it ranks would pass, so only the rule stops them.
    for q in ["xyzzy", "the red xyzzy on the left", "mug xyzzy", "青い懐中電灯", "красная кружка", "الكوب الأحمر"] {
        let (st, body, _) = post(&s, form(square(), q)).await;
        assert_eq!(st, 200, "{q}: {body}");
        assert_eq!((body["found"].as_bool(), body["route"].as_str()), (Some(false), Some("unknown_noun")), "{q}: {body}");
        assert!(body["boxes"].as_array().unwrap().is_empty(), "{q}: {body}");
        let unknown = body["unknown_words"].as_array().unwrap();
        let warning = body["warnings"][0].as_str().unwrap_or_default();
        assert!(!unknown.is_empty() && unknown.iter().all(|u| warning.contains(u.as_str().unwrap())), "{q}: the warning names the words: {body}");
    }
}

/// The JSON with its `timing_ms` object cut out (the one part that differs run to run).
fn without_timing(json: &str) -> String {
    let start = json.find(r#","timing_ms":{"#).unwrap_or_else(|| panic!("no timing_ms in {json}"));
    let end = start + json[start..].find('}').unwrap() + 1;
    format!("{}{}", &json[..start], &json[end..])
}

#[tokio::test]
async fn zsg_ground_prints_byte_for_byte_what_post_ground_returns() {
    let s = Server::start(&[]);
    let dir = tempfile::tempdir().unwrap();
    let (image, depth) = (dir.path().join("frame.png"), dir.path().join("depth.png"));
    std::fs::write(&image, square()).unwrap();
    // A table at 1 m with a box standing out of it where the square is: a cloud for the best box.
    let depth_png = image::ImageBuffer::from_fn(640, 480, |x, y| image::Luma([if (320..480).contains(&x) && (240..360).contains(&y) { 900u16 } else { 1000u16 }]));
    depth_png.save(&depth).unwrap();
    for (query, top_k, with_depth) in [("the mug zqxjkw", "3", false), ("mug", "2", true)] {
        let mut f = form(square(), query).text("top_k", top_k);
        let mut args = vec![
            "ground".to_string(),
            "--model".into(),
            fixture_bundle().display().to_string(),
            "--image".into(),
            image.display().to_string(),
            "--query".into(),
            query.into(),
            "--top-k".into(),
            top_k.into(),
        ];
        if with_depth {
            f = f.part("depth", Part::bytes(std::fs::read(&depth).unwrap()).file_name("depth.png"));
            args.extend(["--depth".into(), depth.display().to_string()]);
        }
        let http = client().post(s.url("/ground")).multipart(f).send().await.unwrap().text().await.unwrap();
        let cli = std::process::Command::new(env!("CARGO_BIN_EXE_zsg")).args(&args).output().unwrap();
        assert!(cli.status.success(), "{}", String::from_utf8_lossy(&cli.stderr));
        let cli = String::from_utf8(cli.stdout).unwrap();
        assert!(!with_depth || http.contains(r#""cloud":{"#), "no cloud in {http}");
        assert_eq!(without_timing(cli.trim_end()), without_timing(&http));
    }
}

#[tokio::test]
async fn suspicious_input_is_flagged_or_refused_with_the_reason() {
    let s = Server::start(&[]);
    let png = |img: image::DynamicImage| {
        let mut out = std::io::Cursor::new(Vec::new());
        img.write_to(&mut out, image::ImageFormat::Png).unwrap();
        out.into_inner()
    };
    // A depth frame where the colour frame belongs: refused, saying which field it belongs in.
    let depth = png(image::DynamicImage::ImageLuma16(image::ImageBuffer::from_pixel(64, 48, image::Luma([1000u16]))));
    let (st, body, _) = post(&s, form(depth.clone(), "mug")).await;
    assert_eq!((st, body["error_type"].as_str()), (422, Some("invalid_image")), "{body}");
    assert!(body["error"].as_str().unwrap().contains("as `depth`"), "{body}");
    // A grey image is grounded, with a warning; a colour one has none.
    let grey = png(image::DynamicImage::ImageLuma8(image::ImageBuffer::from_pixel(64, 48, image::Luma([128u8]))));
    let (st, body, _) = post(&s, form(grey, "mug")).await;
    assert_eq!(st, 200, "{body}");
    assert!(body["warnings"][0].as_str().unwrap().contains("one channel"), "{body}");
    let (_, body, _) = post(&s, form(square(), "mug")).await;
    assert!(body.get("warnings").is_none(), "{body}");
    // A camera_info distortion that back-projection does not apply is reported.
    let depth_frame = png(image::DynamicImage::ImageLuma16(image::ImageBuffer::from_pixel(640, 480, image::Luma([1000u16]))));
    let info = r#"{"K": [570, 0, 320, 0, 570, 240, 0, 0, 1], "D": [0.12, -0.3, 0, 0, 0]}"#;
    let f = form(square(), "mug").part("depth", Part::bytes(depth_frame).file_name("d.png")).text("camera_info", info);
    let (st, body, _) = post(&s, f).await;
    assert_eq!(st, 200, "{body}");
    assert!(body["warnings"].as_array().unwrap().iter().any(|w| w.as_str().unwrap().contains("distortion")), "{body}");
}

#[tokio::test]
async fn a_calibrated_bundle_answers_not_found_under_its_threshold_and_a_request_can_move_it() {
    // Calibration as Platt scaling: confidence = sigmoid(a·logit + b). With b = -20 the fixture's
    // confident box (score 0.99995, a logit of about 10) falls short of the bundle's threshold 0.5.
    let strict = edited_fixture(|m| m["boxes"]["confidence"] = serde_json::json!({"a": 1.0, "b": -20.0, "min_confidence": 0.5}));
    let s = Server::start_bundle(strict.path(), &[], true);
    let (st, body, _) = post(&s, form(square(), "mug")).await;
    assert_eq!(st, 200, "{body}");
    assert_eq!(body["found"], false, "{body}");
    assert_eq!(body["boxes"], serde_json::json!([]));
    let best = body["best_confidence"].as_f64().unwrap();
    assert!(best > 0.0 && best < 0.5, "{body}");
    // The request's own threshold: under the best confidence, the box comes back with it.
    let (_, body, _) = post(&s, form(square(), "mug").text("min_confidence", format!("{}", best * 0.9))).await;
    assert_eq!(body["found"], true, "{body}");
    assert_box(&body["boxes"][0], [320.0, 240.0, 480.0, 360.0]);
    assert!((body["boxes"][0]["confidence"].as_f64().unwrap() - best).abs() < 1e-6);
    let (st, body, _) = post(&s, form(square(), "mug").text("min_confidence", "1.5")).await;
    assert_eq!((st, body["error_type"].as_str()), (422, Some("invalid_field")), "{body}");
    assert!(body["error"].as_str().unwrap().contains("min_confidence"), "{body}");
    // The fixture itself has no calibration: every answer is found, and a threshold is refused.
    let plain = Server::start(&[]);
    let (_, body, _) = post(&plain, form(square(), "mug")).await;
    assert_eq!(body["found"], true);
    assert!(body.get("best_confidence").is_none() && body["boxes"][0].get("confidence").is_none(), "{body}");
    let (st, body, _) = post(&plain, form(square(), "mug").text("min_confidence", "0.5")).await;
    assert_eq!(st, 422, "{body}");
    assert!(body["error"].as_str().unwrap().contains("no calibrated confidence"), "{body}");
}

#[tokio::test]
async fn every_bad_input_gets_its_status_and_error_type() {
    let s = Server::start(&["--body-limit", "300000"]);
    let bytes = |b: Vec<u8>| Part::bytes(b).file_name("x.png");
    let full = square();
    let jpeg = jpeg_with_square(320, 240, 100, 80, 200, 160);
    let cases: Vec<(&str, Form, u16, &str)> = vec![
        ("missing image", Form::new().text("query", "mug"), 400, "missing_field"),
        ("missing query", Form::new().part("image", bytes(full.clone())), 400, "missing_field"),
        ("non-UTF-8 query", Form::new().part("image", bytes(full.clone())).part("query", Part::bytes(vec![0x66, 0xff, 0xfe])), 400, "invalid_utf8"),
        ("unknown field", form(full.clone(), "mug").text("qurey", "x"), 422, "unknown_field"),
        ("zero-byte image", form(vec![], "mug"), 422, "empty_image"),
        ("text as image", form(b"this is not an image".to_vec(), "mug"), 422, "invalid_image"),
        ("truncated PNG", form(full[..full.len() / 3].to_vec(), "mug"), 422, "invalid_image"),
        ("truncated JPEG", form(jpeg[..jpeg.len() / 2].to_vec(), "mug"), 422, "invalid_image"),
        ("mask without depth", form(full.clone(), "mug").text("mask", "true"), 422, "needs_depth"),
        ("decompression bomb", form(png_header_claiming(20000, 20000), "mug"), 413, "image_too_large"),
        ("body over the limit", form(vec![7u8; 400_000], "mug"), 413, "payload_too_large"),
        ("empty query", form(full.clone(), "   "), 422, "empty_query"),
        ("punctuation query", form(full.clone(), "?!"), 422, "empty_query"),
        ("emoji query", form(full.clone(), "🦒🦒"), 422, "empty_query"),
        ("10 kB query", form(full.clone(), &"mug ".repeat(2500)), 422, "query_too_long"),
        ("51 words", form(full.clone(), &"mug ".repeat(51)), 422, "query_too_long"),
        ("top_k not a number", form(full.clone(), "mug").text("top_k", "abc"), 422, "invalid_field"),
        ("min_score out of range", form(full.clone(), "mug").text("min_score", "2"), 422, "invalid_field"),
        ("clahe not a boolean", form(full.clone(), "mug").text("clahe", "sometimes"), 422, "invalid_field"),
    ];
    for (what, f, status, kind) in cases {
        let (st, body, _) = post(&s, f).await;
        assert_eq!((st, body["error_type"].as_str()), (status, Some(kind)), "{what}: {body}");
        assert!(body["error"].as_str().is_some_and(|e| e.len() > 10), "{what}: no readable message");
        if kind == "empty_query" && what != "empty query" {
            assert!(body["error"].as_str().is_some_and(|e| e.contains("no words") && e.contains("name the object")), "{what}: {body}");
        }
    }
    // A rollback with nothing to go back to tried no bundle: it says so, not that one failed.
    let r = client().post(s.url("/model/rollback")).send().await.unwrap();
    let body: Value = r.json().await.unwrap();
    assert_eq!(body["error_type"], "no_previous_model");
    let said = body["error"].as_str().unwrap();
    assert!(said.starts_with("no earlier bundle to roll back to") && !said.contains("not put in service"), "{said}");
    let r = client().post(s.url("/ground")).header("content-type", "application/json").body("{\"query\":\"mug\"}").send().await.unwrap();
    assert_eq!(r.status().as_u16(), 400);
    assert_eq!(r.json::<Value>().await.unwrap()["error_type"], "invalid_multipart");
    let r = client().get(s.url("/nope")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 404);
    assert_eq!(r.json::<Value>().await.unwrap()["error_type"], "not_found");
}

#[tokio::test]
async fn two_hundred_malformed_requests_then_a_good_one_is_still_answered() {
    let s = Server::start(&["--body-limit", "1000000"]);
    let full = square();
    let c = client();
    let mut statuses = std::collections::BTreeMap::new();
    for i in 0..200usize {
        let f = match i % 8 {
            0 => form(full[..(i * 37) % full.len()].to_vec(), "mug"),
            1 => form(vec![], "mug"),
            2 => form(format!("not an image {i}").into_bytes(), "mug"),
            3 => form(png_header_claiming(20000 + i as u32, 20000), "mug"),
            4 => form(full.clone(), &"x".repeat(10_000)),
            5 => Form::new().part("image", Part::bytes(full.clone())).part("query", Part::bytes(vec![0xc3, 0x28, i as u8 | 0x80])),
            6 => Form::new().text("query", "mug"),
            _ => Form::new().part("image", Part::bytes(full.clone())),
        };
        let r = c.post(s.url("/ground")).multipart(f).send().await.unwrap();
        let st = r.status().as_u16();
        let body: Value = r.json().await.expect("error bodies are JSON");
        assert!((400..500).contains(&st), "request {i}: status {st} {body}");
        assert!(body["error_type"].is_string(), "request {i}: {body}");
        *statuses.entry(st).or_insert(0) += 1;
    }
    assert!(statuses.len() >= 3, "{statuses:?}");
    let (st, body, _) = post(&s, form(full, "mug")).await;
    assert_eq!(st, 200);
    assert_box(&body["boxes"][0], [320.0, 240.0, 480.0, 360.0]);
}

#[tokio::test]
async fn bearer_token_guards_inference_routes_only() {
    let s = Server::start(&["--api-key", "s3cret"]);
    let (st, body, _) = post(&s, form(square(), "mug")).await;
    assert_eq!((st, body["error_type"].as_str()), (401, Some("unauthorized")));
    let r = client().post(s.url("/ground")).bearer_auth("wrong").multipart(form(square(), "mug")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 401);
    let r = client().post(s.url("/ground")).bearer_auth("s3cret").multipart(form(square(), "mug")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    // The scheme's name is case-insensitive.
    let r = client().post(s.url("/ground")).header("authorization", "bearer s3cret").multipart(form(square(), "mug")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(client().get(s.url("/ws")).send().await.unwrap().status().as_u16(), 401);
    assert_eq!(client().get(s.url("/healthz")).send().await.unwrap().status().as_u16(), 200);
    let metrics = client().get(s.url("/metrics")).send().await.unwrap().text().await.unwrap();
    for line in
        ["zsg_requests_total{outcome=\"unauthorized\",route=\"ground\"} 2", "zsg_requests_total{outcome=\"unauthorized\",route=\"ws\"} 1", "zsg_requests_total{outcome=\"ok\",route=\"ground\"} 2"]
    {
        assert!(metrics.contains(line), "{line} missing from\n{metrics}");
    }
}

#[tokio::test]
async fn a_full_queue_answers_429_with_retry_after_and_batches_form_under_load() {
    let s = Server::start(&["--max-queue", "1", "--max-batch", "1", "--test-inference-delay-ms", "300"]);
    let futs: Vec<_> = (0..8)
        .map(|_| {
            let url = s.url("/ground");
            tokio::spawn(async move {
                let r = client().post(url).multipart(form(square(), "mug")).send().await.unwrap();
                (r.status().as_u16(), r.headers().get("retry-after").cloned())
            })
        })
        .collect();
    let mut got = Vec::new();
    for f in futs {
        got.push(f.await.unwrap());
    }
    assert!(got.iter().any(|(s, _)| *s == 200), "{got:?}");
    assert!(got.iter().any(|(s, h)| *s == 429 && h.as_ref().is_some_and(|v| v == "1")), "{got:?}");
    drop(s);
    // One instance whose batches take a while: the requests behind the first queue up and share.
    let s = Server::start(&["--max-batch", "8", "--max-wait-us", "50000", "--instances", "1", "--solo-threads", "0", "--test-inference-delay-ms", "100"]);
    let futs: Vec<_> = (0..8)
        .map(|_| {
            let url = s.url("/ground");
            tokio::spawn(async move { client().post(url).multipart(form(square(), "mug")).send().await.unwrap().json::<Value>().await.unwrap() })
        })
        .collect();
    let mut biggest = 0;
    for f in futs {
        biggest = biggest.max(f.await.unwrap()["batch_size"].as_u64().unwrap());
    }
    assert!(biggest > 1, "eight concurrent requests never shared a batch");
    let metrics = client().get(s.url("/metrics")).send().await.unwrap().text().await.unwrap();
    assert!(metrics.contains("zsg_requests_total{outcome=\"ok\",route=\"ground\"} 8"), "{metrics}");
    assert!(metrics.contains("zsg_batch_size_bucket") && metrics.contains("zsg_queue_depth"));
}

#[tokio::test]
async fn a_request_the_server_cannot_take_is_refused_before_its_image_is_read() {
    // Room for one running and one queued request; both taken by slow inferences.
    let s = Server::start(&["--max-queue", "1", "--max-batch", "1", "--test-inference-delay-ms", "600"]);
    let held: Vec<_> = (0..2)
        .map(|_| {
            let url = s.url("/ground");
            tokio::spawn(async move { client().post(url).multipart(form(square(), "mug")).send().await.unwrap().status().as_u16() })
        })
        .collect();
    tokio::time::sleep(Duration::from_millis(200)).await;
    // Not an image at all: a server that decoded it first would answer 422.
    let (st, body, headers) = post(&s, form(b"not an image".to_vec(), "mug")).await;
    assert_eq!((st, body["error_type"].as_str()), (429, Some("queue_full")), "{body}");
    assert_eq!(headers.get("retry-after").map(|v| v.to_str().unwrap().to_string()), Some("1".into()));
    for h in held {
        assert_eq!(h.await.unwrap(), 200);
    }
    // And the server answers normally right after.
    let (st, body, _) = post(&s, form(b"not an image".to_vec(), "mug")).await;
    assert_eq!((st, body["error_type"].as_str()), (422, Some("invalid_image")), "{body}");
}

#[tokio::test]
async fn two_model_instances_serve_the_same_answers() {
    let one = Server::start(&[]);
    let two = Server::start(&["--instances", "2", "--threads", "1"]);
    let (a, b) = (post(&one, form(square(), "the red mug")).await, post(&two, form(square(), "the red mug")).await);
    assert_eq!((a.0, b.0), (200, 200));
    assert_eq!(a.1["boxes"], b.1["boxes"]);
}

#[tokio::test]
async fn not_ready_is_503_and_deadlines_are_504() {
    let s = Server::start_with(&["--test-inference-delay-ms", "3000"], false);
    let (st, body, _) = post(&s, form(square(), "mug")).await;
    assert_eq!((st, body["error_type"].as_str()), (503, Some("not_ready")), "{body}");
    assert_eq!(client().get(s.url("/readyz")).send().await.unwrap().status().as_u16(), 503);
    assert_eq!(client().get(s.url("/healthz")).send().await.unwrap().status().as_u16(), 200);
    drop(s);
    let s = Server::start(&["--test-inference-delay-ms", "400", "--request-timeout-ms", "150"]);
    let (st, body, _) = post(&s, form(square(), "mug")).await;
    assert_eq!((st, body["error_type"].as_str()), (504, Some("timeout")), "{body}");
}

#[tokio::test]
async fn sigterm_turns_readiness_off_and_drains_in_flight_requests() {
    let s = Server::start(&["--test-inference-delay-ms", "800", "--max-wait-us", "0"]);
    let url = s.url("/ground");
    let inflight = tokio::spawn(async move { client().post(url).multipart(form(square(), "mug")).send().await.map(|r| r.status().as_u16()) });
    tokio::time::sleep(Duration::from_millis(300)).await;
    let pid = s.child.id().to_string();
    assert!(std::process::Command::new("kill").args(["-TERM", &pid]).status().unwrap().success());
    let t = Instant::now();
    assert_eq!(inflight.await.unwrap().unwrap(), 200, "the in-flight request was cut off");
    let mut s = s;
    let status = loop {
        if let Some(st) = s.child.try_wait().unwrap() {
            break st;
        }
        assert!(t.elapsed() < Duration::from_secs(10), "server did not exit after draining");
        tokio::time::sleep(Duration::from_millis(50)).await;
    };
    assert!(status.success(), "exit status {status}");
    let said: Vec<String> = s.lines.try_iter().collect();
    assert!(said.iter().any(|l| l.contains("readiness off")), "{said:?}");
}

#[tokio::test]
async fn a_request_that_was_arriving_when_sigterm_came_is_answered_not_refused() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let s = Server::start(&[]);
    let addr = s.url("").trim_start_matches("http://").trim_end_matches('/').to_string();
    let boundary = "zsg-drain-test";
    let mut body = format!("--{boundary}\r\nContent-Disposition: form-data; name=\"image\"; filename=\"f.png\"\r\nContent-Type: image/png\r\n\r\n").into_bytes();
    body.extend(square());
    body.extend(format!("\r\n--{boundary}\r\nContent-Disposition: form-data; name=\"query\"\r\n\r\nmug\r\n--{boundary}--\r\n").into_bytes());
    // Half its head before the signal (the connection is accepted and the request under way),
    // the rest after: a balancer sent it before readiness went off.
    let mut c = tokio::net::TcpStream::connect(&addr).await.unwrap();
    c.write_all(format!("POST /ground HTTP/1.1\r\nHost: {addr}\r\n").as_bytes()).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(std::process::Command::new("kill").args(["-TERM", &s.child.id().to_string()]).status().unwrap().success());
    tokio::time::sleep(Duration::from_millis(100)).await;
    c.write_all(format!("Content-Type: multipart/form-data; boundary={boundary}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n", body.len()).as_bytes()).await.unwrap();
    c.write_all(&body).await.unwrap();
    let mut got = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(10), c.read_to_end(&mut got)).await;
    let text = String::from_utf8_lossy(&got);
    assert!(text.starts_with("HTTP/1.1 200"), "{text}");
}

/// Sends `head` (a request without its body) on a fresh connection and reads the answer.
async fn raw_exchange(s: &Server, head: &str) -> (u16, String, Value) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let addr = s.url("").trim_start_matches("http://").trim_end_matches('/').to_string();
    let mut c = tokio::net::TcpStream::connect(&addr).await.unwrap();
    c.write_all(head.as_bytes()).await.unwrap();
    let mut got = Vec::new();
    let _ = tokio::time::timeout(Duration::from_secs(2), c.read_to_end(&mut got)).await;
    let text = String::from_utf8_lossy(&got).to_string();
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let status = head.get(9..12).and_then(|s| s.parse().ok()).unwrap_or(0);
    (status, head.to_ascii_lowercase(), serde_json::from_str(body).unwrap_or(Value::Null))
}

#[tokio::test]
async fn every_error_of_every_route_is_the_one_json_shape() {
    let s = Server::start(&[]);
    let c = client();
    let cases: Vec<(&str, reqwest::RequestBuilder, u16, &str)> = vec![
        ("no such route", c.get(s.url("/nope")), 404, "not_found"),
        ("another method on /ground", c.put(s.url("/ground")), 405, "method_not_allowed"),
        ("another method on /healthz", c.post(s.url("/healthz")), 405, "method_not_allowed"),
        ("a bad query string", c.post(s.url("/ground?box=-1")).multipart(form(square(), "mug")), 422, "invalid_field"),
        ("an option in the query string", c.post(s.url("/ground?top_k=3")).multipart(form(square(), "mug")), 422, "invalid_field"),
        ("an unknown query parameter", c.post(s.url("/ground?foo=bar")).multipart(form(square(), "mug")), 422, "invalid_field"),
        ("GET /ws without a handshake", c.get(s.url("/ws")), 426, "not_a_websocket"),
        ("a sample id that is not a number", c.get(s.url("/samples/abc/rgb.png")), 404, "not_found"),
    ];
    for (what, req, status, kind) in cases {
        let r = req.send().await.unwrap();
        assert_eq!(r.status().as_u16(), status, "{what}");
        let allow = r.headers().get("allow").map(|v| v.to_str().unwrap().to_string());
        assert_eq!(r.headers().get("content-type").unwrap(), "application/json", "{what}");
        let body: Value = r.json().await.unwrap();
        assert_eq!(body["error_type"], kind, "{what}: {body}");
        assert!(body["error"].as_str().is_some_and(|m| !m.is_empty()), "{what}: {body}");
        if status == 405 {
            assert!(allow.is_some_and(|a| a.contains("GET") || a.contains("POST")), "{what}: a 405 says which methods the route takes");
        }
    }
    // A body announced over the limit is refused at once, before any of it is sent.
    let t = Instant::now();
    let (status, head, body) = raw_exchange(&s, "POST /ground HTTP/1.1\r\nhost: x\r\ncontent-type: multipart/form-data; boundary=b\r\ncontent-length: 1073741824\r\n\r\n").await;
    assert_eq!((status, body["error_type"].as_str()), (413, Some("payload_too_large")), "{head}");
    assert!(t.elapsed() < Duration::from_secs(2), "the 413 took {:?}", t.elapsed());
}

/// Whether the server has closed `c` (a read returns end-of-stream) within `within`.
async fn closed_within(c: &mut tokio::net::TcpStream, within: Duration) -> bool {
    use tokio::io::AsyncReadExt;
    let mut buf = [0u8; 1024];
    let until = tokio::time::Instant::now() + within;
    loop {
        match tokio::time::timeout_at(until, c.read(&mut buf)).await {
            Ok(Ok(0) | Err(_)) => return true,
            Ok(Ok(_)) => continue, // an error answer before the close is fine
            Err(_) => return false,
        }
    }
}

#[tokio::test]
async fn slow_header_senders_are_closed_at_the_header_timeout_while_others_are_served() {
    use tokio::io::AsyncWriteExt;
    let s = Server::start(&["--header-timeout-s", "1"]);
    let addr = s.url("").trim_start_matches("http://").trim_end_matches('/').to_string();
    let mut slow = Vec::new();
    for _ in 0..200 {
        let mut c = tokio::net::TcpStream::connect(&addr).await.unwrap();
        c.write_all(b"POST /ground HTTP/1.1\r\nhost: x\r\n").await.unwrap();
        slow.push(c);
    }
    let start = Instant::now();
    // Served throughout.
    assert_eq!(client().get(s.url("/healthz")).send().await.unwrap().status().as_u16(), 200);
    for c in &mut slow {
        assert!(closed_within(c, Duration::from_secs(4)).await, "a connection trickling its headers stayed open {:?}", start.elapsed());
    }
    assert!(start.elapsed() < Duration::from_secs(4), "closing took {:?}", start.elapsed());
    assert_eq!(client().get(s.url("/healthz")).send().await.unwrap().status().as_u16(), 200);
}

#[tokio::test]
async fn a_body_sent_too_slowly_is_refused_at_the_request_deadline_and_frees_its_place() {
    let s = Server::start(&["--request-timeout-ms", "1000", "--max-queue", "1", "--max-batch", "1"]);
    let t = Instant::now();
    // Announces 100 kB and sends the first part of the form only.
    let head = "POST /ground HTTP/1.1\r\nhost: x\r\ncontent-type: multipart/form-data; boundary=b\r\ncontent-length: 100000\r\n\r\n--b\r\ncontent-disposition: form-data; name=\"query\"\r\n\r\nmug\r\n--b\r\n";
    let (status, head, body) = raw_exchange(&s, head).await;
    assert_eq!((status, body["error_type"].as_str()), (408, Some("request_timeout")), "{head}");
    assert!(t.elapsed() < Duration::from_secs(3), "took {:?}", t.elapsed());
    // Its place in the server is free again.
    let (st, _, _) = post(&s, form(square(), "mug")).await;
    assert_eq!(st, 200);
}

#[tokio::test]
async fn connections_over_the_cap_are_closed_at_once() {
    let s = Server::start(&["--max-connections", "2", "--header-timeout-s", "30"]);
    let addr = s.url("").trim_start_matches("http://").trim_end_matches('/').to_string();
    let held = [tokio::net::TcpStream::connect(&addr).await.unwrap(), tokio::net::TcpStream::connect(&addr).await.unwrap()];
    let mut third = tokio::net::TcpStream::connect(&addr).await.unwrap();
    assert!(closed_within(&mut third, Duration::from_secs(2)).await, "a third connection over a cap of 2 stayed open");
    drop(held);
    tokio::time::sleep(Duration::from_millis(200)).await;
    assert_eq!(client().get(s.url("/healthz")).send().await.unwrap().status().as_u16(), 200, "slots come back when connections close");
}

#[tokio::test]
async fn uploads_and_decoded_frames_are_held_within_their_memory_budgets() {
    use tokio::io::AsyncWriteExt;
    let s = Server::start(&["--frame-budget-mib", "2", "--upload-budget-mib", "1"]);
    // A frame whose decoding could never fit the frame budget is refused, naming the setting.
    let (st, body, _) = post(&s, form(png_with_square(1024, 1024, 0, 0, 512, 512), "mug")).await;
    assert_eq!((st, body["error_type"].as_str()), (413, Some("image_too_large")), "{body}");
    assert!(body["error"].as_str().unwrap().contains("ZSG_FRAME_BUDGET_MIB"), "{body}");
    let (st, _, _) = post(&s, form(square(), "mug")).await;
    assert_eq!(st, 200, "a frame that fits is served");
    // A body that could never fit the upload budget is refused before it is read.
    let (status, head, body) = raw_exchange(&s, "POST /ground HTTP/1.1\r\nhost: x\r\ncontent-type: multipart/form-data; boundary=b\r\ncontent-length: 2000000\r\n\r\n").await;
    assert_eq!((status, body["error_type"].as_str()), (413, Some("image_too_large")), "{head}");
    assert!(body["error"].as_str().unwrap().contains("ZSG_UPLOAD_BUDGET_MIB"), "{body}");
    // While one upload holds most of the budget, another that does not fit is told to retry.
    let addr = s.url("").trim_start_matches("http://").trim_end_matches('/').to_string();
    let mut holder = tokio::net::TcpStream::connect(&addr).await.unwrap();
    holder.write_all(b"POST /ground HTTP/1.1\r\nhost: x\r\ncontent-type: multipart/form-data; boundary=b\r\ncontent-length: 800000\r\n\r\n--b\r\n").await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (status, head, body) = raw_exchange(&s, "POST /ground HTTP/1.1\r\nhost: x\r\ncontent-type: multipart/form-data; boundary=b\r\ncontent-length: 500000\r\n\r\n").await;
    assert_eq!((status, body["error_type"].as_str()), (429, Some("queue_full")), "{head}");
    assert!(head.contains("retry-after: 1"), "{head}");
    // The holder gone, its bytes come back.
    drop(holder);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let (st, _, _) = post(&s, form(square(), "mug")).await;
    assert_eq!(st, 200);
}

#[tokio::test]
async fn cors_is_closed_by_default_and_opens_for_listed_origins() {
    let s = Server::start(&[]);
    let r = client().get(s.url("/healthz")).header("origin", "http://example.test").send().await.unwrap();
    assert!(r.headers().get("access-control-allow-origin").is_none());
    drop(s);
    // An empty origin list, as an empty ZSG_CORS_ORIGINS gives, is closed too: no CORS layer.
    let s = Server::start(&["--cors-origins", ""]);
    let r = client().request(reqwest::Method::OPTIONS, s.url("/ground")).header("origin", "http://example.test").header("access-control-request-method", "POST").send().await.unwrap();
    assert!(r.headers().get("access-control-allow-origin").is_none() && r.headers().get("vary").is_none(), "{:?}", r.headers());
    drop(s);
    let s = Server::start(&["--cors-origins", "http://example.test"]);
    let r = client().get(s.url("/healthz")).header("origin", "http://example.test").send().await.unwrap();
    assert_eq!(r.headers().get("access-control-allow-origin").unwrap(), "http://example.test");
    let r = client().get(s.url("/healthz")).header("origin", "http://evil.test").send().await.unwrap();
    assert!(r.headers().get("access-control-allow-origin").is_none());
}

#[tokio::test]
async fn served_openapi_equals_the_committed_file_and_docs_and_info_are_up() {
    let s = Server::start(&[]);
    let served = client().get(s.url("/openapi.json")).send().await.unwrap().text().await.unwrap();
    let committed = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/openapi/openapi.json")).unwrap();
    assert!(served == committed, "served spec differs from openapi/openapi.json: run `make openapi`");
    let doc: Value = serde_json::from_str(&served).unwrap();
    assert!(doc["openapi"].as_str().unwrap().starts_with("3.1"));
    let docs = client().get(s.url("/docs/")).send().await.unwrap();
    assert_eq!(docs.status().as_u16(), 200);
    assert!(docs.text().await.unwrap().contains("swagger"));
    let info: Value = client().get(s.url("/info")).send().await.unwrap().json().await.unwrap();
    assert_eq!(info["model_name"], "zsg-fixture");
    assert!(info["model"].as_str().is_some_and(|m| m.starts_with("zsg-fixture@") && m.len() == "zsg-fixture@".len() + 12), "{info}");
    assert_eq!(info["anchors"], 144);
    assert_eq!(info["limits"]["body_bytes"], 32 * 1024 * 1024);
}

#[test]
fn zsg_probe_exits_0_on_a_healthy_route_and_names_what_answered_otherwise() {
    let s = Server::start(&[]);
    let probe = |path: &str| std::process::Command::new(env!("CARGO_BIN_EXE_zsg")).args(["probe", &s.url(path)]).output().unwrap();
    assert!(probe("/healthz").status.success());
    // Without a URL it asks /healthz at the port the server itself reads.
    let port = s.url("").rsplit(':').next().unwrap().to_string();
    let own = std::process::Command::new(env!("CARGO_BIN_EXE_zsg")).arg("probe").env("ZSG_PORT", &port).output().unwrap();
    assert!(own.status.success(), "{}", String::from_utf8_lossy(&own.stderr));
    let missing = probe("/no-such-route");
    assert_eq!(missing.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&missing.stderr).contains("404"), "{}", String::from_utf8_lossy(&missing.stderr));
}

#[tokio::test]
async fn an_option_sent_in_the_query_string_is_refused_saying_it_is_a_form_field() {
    let s = Server::start(&[]);
    let r = client().post(s.url("/ground?top_k=3")).multipart(form(square(), "mug")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 422);
    let body: Value = r.json().await.unwrap();
    let msg = body["error"].as_str().unwrap();
    assert!(msg.contains("top_k") && msg.contains("form field"), "{body}");
    // The parameters it does take still work.
    let r = client().post(s.url("/ground?format=json&box=0")).multipart(form(square(), "mug")).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 200);
}

/// Every guarded route with a request that changes nothing: (method, path, body, administration?).
const GUARDED: &[(&str, &str, &str, bool)] = &[
    ("POST", "/ground", "", false),
    ("GET", "/ws", "", false),
    ("GET", "/captures", "", false),
    ("GET", "/captures/nope", "", false),
    ("GET", "/captures/nope/image", "", false),
    ("POST", "/captures", "", true),
    ("DELETE", "/captures/nope", "", true),
    ("POST", "/finetune", r#"{"steps":0}"#, true),
    ("GET", "/finetune", "", true),
    ("DELETE", "/finetune", "", true),
    ("POST", "/model/reload", r#"{"dir":"/no/such/bundle"}"#, true),
    ("POST", "/model/rollback", "", true),
];

/// The status and error type of each guarded route asked with `key`.
async fn guarded(s: &Server, key: Option<&str>) -> Vec<(&'static str, &'static str, u16, String)> {
    let mut out = Vec::new();
    for &(method, path, body, _) in GUARDED {
        let mut r = client().request(method.parse().unwrap(), s.url(path)).header("content-type", "application/json").body(body);
        if let Some(k) = key {
            r = r.bearer_auth(k);
        }
        let r = r.send().await.unwrap();
        let status = r.status().as_u16();
        let kind = r.json::<Value>().await.ok().and_then(|v| v["error_type"].as_str().map(str::to_string)).unwrap_or_default();
        out.push((method, path, status, kind));
    }
    out
}

/// Whether each answer is what `want` (given the route's role) says: "open" = past the guard.
fn roles_hold(answers: &[(&str, &str, u16, String)], want: impl Fn(bool) -> &'static str) {
    for ((method, path, status, kind), &(.., admin)) in answers.iter().zip(GUARDED) {
        let got = match (*status, kind.as_str()) {
            (401, "unauthorized") => "401",
            (403, "forbidden") => "403 forbidden",
            (403, "administration_off") => "403 off",
            (401 | 403, other) => panic!("{method} {path}: {status} {other}"),
            _ => "open",
        };
        assert_eq!(got, want(admin), "{method} {path} answered {status} {kind}");
    }
}

#[tokio::test]
async fn each_role_opens_its_own_routes_and_the_grounding_key_opens_no_administration() {
    let s = Server::start(&["--api-key", "ground-key", "--admin-key", "admin-key"]);
    roles_hold(&guarded(&s, None).await, |_| "401");
    roles_hold(&guarded(&s, Some("wrong")).await, |_| "401");
    roles_hold(&guarded(&s, Some("ground-key")).await, |admin| if admin { "403 forbidden" } else { "open" });
    roles_hold(&guarded(&s, Some("admin-key")).await, |_| "open");
    let metrics = client().get(s.url("/metrics")).send().await.unwrap().text().await.unwrap();
    assert!(metrics.contains(r#"zsg_requests_total{outcome="forbidden",route="model/reload"} 1"#), "{metrics}");
}

#[tokio::test]
async fn beyond_loopback_without_an_admin_key_administration_is_off_and_grounding_is_not() {
    let s = Server::start(&["--host", "0.0.0.0"]);
    roles_hold(&guarded(&s, None).await, |admin| if admin { "403 off" } else { "open" });
    roles_hold(&guarded(&s, Some("anything")).await, |admin| if admin { "403 off" } else { "open" });
    let info: Value = client().get(s.url("/info")).send().await.unwrap().json().await.unwrap();
    assert_eq!(info["administration"], "off");
    let r = client().post(s.url("/model/rollback")).send().await.unwrap();
    assert!(r.json::<Value>().await.unwrap()["error"].as_str().unwrap().contains("ZSG_ADMIN_KEY"));
}

#[tokio::test]
async fn beyond_loopback_the_admin_key_opens_administration() {
    let s = Server::start(&["--host", "0.0.0.0", "--admin-key", "admin-key"]);
    roles_hold(&guarded(&s, None).await, |admin| if admin { "401" } else { "open" });
    roles_hold(&guarded(&s, Some("admin-key")).await, |_| "open");
    let info: Value = client().get(s.url("/info")).send().await.unwrap().json().await.unwrap();
    assert_eq!(info["administration"], "key");
}

#[tokio::test]
async fn on_loopback_without_keys_everything_is_open_as_before() {
    let s = Server::start(&[]);
    roles_hold(&guarded(&s, None).await, |_| "open");
    let info: Value = client().get(s.url("/info")).send().await.unwrap().json().await.unwrap();
    assert_eq!(info["administration"], "open");
}
