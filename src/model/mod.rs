//! The model: the bundle's manifest, the ONNX graph's session and the anchor decoder that turns
//! raw outputs into scored boxes.

pub mod anchors;
pub mod classifier;
pub mod detector;
pub mod manifest;
pub mod session;
pub mod trunk;

use std::path::Path;

use manifest::Manifest;

/// Why a bundle could not be loaded or run.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // each variant's message names its fields
pub enum ModelError {
    /// The bundle directory or its manifest is missing.
    #[error("no model bundle at {path}: {problem}")]
    Missing { path: String, problem: String },
    /// The manifest is not valid JSON of the expected shape.
    #[error("{path}: {problem}")]
    ManifestParse { path: String, problem: String },
    /// The manifest asks for something unsupported.
    #[error("{path}: {source}")]
    Manifest { path: String, source: manifest::ManifestError },
    /// The ONNX Runtime library could not be loaded.
    #[error("cannot load the ONNX Runtime library {path}: {problem}. Install it with `make ort` (from the pinned onnxruntime wheel) or point ZSG_ORT_LIB at libonnxruntime.so")]
    OrtLibrary { path: String, problem: String },
    /// ONNX Runtime refused the graph.
    #[error("cannot load {path}: {problem}")]
    Onnx { path: String, problem: String },
    /// The graph's inputs or outputs disagree with the manifest.
    #[error("the ONNX graph does not match the manifest: {0}")]
    Signature(String),
    /// Running the graph failed.
    #[error("inference failed: {0}")]
    Inference(String),
}

/// Turns raw model outputs into scored boxes.
pub struct Decoder {
    /// Anchors in output order.
    pub anchors: Vec<anchors::YxBox>,
    /// Box voting as the manifest asks (none: each box as its anchor regresses it).
    pub voting: Option<manifest::BoxVoting>,
    /// How to answer a query the model calls plural (none: models without a plurality output).
    pub plural: Option<manifest::PluralUnion>,
    /// How scores become calibrated confidences (none: an uncalibrated bundle).
    pub confidence: Option<manifest::ConfidenceRule>,
}

/// A scored box in the original image's pixels.
#[derive(Clone, Debug, PartialEq)]
pub struct ScoredBox {
    /// (x1, y1, x2, y2) in pixels.
    pub xyxy: [f32; 4],
    /// Sigmoid of the anchor logit (of the strongest object's, for a plural answer).
    pub score: f32,
    /// The score calibrated into the probability that this answer is right (calibrated bundles).
    pub confidence: Option<f32>,
    /// For the answer to a plural query, each object's own box (this box is their union); empty otherwise.
    pub objects: Vec<ScoredBox>,
}

impl ScoredBox {
    /// The boxes whose points make this answer's cloud: its objects' for a plural answer, else itself.
    pub fn parts(&self) -> Vec<[f32; 4]> {
        if self.objects.is_empty() {
            vec![self.xyxy]
        } else {
            self.objects.iter().map(|o| o.xyxy).collect()
        }
    }
}

/// The boxes that reach the confidence threshold, and whether any did.
#[derive(Clone, Debug, PartialEq)]
pub struct Answer {
    /// The decoded boxes at or over the threshold, best first (empty: not found).
    pub boxes: Vec<ScoredBox>,
    /// False when a threshold applied and no box reached it.
    pub found: bool,
    /// The best box's confidence, also when it fell short (calibrated bundles).
    pub best_confidence: Option<f32>,
}

/// A confidence threshold was asked of a bundle that has no calibration.
#[derive(Debug, thiserror::Error)]
#[error("this model has no calibrated confidence (its manifest has no boxes.confidence): leave min_confidence out, or use min_score")]
pub struct NotCalibrated;

/// IoU above which a lower-scored box is a duplicate of a kept one.
const NMS_IOU: f32 = 0.4;

