//! Depth uploads over HTTP: clouds in the JSON, PLY downloads, and every kind of bad depth.

use crate::common;

use std::io::Cursor;

use common::{form, Server};
use reqwest::multipart::{Form, Part};
use serde_json::Value;
use zsg_serve::synth::{generate_scene, png16, png_rgb, SynthConfig};

fn scene() -> (Vec<u8>, Vec<u8>) {
    let s = generate_scene(&SynthConfig::default(), 2);
    (png_rgb(&s.rgb, 640, 480), png16(&s.depth, 640, 480))
}

fn scene_depth_mm() -> Vec<u16> {
    generate_scene(&SynthConfig::default(), 2).depth
}

fn with_depth(rgb: Vec<u8>, depth: Vec<u8>) -> Form {
    form(rgb, "the red mug").text("top_k", "2").part("depth", Part::bytes(depth).file_name("d.png"))
}

fn tiff_f32(w: u32, h: u32, metres: &[f32]) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    let mut enc = tiff::encoder::TiffEncoder::new(&mut out).unwrap();
    enc.write_image::<tiff::encoder::colortype::Gray32Float>(w, h, metres).unwrap();
    out.into_inner()
}

async fn post(s: &Server, query: &str, f: Form) -> reqwest::Response {
    reqwest::Client::new().post(s.url(&format!("/ground{query}"))).multipart(f).send().await.unwrap()
}

#[tokio::test]
async fn depth_gives_clouds_per_box_and_a_ply_with_the_same_points() {
    let s = Server::start(&[]);
    let (rgb, depth) = scene();
    let r = post(&s, "", with_depth(rgb.clone(), depth.clone())).await;
    assert_eq!(r.status().as_u16(), 200);
    let body: Value = r.json().await.unwrap();
    let boxes = body["boxes"].as_array().unwrap();
    assert_eq!(boxes.len(), 2);
    let cloud = &boxes[0]["cloud"];
    let n = cloud["points"].as_u64().unwrap_or_else(|| panic!("no cloud: {body}"));
    assert!(n > 50);
    let (lo, hi, c) = (&cloud["min"], &cloud["max"], &cloud["centroid"]);
    for k in 0..3 {
        assert!(lo[k].as_f64() <= c[k].as_f64() && c[k].as_f64() <= hi[k].as_f64());
    }
    assert!(c[2].as_f64().unwrap() > 0.3 && c[2].as_f64().unwrap() < 5.0, "centroid depth {c}");
    let r = post(&s, "?format=ply", with_depth(rgb.clone(), depth.clone())).await;
    assert_eq!(r.status().as_u16(), 200);
    assert_eq!(r.headers()["content-type"], "application/x-ply");
    assert_eq!(r.headers()["x-zsg-points"].to_str().unwrap(), n.to_string());
    let bytes = r.bytes().await.unwrap();
    let text = String::from_utf8_lossy(&bytes[..300]);
    assert!(text.starts_with("ply\nformat binary_little_endian 1.0\n") && text.contains(&format!("element vertex {n}\n")));
    // The Accept header selects PLY too; ply_ascii gives one line per point.
    let r = reqwest::Client::new().post(s.url("/ground")).header("accept", "application/x-ply").multipart(with_depth(rgb.clone(), depth.clone())).send().await.unwrap();
    assert_eq!(r.headers()["content-type"], "application/x-ply");
    let ascii = post(&s, "?format=ply_ascii&box=1", with_depth(rgb, depth)).await.text().await.unwrap();
    let n1 = boxes[1]["cloud"]["points"].as_u64().unwrap() as usize;
    assert_eq!(ascii.split("end_header\n").nth(1).unwrap().lines().count(), n1);
}

/// A part of a multipart body: its headers (lower-cased names) and content.
type BodyPart = (Vec<(String, String)>, Vec<u8>);

