//! Anchors and box decoding in the upstream ZSGNet convention (github TheShadow29/zsgnet-pytorch,
//! `code/anchors.py`): boxes are (y1, x1, y2, x2) in [-1, 1]; per cell, ratio-major then scale,
//! an anchor of ratio r and scale s is `anchor_scale·(s√r, s/√r)·(2/h, 2/w)` (height, width)
//! around the cell centre; regression moves the centre by `size·t` and scales the size by
//! `exp(t)`. Plus non-maximum suppression so `top_k > 1` returns distinct objects.

use super::manifest::AnchorSpec;

/// A box in the model's frame: (y1, x1, y2, x2) in [-1, 1].
pub type YxBox = [f32; 4];

/// All anchors of a model, in output order.
pub fn generate(spec: &AnchorSpec) -> Vec<YxBox> {
    let mut out = Vec::new();
    for &[h, w] in &spec.feature_maps {
        let centre = |i: usize, n: usize| if n > 1 { -1.0 + 1.0 / n as f32 + i as f32 * (2.0 - 2.0 / n as f32) / (n - 1) as f32 } else { 0.0 };
        for y in 0..h {
            for x in 0..w {
                let (cy, cx) = (centre(y, h), centre(x, w));
                for &r in &spec.ratios {
                    for &s in &spec.scales {
                        let ah = spec.anchor_scale * s * r.sqrt() * 2.0 / h as f32;
                        let aw = spec.anchor_scale * s / r.sqrt() * 2.0 / w as f32;
                        out.push([cy - ah / 2.0, cx - aw / 2.0, cy + ah / 2.0, cx + aw / 2.0]);
                    }
                }
            }
        }
    }
    out
}

/// Applies regression `t` = (ty, tx, th, tw) to an anchor.
pub fn decode(anchor: YxBox, t: [f32; 4]) -> YxBox {
    let (ah, aw) = (anchor[2] - anchor[0], anchor[3] - anchor[1]);
    let (cy, cx) = (anchor[0] + ah / 2.0 + ah * t[0], anchor[1] + aw / 2.0 + aw * t[1]);
    let (h, w) = (ah * t[2].clamp(-10.0, 10.0).exp(), aw * t[3].clamp(-10.0, 10.0).exp());
    [cy - h / 2.0, cx - w / 2.0, cy + h / 2.0, cx + w / 2.0]
}

/// Intersection over union of two boxes in the same convention.
pub fn iou(a: YxBox, b: YxBox) -> f32 {
    let ih = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let iw = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = ih * iw;
    let area = |x: YxBox| (x[2] - x[0]).max(0.0) * (x[3] - x[1]).max(0.0);
    let union = area(a) + area(b) - inter;
    if union > 0.0 {
        inter / union
    } else {
        0.0
    }
}

/// Greedy non-maximum suppression over `sorted` (strongest first): skipping boxes overlapping a
/// kept one by more than `iou_threshold`; stops after `top_k` boxes or below `min_score`.
pub fn nms(sorted: &[(f32, YxBox)], iou_threshold: f32, top_k: usize, min_score: f32) -> Vec<(f32, YxBox)> {
    let mut kept: Vec<(f32, YxBox)> = Vec::with_capacity(top_k);
    for &(s, b) in sorted.iter().take_while(|(s, _)| *s >= min_score) {
        if kept.len() == top_k {
            break;
        }
        if kept.iter().all(|(_, k)| iou(*k, b) <= iou_threshold) {
            kept.push((s, b));
        }
    }
    kept
}

/// Box voting: `b` replaced by the score-weighted mean of the first `top` of `sorted` (candidates
/// strongest first) that overlap it by IoU ≥ `min_iou`; `b` itself when none does.
pub fn vote(b: YxBox, sorted: &[(f32, YxBox)], min_iou: f32, top: usize) -> YxBox {
    let (mut sum, mut weight) = ([0.0f32; 4], 0.0f32);
    for (s, c) in sorted.iter().filter(|(_, c)| iou(b, *c) >= min_iou).take(top) {
        for (acc, v) in sum.iter_mut().zip(c) {
            *acc += s * v;
        }
        weight += s;
    }
    if weight > 0.0 {
        sum.map(|v| v / weight)
    } else {
        b
    }
}