impl Decoder {
    /// The best `top_k` distinct boxes scoring at least `min_score`, in pixels of a `width`×`height`
    /// image. For a query the model calls plural the first is the union of its objects' boxes.
    pub fn boxes(&self, out: &session::RawOutput, top_k: usize, min_score: f32, width: u32, height: u32) -> Vec<ScoredBox> {
        let plural = self.plural.filter(|_| out.plural_logit.is_some_and(|l| l >= 0.0));
        // Decode only the strongest candidates: NMS never needs more than a few hundred.
        let wanted = plural.map_or(top_k, |p| top_k.max(p.max_boxes));
        let mut order: Vec<usize> = (0..self.anchors.len()).collect();
        // (`min` last: `clamp` would panic for a graph with fewer than 64 anchors.)
        let keep = (wanted * 50).max(64).min(self.anchors.len());
        order.select_nth_unstable_by(keep - 1, |&a, &b| out.logits[b].total_cmp(&out.logits[a]));
        let mut cands = order[..keep]
            .iter()
            .map(|&i| {
                let t = [out.regression[i * 4], out.regression[i * 4 + 1], out.regression[i * 4 + 2], out.regression[i * 4 + 3]];
                (1.0 / (1.0 + (-out.logits[i]).exp()), anchors::decode(self.anchors[i], t))
            })
            .collect::<Vec<_>>();
        // Strongest first, for NMS and for voting alike.
        cands.sort_by(|a, b| b.0.total_cmp(&a.0));
        // The strongest candidates overlapping a kept box are among these (it is one of them).
        let refine = |b: anchors::YxBox| self.voting.map_or(b, |v| anchors::vote(b, &cands, v.min_iou, v.top));
        let mut boxes: Vec<ScoredBox> = anchors::nms(&cands, NMS_IOU, top_k, min_score)
            .into_iter()
            .map(|(score, b)| ScoredBox { xyxy: anchors::to_pixels(refine(b), width, height), score, confidence: self.confidence.map(|c| c.of_score(score)), objects: Vec::new() })
            .collect();
        if let (Some(p), Some(first)) = (plural, boxes.first_mut()) {
            let parts: Vec<(f32, anchors::YxBox)> = anchors::nms(&cands, p.nms_iou, p.max_boxes, 0.0)
                .into_iter()
                .enumerate()
                .filter(|(n, (score, _))| *n == 0 || *score >= p.min_score)
                .map(|(_, (score, b))| (score, refine(b)))
                .collect();
            let union = parts.iter().fold([f32::MAX, f32::MAX, f32::MIN, f32::MIN], |u, (_, b)| [u[0].min(b[0]), u[1].min(b[1]), u[2].max(b[2]), u[3].max(b[3])]);
            first.xyxy = anchors::to_pixels(union, width, height);
            first.objects = parts
                .into_iter()
                .map(|(score, b)| ScoredBox { xyxy: anchors::to_pixels(b, width, height), score, confidence: self.confidence.map(|c| c.of_score(score)), objects: Vec::new() })
                .collect();
        }
        boxes
    }

    /// The confidence of the model's best candidate in `out` (its strongest anchor), whatever
    /// `min_score` or `top_k` later keep; None for uncalibrated bundles.
    pub fn best_confidence(&self, out: &session::RawOutput) -> Option<f32> {
        let top = out.logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        self.confidence.filter(|_| top.is_finite()).map(|c| c.of_score(1.0 / (1.0 + (-top).exp())))
    }

    /// Keeps the boxes whose confidence reaches `min_confidence`, or else the bundle's own
    /// threshold: none left means the phrase names nothing the model can find in the image.
    /// Uncalibrated bundles keep every box (and refuse an explicit threshold). `best_confidence`
    /// (from [`Decoder::best_confidence`]) is reported whatever was kept.
    pub fn threshold(&self, mut boxes: Vec<ScoredBox>, min_confidence: Option<f32>, best_confidence: Option<f32>) -> Result<Answer, NotCalibrated> {
        let Some(rule) = self.confidence else {
            return match min_confidence {
                Some(_) => Err(NotCalibrated),
                None => Ok(Answer { found: !boxes.is_empty(), boxes, best_confidence }),
            };
        };
        let t = min_confidence.unwrap_or(rule.min_confidence);
        boxes.retain(|b| b.confidence.is_some_and(|c| c >= t));
        Ok(Answer { found: !boxes.is_empty(), boxes, best_confidence })
    }
}