/// The parts of a multipart/mixed body.
fn parts(content_type: &str, body: &[u8]) -> Vec<BodyPart> {
    let boundary = content_type.strip_prefix("multipart/mixed; boundary=").unwrap_or_else(|| panic!("not multipart/mixed: {content_type}"));
    let delimiter = format!("--{boundary}").into_bytes();
    let at: Vec<usize> = (0..body.len()).filter(|&i| body[i..].starts_with(&delimiter)).collect();
    assert!(body[at[at.len() - 1]..].starts_with(format!("--{boundary}--\r\n").as_bytes()), "no closing delimiter");
    at.windows(2)
        .map(|w| {
            let part = &body[w[0] + delimiter.len() + 2..w[1] - 2];
            let split = part.windows(4).position(|x| x == b"\r\n\r\n").unwrap();
            let headers = String::from_utf8(part[..split].to_vec()).unwrap();
            let headers = headers.split("\r\n").map(|h| h.split_once(": ").map(|(k, v)| (k.to_ascii_lowercase(), v.to_string())).unwrap()).collect();
            (headers, part[split + 4..].to_vec())
        })
        .collect()
}

#[tokio::test]
async fn one_request_returns_the_answer_and_its_cloud_as_two_parts() {
    let s = Server::start(&[]);
    let (rgb, depth) = scene();
    let json: Value = post(&s, "", with_depth(rgb.clone(), depth.clone())).await.json().await.unwrap();
    let ply = post(&s, "?format=ply", with_depth(rgb.clone(), depth.clone())).await.bytes().await.unwrap();
    for ask in ["?format=multipart", ""] {
        let r = if ask.is_empty() {
            reqwest::Client::new().post(s.url("/ground")).header("accept", "multipart/mixed").multipart(with_depth(rgb.clone(), depth.clone())).send().await.unwrap()
        } else {
            post(&s, ask, with_depth(rgb.clone(), depth.clone())).await
        };
        assert_eq!(r.status().as_u16(), 200);
        let content_type = r.headers()["content-type"].to_str().unwrap().to_string();
        let got = parts(&content_type, &r.bytes().await.unwrap());
        assert_eq!(got.len(), 2, "the JSON and the PLY");
        let (h0, answer) = &got[0];
        assert!(h0.contains(&("content-type".into(), "application/json".into())), "{h0:?}");
        let answer: Value = serde_json::from_slice(answer).unwrap();
        assert_eq!((&answer["boxes"], answer["found"].as_bool()), (&json["boxes"], Some(true)), "the same answer as JSON alone");
        let (h1, cloud) = &got[1];
        assert!(h1.contains(&("content-type".into(), "application/x-ply".into())), "{h1:?}");
        let points = json["boxes"][0]["cloud"]["points"].as_u64().unwrap().to_string();
        assert!(h1.contains(&("x-zsg-points".into(), points)), "{h1:?}");
        assert_eq!(cloud.as_slice(), &ply[..], "the same PLY as format=ply");
    }
    // Nothing found: the JSON part alone says so, no error.
    let nothing = form(rgb.clone(), "xyzzy").part("depth", Part::bytes(depth.clone()).file_name("d.png"));
    let r = post(&s, "?format=multipart", nothing).await;
    let content_type = r.headers()["content-type"].to_str().unwrap().to_string();
    let got = parts(&content_type, &r.bytes().await.unwrap());
    assert_eq!(got.len(), 1);
    assert_eq!(serde_json::from_slice::<Value>(&got[0].1).unwrap()["found"].as_bool(), Some(false));
    // Without depth there is no cloud to send: refused as format=ply is.
    let r = post(&s, "?format=multipart", form(rgb, "the red mug")).await;
    assert_eq!(r.status().as_u16(), 422);
    assert_eq!(r.json::<Value>().await.unwrap()["error_type"], "needs_depth");
}

