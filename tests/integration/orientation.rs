//! Phone photos: a JPEG's EXIF orientation is applied on decode, every door answers in the
//! upright image's pixels and says which orientation it applied, and depth (registered to the
//! stored pixels) with a turned image is refused.

use crate::common;

use common::{form, Server};
use reqwest::multipart::Part;
use serde_json::Value;
use zsg_serve::input::image::decode_rgb;
use zsg_serve::synth::png16;

/// A JPEG of a `w`×`h`-block image (16-pixel blocks: red at the top left, the rest grey) whose
/// EXIF says `orientation`.
fn jpeg_with_orientation(w: u32, h: u32, orientation: u16) -> Vec<u8> {
    let img = image::RgbImage::from_fn(w * 16, h * 16, |x, y| if x < 16 && y < 16 { image::Rgb([230, 20, 20]) } else { image::Rgb([120, 120, 120]) });
    // A little-endian TIFF header and one IFD entry: tag 0x0112 (Orientation), SHORT, 1 value.
    let mut exif = b"II*\0".to_vec();
    exif.extend_from_slice(&8u32.to_le_bytes());
    exif.extend_from_slice(&1u16.to_le_bytes());
    exif.extend_from_slice(&0x0112u16.to_le_bytes());
    exif.extend_from_slice(&3u16.to_le_bytes());
    exif.extend_from_slice(&1u32.to_le_bytes());
    exif.extend_from_slice(&orientation.to_le_bytes());
    exif.extend_from_slice(&[0, 0, 0, 0, 0, 0]);
    let mut out = Vec::new();
    let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut out, 95);
    image::ImageEncoder::set_exif_metadata(&mut enc, exif).unwrap();
    image::ImageEncoder::write_image(enc, img.as_raw(), img.width(), img.height(), image::ExtendedColorType::Rgb8).unwrap();
    out
}

#[test]
fn every_exif_orientation_turns_the_image_upright_on_decode() {
    // Where the stored top-left block ends up in the upright image, for EXIF 1..=8.
    let expected = ["top-left", "top-right", "bottom-right", "bottom-left", "top-left", "top-right", "bottom-right", "bottom-left"];
    for (o, want) in (1u16..=8).zip(expected) {
        let f = decode_rgb(&jpeg_with_orientation(3, 2, o), 1 << 20).unwrap();
        assert_eq!(f.orientation, o as u8);
        // Orientations 5-8 turn the image a quarter: width and height swap.
        assert_eq!((f.width, f.height), if o >= 5 { (32, 48) } else { (48, 32) }, "orientation {o}");
        let red = |x: u32, y: u32| f.pixels[((y * f.width + x) * 3) as usize] > 180;
        let (r, b) = (f.width - 8, f.height - 8);
        let corners = [("top-left", red(8, 8)), ("top-right", red(r, 8)), ("bottom-left", red(8, b)), ("bottom-right", red(r, b))];
        let at: Vec<&str> = corners.iter().filter(|c| c.1).map(|c| c.0).collect();
        assert_eq!(at, vec![want], "orientation {o}: the red block is at {at:?}");
    }
}

#[tokio::test]
async fn the_answer_is_in_the_upright_image_and_says_which_orientation_was_applied() {
    let s = Server::start(&[]);
    let c = reqwest::Client::new();
    for o in 1u16..=8 {
        let body: Value = c.post(s.url("/ground")).multipart(form(jpeg_with_orientation(6, 4, o), "the red square").text("top_k", "3")).send().await.unwrap().json().await.unwrap();
        let (w, h) = if o >= 5 { (64, 96) } else { (96, 64) };
        assert_eq!((body["image"]["width"].as_u64(), body["image"]["height"].as_u64()), (Some(w), Some(h)), "orientation {o}: {body}");
        assert_eq!(body["image"].get("exif_orientation").and_then(Value::as_u64), (o != 1).then_some(o as u64), "orientation {o}: {body}");
        for b in body["boxes"].as_array().unwrap() {
            assert!(b["x2"].as_f64().unwrap() <= w as f64 && b["y2"].as_f64().unwrap() <= h as f64, "orientation {o}: a box outside the upright frame: {body}");
        }
    }
    // Depth registers to the stored pixels: with a turned image it is refused, saying why.
    let depth = png16(&vec![1000u16; 96 * 64], 96, 64);
    let r = c.post(s.url("/ground")).multipart(form(jpeg_with_orientation(6, 4, 6), "the red square").part("depth", Part::bytes(depth).file_name("d.png"))).send().await.unwrap();
    assert_eq!(r.status().as_u16(), 422);
    let body: Value = r.json().await.unwrap();
    assert!(body["error"].as_str().unwrap().contains("EXIF orientation 6"), "{body}");
}