/// Reads and validates `DIR/manifest.json`.
pub fn read_manifest(dir: &Path) -> Result<Manifest, ModelError> {
    let mpath = dir.join("manifest.json");
    let text = std::fs::read_to_string(&mpath).map_err(|e| ModelError::Missing { path: dir.display().to_string(), problem: format!("cannot read {}: {e}", mpath.display()) })?;
    let manifest: Manifest = serde_json::from_str(&text).map_err(|e| ModelError::ManifestParse { path: mpath.display().to_string(), problem: e.to_string() })?;
    manifest.validate().map_err(|source| ModelError::Manifest { path: mpath.display().to_string(), source })?;
    Ok(manifest)
}

impl Decoder {
    /// The decoder a bundle's manifest describes.
    pub fn from_manifest(manifest: &Manifest) -> Self {
        Self { anchors: anchors::generate(&manifest.anchors), voting: manifest.boxes.voting, plural: manifest.boxes.plural, confidence: manifest.boxes.confidence }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Three anchors: two overlapping on the left half, one apart on the right; zero regression.
    fn output(logits: [f32; 3]) -> (Vec<anchors::YxBox>, session::RawOutput) {
        let anchors = vec![[-1.0, -1.0, 1.0, 0.0], [-1.0, -1.0, 1.0, 0.2], [-1.0, 0.5, 1.0, 1.0]];
        (anchors, session::RawOutput { logits: logits.to_vec(), regression: vec![0.0; 12], plural_logit: None, detections: None, tokens: None, class_probs: None, parts: Default::default() })
    }

    #[test]
    fn voting_moves_each_answer_box_towards_its_overlapping_candidates() {
        let logit = |p: f32| (p / (1.0 - p)).ln();
        let (anchors, out) = output([logit(0.75), logit(0.25), logit(0.5)]);
        let plain = Decoder { anchors: anchors.clone(), voting: None, plural: None, confidence: None };
        let voted = Decoder { anchors, voting: Some(manifest::BoxVoting { min_iou: 0.5, top: 5 }), plural: None, confidence: None };
        // 100×100 pixels: x = (v + 1) * 50.
        let p = plain.boxes(&out, 2, 0.0, 100, 100);
        assert_eq!(p.iter().map(|b| b.xyxy).collect::<Vec<_>>(), vec![[0.0, 0.0, 50.0, 100.0], [75.0, 0.0, 100.0, 100.0]]);
        let v = voted.boxes(&out, 2, 0.0, 100, 100);
        // x2 = ((0.75 * 0 + 0.25 * 0.2) / 1.0 + 1) * 50 = 52.5; the score stays the top anchor's.
        assert!((v[0].xyxy[2] - 52.5).abs() < 1e-4 && (v[0].score - 0.75).abs() < 1e-6, "{:?}", v[0]);
        // The right box has no overlapping candidate but itself.
        assert_eq!(v[1].xyxy, p[1].xyxy);
    }

    #[test]
    fn plural_answers_match_the_shared_cases() {
        // The same cases as training/tests/test_anchors_loss.py: each candidate becomes an anchor
        // with zero regression, and a 2×2-pixel image makes pixels = normalised + 1.
        let doc: serde_json::Value = serde_json::from_str(include_str!("../../tests/data/plural_union_cases.json")).unwrap();
        let cases = doc["cases"].as_array().unwrap();
        assert!(cases.len() >= 4);
        let f = |v: &serde_json::Value| v.as_f64().unwrap() as f32;
        for c in cases {
            let rows = c["candidates"].as_array().unwrap();
            let anchors: Vec<anchors::YxBox> = rows.iter().map(|r| [f(&r[1]), f(&r[2]), f(&r[3]), f(&r[4])]).collect();
            let logits = rows.iter().map(|r| (f(&r[0]) / (1.0 - f(&r[0]))).ln()).collect();
            let voting = c["voting"].as_object().map(|v| manifest::BoxVoting { min_iou: f(&v["min_iou"]), top: v["top"].as_u64().unwrap() as usize });
            let rule = manifest::PluralUnion { min_score: f(&c["min_score"]), nms_iou: f(&c["nms_iou"]), max_boxes: c["max_boxes"].as_u64().unwrap() as usize };
            let decoder = Decoder { anchors: anchors.clone(), voting, plural: Some(rule), confidence: None };
            let e: Vec<f32> = c["expected"].as_array().unwrap().iter().map(f).collect();
            let out = session::RawOutput { logits, regression: vec![0.0; rows.len() * 4], plural_logit: Some(2.0), detections: None, tokens: None, class_probs: None, parts: Default::default() };
            let b = decoder.boxes(&out, 1, 0.0, 2, 2);
            let want = [e[1] + 1.0, e[0] + 1.0, e[3] + 1.0, e[2] + 1.0];
            assert!(b.len() == 1 && b[0].xyxy.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-5), "{}: {:?} vs {want:?}", c["why"], b[0].xyxy);
            // Its objects are listed, strongest first, and the score is the strongest one's.
            assert!(!b[0].objects.is_empty() && b[0].objects[0].score == b[0].score && b[0].objects.windows(2).all(|w| w[0].score >= w[1].score));
            // The same output read as singular: the strongest box alone, no objects.
            let single = decoder.boxes(&session::RawOutput { plural_logit: Some(-2.0), ..out }, 1, 0.0, 2, 2);
            assert!(single[0].objects.is_empty() && single[0].score == b[0].score);
        }
    }