#[tokio::test]
async fn bad_depth_is_a_clear_4xx_or_an_empty_cloud_with_a_reason() {
    let s = Server::start(&[]);
    let (rgb, depth) = scene();
    // The scene's depth at half resolution, as a lower-resolution registered sensor gives it.
    let mm = scene_depth_mm();
    let half: Vec<u16> = (0..240)
        .flat_map(|v| {
            let mm = &mm;
            (0..320).map(move |u| mm[(2 * v) * 640 + 2 * u])
        })
        .collect();
    let small = png16(&half, 320, 240);
    let grey8 = {
        let mut out = Vec::new();
        image::GrayImage::from_pixel(640, 480, image::Luma([9])).write_to(&mut Cursor::new(&mut out), image::ImageFormat::Png).unwrap();
        out
    };
    let zeros = png16(&vec![0u16; 640 * 480], 640, 480);
    for (what, f, status, kind) in [
        ("wrong size", with_depth(rgb.clone(), small.clone()), 422, "depth_size_mismatch"),
        ("8-bit PNG", with_depth(rgb.clone(), grey8), 422, "invalid_depth"),
        ("truncated", with_depth(rgb.clone(), depth[..depth.len() / 2].to_vec()), 422, "invalid_depth"),
        ("text", with_depth(rgb.clone(), b"depth?".to_vec()), 422, "invalid_depth"),
        ("intrinsics without depth", form(rgb.clone(), "mug").text("depth_scale", "1000"), 422, "needs_depth"),
        ("partial intrinsics", with_depth(rgb.clone(), depth.clone()).text("fx", "500"), 422, "invalid_field"),
        ("bad camera_info", with_depth(rgb.clone(), depth.clone()).text("camera_info", "{\"K\": [1]}"), 422, "invalid_field"),
    ] {
        let r = post(&s, "", f).await;
        let st = r.status().as_u16();
        let body: Value = r.json().await.unwrap();
        assert_eq!((st, body["error_type"].as_str()), (status, Some(kind)), "{what}: {body}");
    }
    let r = post(&s, "?format=ply", form(rgb.clone(), "mug")).await;
    assert_eq!(r.json::<Value>().await.unwrap()["error_type"], "needs_depth");
    // A smaller depth frame is fine when its intrinsics are given.
    let full: Value = post(&s, "", with_depth(rgb.clone(), depth.clone())).await.json().await.unwrap();
    let n_full = full["boxes"][0]["cloud"]["points"].as_u64().unwrap() as f64;
    let f = with_depth(rgb.clone(), small).text("fx", "285.15").text("fy", "285.15").text("cx", "160").text("cy", "120");
    let body: Value = post(&s, "", f).await.json().await.unwrap();
    let n_half = body["boxes"][0]["cloud"]["points"].as_u64().unwrap_or_else(|| panic!("{body}")) as f64;
    assert!((n_half / n_full - 0.25).abs() < 0.1, "half-resolution depth gave {n_half} points vs {n_full}");
    let (cf, ch) = (&full["boxes"][0]["cloud"]["centroid"], &body["boxes"][0]["cloud"]["centroid"]);
    for k in 0..3 {
        assert!((cf[k].as_f64().unwrap() - ch[k].as_f64().unwrap()).abs() < 0.02, "centroids {cf} vs {ch}");
    }
    // All-zero PNG and all-NaN TIFF: 200 with a reason per box; PLY of such a box: 422 no_cloud.
    for (what, d) in [("zeros", zeros), ("NaN TIFF", tiff_f32(640, 480, &vec![f32::NAN; 640 * 480]))] {
        let r = post(&s, "", with_depth(rgb.clone(), d.clone())).await;
        assert_eq!(r.status().as_u16(), 200, "{what}");
        let body: Value = r.json().await.unwrap();
        assert_eq!(body["boxes"][0]["cloud_error"], "no valid depth inside the box", "{what}: {body}");
        assert!(body["boxes"][0]["cloud"].is_null());
        let r = post(&s, "?format=ply", with_depth(rgb.clone(), d)).await;
        assert_eq!((r.status().as_u16(), r.json::<Value>().await.unwrap()["error_type"].as_str().map(str::to_string)), (422, Some("no_cloud".to_string())));
    }
    // The same depth as a float TIFF in metres gives the same cloud as the PNG.
    let metres: Vec<f32> = mm.iter().map(|&v| if v == 0 { f32::NAN } else { v as f32 / 1000.0 }).collect();
    let body: Value = post(&s, "", with_depth(rgb, tiff_f32(640, 480, &metres))).await.json().await.unwrap();
    let (t, p) = (&body["boxes"][0]["cloud"], &full["boxes"][0]["cloud"]);
    assert_eq!(t["points"], p["points"], "TIFF and PNG depth disagree");
    for key in ["centroid", "min", "max"] {
        for k in 0..3 {
            assert!((t[key][k].as_f64().unwrap() - p[key][k].as_f64().unwrap()).abs() < 1e-5, "{key}: {t} vs {p}");
        }
    }
}

