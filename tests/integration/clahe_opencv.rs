//! The server's CLAHE against golden outputs of OpenCV's `createCLAHE(...).apply` on the same Y
//! planes (made by tools/make_clahe_goldens.py): within ±1 grey level on ≥ 99% of pixels.

use zsg_serve::preprocess::clahe::{apply, ClaheParams};

fn grey(path: &std::path::Path) -> (Vec<u8>, usize, usize) {
    let img = image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).into_luma8();
    let (w, h) = (img.width() as usize, img.height() as usize);
    (img.into_raw(), w, h)
}

#[test]
fn clahe_matches_opencv_goldens() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/clahe");
    let meta: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("cases.json")).unwrap()).unwrap();
    let cases = meta["cases"].as_array().unwrap();
    assert!(cases.len() >= 5);
    for c in cases {
        let name = c["name"].as_str().unwrap();
        let (mut plane, w, h) = grey(&dir.join(format!("{name}_in.png")));
        let (want, _, _) = grey(&dir.join(format!("{name}_out.png")));
        let p = ClaheParams { clip_limit: c["clip_limit"].as_f64().unwrap() as f32, tiles_x: c["tiles_x"].as_u64().unwrap() as usize, tiles_y: c["tiles_y"].as_u64().unwrap() as usize };
        let before = plane.clone();
        apply(&mut plane, w, h, p);
        let within = plane.iter().zip(&want).filter(|(a, b)| (**a as i32 - **b as i32).abs() <= 1).count();
        let exact = plane.iter().zip(&want).filter(|(a, b)| a == b).count();
        let share = within as f64 / plane.len() as f64;
        println!("{name}: {:.3}% within ±1, {:.3}% exact", share * 100.0, exact as f64 / plane.len() as f64 * 100.0);
        assert!(share >= 0.99, "{name}: only {:.2}% of pixels within ±1 of OpenCV", share * 100.0);
        // The golden is not the identity: CLAHE must have changed the plane.
        assert!(before != want, "{name}: golden equals the input");
    }
}