    #[test]
    fn the_confidence_threshold_keeps_only_boxes_that_reach_it_and_says_when_none_did() {
        let logit = |p: f32| (p / (1.0 - p)).ln();
        let (anchors, out) = output([logit(0.9), logit(0.2), logit(0.6)]);
        let rule = manifest::ConfidenceRule { a: 1.0, b: 0.0, min_confidence: 0.5 };
        let d = Decoder { anchors: anchors.clone(), voting: None, plural: None, confidence: Some(rule) };
        let boxes = d.boxes(&out, 2, 0.0, 100, 100);
        assert!((boxes[0].confidence.unwrap() - 0.9).abs() < 1e-5);
        let best = d.best_confidence(&out);
        assert_eq!(best, boxes[0].confidence);
        let a = d.threshold(boxes.clone(), None, best).unwrap();
        assert!(a.found && a.boxes.len() == 2 && a.best_confidence == boxes[0].confidence);
        let a = d.threshold(boxes.clone(), Some(0.7), best).unwrap();
        assert_eq!(a.boxes.len(), 1);
        let a = d.threshold(boxes.clone(), Some(0.95), best).unwrap();
        assert!(!a.found && a.boxes.is_empty() && (a.best_confidence.unwrap() - 0.9).abs() < 1e-5);
        // A min_score that no box reaches still leaves the best candidate's confidence to report.
        let none = d.boxes(&out, 2, 0.95, 100, 100);
        let a = d.threshold(none, None, d.best_confidence(&out)).unwrap();
        assert!(!a.found && (a.best_confidence.unwrap() - 0.9).abs() < 1e-5);
        // Without calibration every box is kept, and an explicit threshold is refused.
        let plain = Decoder { anchors, voting: None, plural: None, confidence: None };
        let boxes = plain.boxes(&out, 2, 0.0, 100, 100);
        assert!(boxes[0].confidence.is_none());
        assert!(plain.threshold(boxes.clone(), None, None).unwrap().found);
        assert!(plain.threshold(boxes, Some(0.5), None).is_err());
    }
}