/// A box in pixels of an image `width`×`height`, clamped to it: (x1, y1, x2, y2).
pub fn to_pixels(b: YxBox, width: u32, height: u32) -> [f32; 4] {
    let (w, h) = (width as f32, height as f32);
    let px = |v: f32, n: f32| ((v + 1.0) / 2.0 * n).clamp(0.0, n);
    [px(b[1], w), px(b[0], h), px(b[3], w), px(b[2], h)]
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(maps: Vec<[usize; 2]>, scale: f32) -> AnchorSpec {
        AnchorSpec { ratios: vec![0.5, 1.0, 2.0], scales: vec![1.0, 2f32.powf(1.0 / 3.0), 2f32.powf(2.0 / 3.0)], anchor_scale: scale, feature_maps: maps, per_cell: 9 }
    }

    fn close(a: [f32; 4], b: [f32; 4]) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5)
    }

    #[test]
    fn anchors_by_hand_on_a_2x2_map() {
        let a = generate(&spec(vec![[2, 2], [1, 1]], 1.0));
        assert_eq!(a.len(), 9 * 5);
        // Cell (0, 0) has centre (-0.5, -0.5); cell size 2/2 = 1.
        // Anchor 0: ratio 1/2, scale 1: height = √0.5 ≈ 0.7071, width = 1/√0.5 ≈ 1.4142.
        let (h, w) = (0.5f32.sqrt(), 1.0 / 0.5f32.sqrt());
        assert!(close(a[0], [-0.5 - h / 2.0, -0.5 - w / 2.0, -0.5 + h / 2.0, -0.5 + w / 2.0]));
        // Anchor 3 of the same cell: ratio 1, scale 1: a unit square.
        assert!(close(a[3], [-1.0, -1.0, 0.0, 0.0]));
        // Cell (0, 1) comes next (row-major): centre (-0.5, 0.5).
        assert!(close(a[9 + 3], [-1.0, 0.0, 0.0, 1.0]));
        // The 1×1 level: centre 0, size 2 for ratio 1 scale 1, i.e. the whole image.
        assert!(close(a[36 + 3], [-1.0, -1.0, 1.0, 1.0]));
        // Ratio 2, scale 2^(2/3) at the 1×1 level.
        let s = 2f32.powf(2.0 / 3.0);
        let (h, w) = (s * 2f32.sqrt() * 2.0, s / 2f32.sqrt() * 2.0);
        assert!(close(a[36 + 8], [-h / 2.0, -w / 2.0, h / 2.0, w / 2.0]));
        // anchor_scale multiplies sizes, not centres.
        let b = generate(&spec(vec![[2, 2]], 2.0));
        assert!(close(b[3], [-1.5, -1.5, 0.5, 0.5]));
    }

    #[test]
    fn decoding_by_hand() {
        let anchor = [-1.0, -1.0, 0.0, 0.0]; // centre (-0.5, -0.5), size 1×1
        assert!(close(decode(anchor, [0.0; 4]), anchor));
        // Move the centre by half a size down and right; double the height, keep the width.
        let d = decode(anchor, [0.5, 0.5, 2f32.ln(), 0.0]);
        assert!(close(d, [-1.0, -0.5, 1.0, 0.5]));
        assert!(close(to_pixels(d, 200, 100), [50.0, 0.0, 150.0, 100.0]));
        // Boxes past the image edge clamp.
        assert!(close(to_pixels([-2.0, -2.0, 0.0, 3.0], 10, 10), [0.0, 0.0, 10.0, 5.0]));
    }

    #[test]
    fn box_decoding_matches_the_shared_cases() {
        // The same cases as training/tests/test_anchors_loss.py, extreme regressions among them.
        let doc: serde_json::Value = serde_json::from_str(include_str!("../../tests/data/box_decode_cases.json")).unwrap();
        let cases = doc["cases"].as_array().unwrap();
        assert!(cases.len() >= 4);
        let v4 = |v: &serde_json::Value| -> [f32; 4] { std::array::from_fn(|i| v[i].as_f64().unwrap() as f32) };
        for c in cases {
            let (got, want) = (decode(v4(&c["anchor"]), v4(&c["regression"])), v4(&c["expected"]));
            let ok = got.iter().zip(want).all(|(g, w)| g.is_finite() && (g - w).abs() <= 1e-5 * w.abs().max(1.0));
            assert!(ok, "{}: {got:?} vs {want:?}", c["why"]);
        }
    }

    #[test]
    fn box_voting_matches_the_shared_cases() {
        // The same cases as training/tests/test_anchors_loss.py.
        let doc: serde_json::Value = serde_json::from_str(include_str!("../../tests/data/box_vote_cases.json")).unwrap();
        let cases = doc["cases"].as_array().unwrap();
        assert!(cases.len() >= 3);
        for c in cases {
            let f = |v: &serde_json::Value| v.as_f64().unwrap() as f32;
            let cands: Vec<(f32, YxBox)> = c["candidates"].as_array().unwrap().iter().map(|r| (f(&r[0]), [f(&r[1]), f(&r[2]), f(&r[3]), f(&r[4])])).collect();
            let expected: Vec<f32> = c["expected"].as_array().unwrap().iter().map(f).collect();
            let got = vote(cands[0].1, &cands, f(&c["min_iou"]), c["top"].as_u64().unwrap() as usize);
            assert!(got.iter().zip(&expected).all(|(g, e)| (g - e).abs() < 1e-5), "{}: {got:?} vs {expected:?}", c["why"]);
        }
        // A box no candidate overlaps stays as it is.
        assert_eq!(vote([0.5, 0.5, 0.9, 0.9], &[(0.9, [-1.0, -1.0, -0.8, -0.8])], 0.5, 5), [0.5, 0.5, 0.9, 0.9]);
    }

    #[test]
    fn nms_keeps_distinct_objects() {
        let boxes = vec![(0.9, [0.0, 0.0, 0.5, 0.5]), (0.8, [0.01, 0.01, 0.5, 0.5]), (0.7, [-1.0, -1.0, -0.5, -0.5]), (0.1, [0.6, 0.6, 0.9, 0.9])];
        let kept = nms(&boxes, 0.5, 5, 0.2);
        assert_eq!(kept.iter().map(|k| k.0).collect::<Vec<_>>(), vec![0.9, 0.7]);
        assert_eq!(nms(&boxes, 0.5, 1, 0.0).len(), 1);
        assert!((iou([0.0, 0.0, 1.0, 1.0], [0.0, 0.5, 1.0, 1.5]) - 1.0 / 3.0).abs() < 1e-6);
    }
}
