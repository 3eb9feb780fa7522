//! Random-input tests of every decoder a client's bytes reach: the multipart form, the image and
//! depth decoders and their header-only cost estimate. Inputs are random bytes and valid files
//! with random damage (overwritten, cut, inserted bytes); the properties are that nothing
//! panics, that the cost estimate accepts whatever the decoders accept, and that a decoded frame
//! is the size its header announced and within the memory reserved for it (see `crate::fuzz`
//! for the number of cases and the kept failures).

use std::io::Cursor;

use proptest::prelude::*;

use super::{decode_cost, depth, form, frames, image, Limits};
use crate::fuzz::{damage, damaged};

/// An image of `w`×`h` in `format`; `kind` 0 RGB8, 1 grey, 2 16-bit RGBA (PNG only).
fn encoded(w: u32, h: u32, seed: u8, format: ::image::ImageFormat, kind: u8) -> Vec<u8> {
    let rgb = ::image::DynamicImage::ImageRgb8(::image::RgbImage::from_fn(w, h, |x, y| ::image::Rgb([(x as u8).wrapping_mul(seed), (y as u8) ^ seed, seed])));
    let img = match kind {
        0 => rgb,
        1 => ::image::DynamicImage::ImageLuma8(rgb.to_luma8()),
        _ if format == ::image::ImageFormat::Png => ::image::DynamicImage::ImageRgba16(rgb.to_rgba16()),
        _ => rgb,
    };
    let mut out = Vec::new();
    img.write_to(&mut Cursor::new(&mut out), format).unwrap();
    out
}

fn depth_png(w: u32, h: u32, seed: u16) -> Vec<u8> {
    let img = ::image::ImageBuffer::<::image::Luma<u16>, _>::from_fn(w, h, |x, y| ::image::Luma([(x as u16 * 31 + y as u16).wrapping_mul(seed)]));
    let mut out = Vec::new();
    img.write_to(&mut Cursor::new(&mut out), ::image::ImageFormat::Png).unwrap();
    out
}

fn depth_tiff(w: u32, h: u32, seed: f32) -> Vec<u8> {
    let metres: Vec<f32> = (0..w * h).map(|i| seed + i as f32 * 0.001).collect();
    let mut out = Cursor::new(Vec::new());
    tiff::encoder::TiffEncoder::new(&mut out).unwrap().write_image::<tiff::encoder::colortype::Gray32Float>(w, h, &metres).unwrap();
    out.into_inner()
}

/// A valid image (PNG or JPEG, colour or grey) of a few pixels, then damaged.
fn image_bytes() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        prop::collection::vec(any::<u8>(), 0..256),
        (1u32..40, 1u32..40, any::<u8>(), any::<bool>(), 0u8..3, damage()).prop_map(|(w, h, seed, jpeg, kind, edits)| {
            let format = if jpeg { ::image::ImageFormat::Jpeg } else { ::image::ImageFormat::Png };
            damaged(encoded(w, h, seed, format, kind), &edits)
        }),
    ]
}

/// A valid depth frame (16-bit PNG or float TIFF) of a few pixels, then damaged.
fn depth_bytes() -> impl Strategy<Value = Vec<u8>> {
    prop_oneof![
        prop::collection::vec(any::<u8>(), 0..256),
        (1u32..40, 1u32..40, any::<u16>(), any::<bool>(), damage()).prop_map(|(w, h, seed, tiff, edits)| {
            let bytes = if tiff { depth_tiff(w, h, seed as f32 / 1000.0) } else { depth_png(w, h, seed) };
            damaged(bytes, &edits)
        }),
    ]
}

fn small_limits() -> Limits {
    Limits { image_pixels: 1200, ..Limits::default() }
}