#[tokio::test]
async fn camera_info_for_another_size_is_scaled_to_the_depth_frame_or_refused_naming_both_sizes() {
    let s = Server::start(&[]);
    let (rgb, depth) = scene();
    let centroid = |body: &Value| -> Vec<f64> { (0..3).map(|k| body["boxes"][0]["cloud"]["centroid"][k].as_f64().unwrap_or_else(|| panic!("no cloud: {body}"))).collect() };
    let native: Value = post(&s, "", with_depth(rgb.clone(), depth.clone())).await.json().await.unwrap();
    // The renderer's camera calibrated at 1280×960 (twice the focal length and principal point),
    // read with the 640×480 frames: scaled, the same points as the 640×480 defaults.
    let hd = r#"{"width": 1280, "height": 960, "K": [1140.6, 0, 640, 0, 1140.6, 480, 0, 0, 1]}"#;
    let scaled: Value = post(&s, "", with_depth(rgb.clone(), depth.clone()).text("camera_info", hd)).await.json().await.unwrap();
    for (a, b) in centroid(&native).iter().zip(centroid(&scaled)) {
        assert!((a - b).abs() < 1e-4, "{native} vs {scaled}");
    }
    // A calibration of another aspect ratio cannot be this frame scaled: refused, both sizes named.
    let wide = r#"{"width": 1280, "height": 720, "K": [1140.6, 0, 640, 0, 1140.6, 360, 0, 0, 1]}"#;
    let r = post(&s, "", with_depth(rgb.clone(), depth.clone()).text("camera_info", wide)).await;
    assert_eq!(r.status().as_u16(), 422);
    let body: Value = r.json().await.unwrap();
    let msg = body["error"].as_str().unwrap();
    assert!(body["error_type"] == "invalid_field" && msg.contains("1280×720") && msg.contains("640×480"), "{body}");
    // camera_info beside fx: told that the two are alternatives, not that fy, cx, cy are missing.
    let r = post(&s, "", with_depth(rgb, depth).text("camera_info", hd).text("fx", "570")).await;
    let body: Value = r.json().await.unwrap();
    assert!(body["error"].as_str().unwrap().contains("alternatives"), "{body}");
}

#[tokio::test]
async fn depth_in_implausible_units_or_read_with_the_default_camera_is_warned_about_and_a_missing_cloud_names_the_units() {
    let s = Server::start(&[]);
    let (rgb, depth) = scene();
    // Depth in plausible units, with its camera's intrinsics: no warning.
    let with_k = |f: Form| f.text("fx", "570.3").text("fy", "570.3").text("cx", "320").text("cy", "240");
    let body: Value = post(&s, "", with_k(with_depth(rgb.clone(), depth.clone()))).await.json().await.unwrap();
    assert!(body.get("warnings").is_none(), "{body}");
    // Without them the default camera's are used, and the answer says so.
    let body: Value = post(&s, "", with_depth(rgb.clone(), depth.clone())).await.json().await.unwrap();
    let warnings = body["warnings"].as_array().map(|w| w.iter().filter_map(Value::as_str).collect::<Vec<_>>()).unwrap_or_default();
    assert!(warnings.len() == 1 && warnings[0].contains("default camera") && warnings[0].contains("camera_info"), "{body}");
    // A mask (values 0-9) sent as depth: a cloud a few millimetres away, and a warning saying why.
    let mask: Vec<u16> = scene_depth_mm().iter().map(|&v| (v / 200).min(9)).collect();
    let body: Value = post(&s, "", with_depth(rgb.clone(), png16(&mask, 640, 480))).await.json().await.unwrap();
    let w = body["warnings"].as_array().unwrap_or_else(|| panic!("no warnings: {body}"));
    assert!(w.iter().any(|w| w.as_str().unwrap().contains("units are likely wrong")), "{body}");
    // The same scene in metres as a float TIFF but sent with depth_scale=1000: warned, and a box
    // without a cloud names the units as the likely cause.
    let metres: Vec<f32> = scene_depth_mm().iter().map(|&v| if v == 0 { f32::NAN } else { v as f32 / 1000.0 }).collect();
    let f = with_depth(rgb, tiff_f32(640, 480, &metres)).text("depth_scale", "1000");
    let body: Value = post(&s, "", f).await.json().await.unwrap();
    assert!(body["warnings"].as_array().unwrap().iter().any(|w| w.as_str().unwrap().contains("leave depth_scale out")), "{body}");
    for b in body["boxes"].as_array().unwrap() {
        if let Some(why) = b["cloud_error"].as_str() {
            assert!(why.contains("units are likely wrong"), "{body}");
        }
    }
}