proptest! {
    #![proptest_config(crate::fuzz::config())]

    #[test]
    fn fuzz_images_decode_or_are_refused_and_the_cost_accepts_what_decodes(bytes in image_bytes()) {
        let limits = small_limits();
        let cost = decode_cost(&bytes, None, &limits);
        if let Ok(frame) = image::decode_rgb(&bytes, limits.image_pixels) {
            let header = image::header(&bytes, limits.image_pixels).unwrap();
            prop_assert_eq!((frame.width, frame.height), (header.width, header.height));
            prop_assert_eq!(frame.pixels.len() as u64, header.frame_bytes());
            let cost = cost.unwrap();
            prop_assert!(cost.held >= frame.pixels.len() as u64 && cost.peak >= cost.held);
        }
    }

    #[test]
    fn fuzz_depth_frames_decode_or_are_refused_and_the_cost_accepts_what_decodes(bytes in depth_bytes(), scale in prop::option::of(1f32..10_000.0)) {
        let limits = small_limits();
        if let Ok(d) = depth::decode(&bytes, scale, limits.image_pixels) {
            prop_assert_eq!(d.metres.len(), d.width as usize * d.height as usize);
            prop_assert!(d.metres.iter().all(|z| z.is_nan() || (z.is_finite() && *z > 0.0)), "depth is metres or invalid");
            let (peak, held) = depth::cost(&bytes, limits.image_pixels).unwrap();
            prop_assert!(held >= d.metres.len() as u64 * 4 && peak >= held);
        }
    }

    #[test]
    fn fuzz_an_image_and_a_depth_frame_together_never_panic(image in image_bytes(), depth in depth_bytes()) {
        let limits = small_limits();
        let cost = decode_cost(&image, Some(&depth), &limits);
        if frames(&image, Some(&depth), None, None, &limits).is_ok() {
            prop_assert!(cost.is_ok());
        }
    }

    #[test]
    fn fuzz_multipart_bodies_are_read_or_refused_with_an_input_error(body in form_body(), boundary_ok in any::<bool>()) {
        let content_type = if boundary_ok { "multipart/form-data; boundary=XyZ" } else { "multipart/form-data" };
        let runtime = tokio::runtime::Builder::new_current_thread().build().unwrap();
        let read = runtime.block_on(async move {
            use axum::extract::FromRequest;
            let req = axum::http::Request::post("/ground").header("content-type", content_type).body(axum::body::Body::from(body)).unwrap();
            match axum::extract::Multipart::from_request(req, &()).await {
                Ok(mp) => form::read(mp, &Limits::default()).await.map(|f| f.queries),
                Err(e) => Err(super::InputError::InvalidMultipart(e.to_string())),
            }
        });
        if let Ok(queries) = read {
            prop_assert!(!queries.is_empty() && queries.len() <= Limits::default().queries);
            prop_assert!(queries.iter().all(|q| !q.trim().is_empty() && q.len() <= Limits::default().query_bytes));
        }
    }
}

/// A valid form (image, query and some options), then damaged.
fn form_body() -> impl Strategy<Value = Vec<u8>> {
    let field = prop_oneof![
        Just(("query", b"the red mug".to_vec())),
        Just(("top_k", b"3".to_vec())),
        Just(("min_score", b"0.2".to_vec())),
        Just(("clahe", b"off".to_vec())),
        Just(("fx", b"500".to_vec())),
        Just(("depth_scale", b"1000".to_vec())),
        Just(("camera_info", br#"{"K":[500,0,320,0,500,240,0,0,1]}"#.to_vec())),
        Just(("image", encoded(4, 4, 9, ::image::ImageFormat::Png, 0))),
        Just(("depth", depth_png(4, 4, 3))),
        Just(("nonsense", b"x".to_vec())),
    ];
    (prop::collection::vec(field, 0..6), damage()).prop_map(|(fields, edits)| {
        let mut body = Vec::new();
        for (name, value) in fields {
            body.extend_from_slice(format!("--XyZ\r\ncontent-disposition: form-data; name=\"{name}\"\r\n\r\n").as_bytes());
            body.extend_from_slice(&value);
            body.extend_from_slice(b"\r\n");
        }
        body.extend_from_slice(b"--XyZ--\r\n");
        damaged(body, &edits)
    })
}
