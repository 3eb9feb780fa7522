//! `manifest.json`: the contract between `training/` and the server — how to feed the graph
//! and decode its outputs. A manifest the server cannot honour is refused at start-up with a
//! message naming the field.

use serde::{Deserialize, Serialize};

/// The bundle format this server reads.
pub const BUNDLE_FORMAT_VERSION: u32 = 1;

/// Graph input names.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct InputNames {
    /// f32 [B,3,H,W].
    pub image: String,
    /// f32 [B,T,D].
    pub qvec: String,
    /// i64 [B].
    pub qlens: String,
}

/// Graph output names.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct OutputNames {
    /// f32 [B,A,1] anchor logits.
    pub scores: String,
    /// f32 [B,A,4] regression.
    pub regression: String,
    /// f32 [B] logits that a query refers to several objects; absent for models that answer
    /// plural queries with one union box (older bundles, upstream models).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plural: Option<String>,
}

/// How images are fed.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ImageSpec {
    /// Input width.
    pub width: usize,
    /// Input height.
    pub height: usize,
    /// Only "rgb".
    pub channel_order: String,
    /// Divisor from 0..255.
    pub scale: f32,
    /// Per-channel mean after scaling.
    pub mean: [f32; 3],
    /// Per-channel std after scaling.
    pub std: [f32; 3],
    /// Only "bilinear".
    pub resize: String,
}

/// CLAHE before inference.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ClaheSpec {
    /// Whether the model was trained on CLAHE-enhanced images.
    pub enabled: bool,
    /// OpenCV clipLimit.
    pub clip_limit: f32,
    /// OpenCV tileGridSize [x, y].
    pub tile_grid: [usize; 2],
    /// Only "yuv" (CLAHE on the Y channel).
    pub colour_space: String,
    /// Where CLAHE runs: on the frame as it comes, or on the model's input after the resize.
    #[serde(default)]
    pub at: ClaheAt,
}

/// Where in preprocessing CLAHE runs (the model must have been trained, or measured, that way).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ClaheAt {
    /// On the frame at its own resolution, before the resize (as the paper's server does).
    #[default]
    Frame,
    /// After the resize, on the model-sized image: the same tiles over a fraction of the pixels.
    ModelInput,
}

/// Word vectors and query limits.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct WordsSpec {
    /// Word list file, one word per line.
    pub vocab: String,
    /// Vector file.
    pub vectors: String,
    /// "f16" (little-endian float16) or "i8" (per word a float16 scale, then one signed byte a dimension).
    pub dtype: String,
    /// Vector dimension.
    pub dim: usize,
    /// Number of words.
    pub count: usize,
    /// Maximum query length in tokens.
    pub max_query_len: usize,
    /// Only "lowercase_alnum_runs".
    pub tokenizer: String,
    /// Where the vectors come from.
    #[serde(default)]
    pub source: String,
}

/// Anchor layout, in the graph's output order.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct AnchorSpec {
    /// Height/width ratios.
    pub ratios: Vec<f32>,
    /// Scales.
    pub scales: Vec<f32>,
    /// Multiplier on anchor sizes (1 = upstream ZSGNet).
    #[serde(default = "one")]
    pub anchor_scale: f32,
    /// Feature-map sizes [h, w] in output order.
    pub feature_maps: Vec<[usize; 2]>,
    /// Anchors per cell (= ratios × scales).
    pub per_cell: usize,
}

fn one() -> f32 {
    1.0
}

/// Box conventions.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct BoxSpec {
    /// Only "yxyx_minus1_1".
    pub convention: String,
    /// Only "zsgnet_cthw_exp".
    pub regression: String,
    /// Box voting on the answer boxes; absent (older bundles, upstream models): each box is its
    /// anchor's regression as is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub voting: Option<BoxVoting>,
    /// How to answer a query the plurality output calls plural; present exactly when
    /// `outputs.plural` is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub plural: Option<PluralUnion>,
    /// The answer's score calibrated into the probability that it is right, and the threshold
    /// under which the answer is "not found"; absent (uncalibrated bundles): every answer is found.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub confidence: Option<ConfidenceRule>,
}

/// Platt scaling of the answer's logit, fitted on validation queries (absent-object ones among
/// them): confidence = sigmoid(a·logit + b); below `min_confidence` nothing is found.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ConfidenceRule {
    /// Slope on the logit.
    pub a: f32,
    /// Offset.
    pub b: f32,
    /// Least confidence of an answer that counts as found (chosen on validation data).
    pub min_confidence: f32,
}

impl ConfidenceRule {
    /// The calibrated confidence of a box whose sigmoid score is `score`.
    pub fn of_score(&self, score: f32) -> f32 {
        // The score is the sigmoid of the logit; its inverse, kept finite at 0 and 1.
        let s = (score as f64).clamp(1e-12, 1.0 - 1e-12);
        let logit = (s / (1.0 - s)).ln();
        (1.0 / (1.0 + (-(self.a as f64 * logit + self.b as f64)).exp())) as f32
    }
}

/// The answer to a plural query: the union of the distinct boxes (non-maximum suppression at
/// IoU `nms_iou`, each refined by box voting) that score at least `min_score` — the strongest
/// always —, at most `max_boxes` of them. Their own boxes go with it as the answer's objects.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct PluralUnion {
    /// Least score for a box to join the union.
    pub min_score: f32,
    /// IoU above which a box is a duplicate of a stronger one.
    pub nms_iou: f32,
    /// Most objects in one answer.
    pub max_boxes: usize,
}

/// Box voting: an answer box becomes the score-weighted mean of the strongest candidate boxes
/// overlapping it, which steadies the regression of boxes no single anchor fits well (the union
/// box of a plural query).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct BoxVoting {
    /// Least IoU with the answer box for a candidate to vote.
    pub min_iou: f32,
    /// How many of the overlapping candidates vote, strongest first (the answer box's own included).
    pub top: usize,
}

/// The whole manifest.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct Manifest {
    /// Always "zsg-bundle".
    pub format: String,
    /// Bundle format version.
    pub format_version: u32,
    /// Model name reported to clients.
    pub name: String,
    /// ONNX file.
    pub model: String,
    /// Input names.
    pub inputs: InputNames,
    /// Output names.
    pub outputs: OutputNames,
    /// Image feeding.
    pub image: ImageSpec,
    /// CLAHE.
    pub clahe: ClaheSpec,
    /// Words.
    pub words: WordsSpec,
    /// Anchors.
    pub anchors: AnchorSpec,
    /// Boxes.
    pub boxes: BoxSpec,
    /// Training data, steps, measured accuracy: free-form.
    #[serde(default)]
    pub provenance: serde_json::Value,
    /// How the ONNX graph was made from the weights (precision, quantization); absent in
    /// bundles from before `quantize`, whose graphs are float.
    #[serde(default)]
    pub graph: Option<GraphSpec>,
    /// The composed route for photographs: a COCO detector's boxes named through a noun lexicon;
    /// absent: the ZSG network answers every phrase.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub composed: Option<ComposedSpec>,
}

/// The composed route's parts and how its answers are scored.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ComposedSpec {
    /// The detector's ONNX file: input `image` f32 [B,3,S,S] (RGB, 0..255), outputs `heat`
    /// [B,C,S/4,S/4] (class scores) and `sides` [B,4,S/4,S/4] (box sides in units of 16 pixels).
    pub detector: String,
    /// The detector's square input side S.
    pub detector_size: usize,
    /// The noun lexicon (format zsg-lexicon 1): which detector classes a noun names, and how.
    pub lexicon: String,
    /// The frame gate (format zsg-gate 1): frames it calls renders go to the ZSG network; absent:
    /// the composed route answers every phrase whose noun it can map, on any frame.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gate: Option<String>,
    /// The patch-feature trunk that taught examples are matched with (absent: nothing can be taught).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub trunk: Option<TrunkSpec>,
    /// The bundle's prototype bank (format zsg-bank 1): the trunk's mean token and the examples
    /// the bundle was taught; required with `trunk`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bank: Option<String>,
    /// The ImageNet-1k classifier that names the detector's boxes for nouns no COCO class names
    /// (absent: such nouns are read as their nearest class name, or not at all).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub classifier: Option<ClassifierSpec>,
    /// The answer's features weighed into its confidence.
    pub confidence: ComposedConfidence,
}

/// The ImageNet-1k classifier: too large to commit, so built on each machine (`make classifier`)
/// and checked against the digest recorded here.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ClassifierSpec {
    /// The ONNX file: input `image` f32 [B,3,S,S] (RGB, 0..255), output `logits` [B,1000] (the
    /// classes in the order of their WordNet ids, as the lexicon's `imagenet.classes` lists them).
    pub file: String,
    /// Its SHA-256.
    pub sha256: String,
    /// The square side S each box is resized to.
    pub size: usize,
    /// How many of a frame's boxes it names: the detector's strongest, whatever their class.
    pub boxes: usize,
    /// The command that builds it.
    pub build: String,
}

/// The patch-feature trunk: too large to commit, so built on each machine (`make trunk`) and
/// checked against the digest recorded here.
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct TrunkSpec {
    /// The ONNX file: input `input_image` f32 [B,3,S,S] (ImageNet-normalised RGB), output `tokens`
    /// [B,1+(S/14)²,D] (the class token, then the patches row by row).
    pub file: String,
    /// Its SHA-256.
    pub sha256: String,
    /// The square input side S.
    pub size: usize,
    /// The command that builds it.
    pub build: String,
}

/// Logistic calibration of a composed answer: confidence = sigmoid(bias + Σ weight·feature),
/// fitted on the real-photo validation half; below `min_confidence` nothing is found.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct ComposedConfidence {
    /// Weight per feature name (`compose::features` lists them); a missing one weighs 0.
    pub weights: std::collections::BTreeMap<String, f32>,
    /// Offset.
    pub bias: f32,
    /// Least confidence of an answer that counts as found.
    pub min_confidence: f32,
    /// Least word-vector cosine for a noun the lexicon lacks to be read as its nearest class name.
    pub min_similarity: f32,
    /// How a taught noun's candidates are ordered (which box is the object), where that is not
    /// how sure the answer is: the weights of a logit over the same features, with the same
    /// bias. A box that fits the lit-up patches best is the object's; whether the object is
    /// there at all is told by how much more it looks like the taught examples than like
    /// untaught things. Empty: ordered by confidence.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub taught_rank: std::collections::BTreeMap<String, f32>,
}

/// How a bundle's ONNX graph was made (`python -m zsg_train quantize` writes it).
#[derive(Clone, Debug, Serialize, Deserialize, utoipa::ToSchema)]
pub struct GraphSpec {
    /// "int8" (statically quantized) or "fp32".
    pub precision: String,
    /// The quantization recipe and calibration data: free-form.
    #[serde(default)]
    #[schema(value_type = Object)]
    pub quantization: serde_json::Value,
}

impl Manifest {
    /// The graph's precision: "int8" or "fp32" (older bundles say nothing and are float).
    pub fn precision(&self) -> &str {
        self.graph.as_ref().map_or("fp32", |g| g.precision.as_str())
    }
}

/// A manifest the server cannot honour.
#[derive(Debug, thiserror::Error)]
#[error("manifest field `{field}`: {problem}")]
pub struct ManifestError {
    /// Dotted field path.
    pub field: &'static str,
    /// What is wrong and what is supported.
    pub problem: String,
}

fn check(ok: bool, field: &'static str, problem: impl FnOnce() -> String) -> Result<(), ManifestError> {
    if ok {
        Ok(())
    } else {
        Err(ManifestError { field, problem: problem() })
    }
}

impl Manifest {
    /// Checks everything the server relies on.
    pub fn validate(&self) -> Result<(), ManifestError> {
        check(self.format == "zsg-bundle", "format", || format!("is {:?}; expected \"zsg-bundle\"", self.format))?;
        check(self.format_version == BUNDLE_FORMAT_VERSION, "format_version", || format!("is {}; this server reads version {BUNDLE_FORMAT_VERSION}", self.format_version))?;
        let im = &self.image;
        check(im.width >= 16 && im.height >= 16 && im.width <= 4096 && im.height <= 4096, "image.width/height", || format!("{}×{} is outside 16..=4096", im.width, im.height))?;
        check(im.channel_order == "rgb", "image.channel_order", || format!("{:?} is not supported; only \"rgb\"", im.channel_order))?;
        check(im.resize == "bilinear", "image.resize", || format!("{:?} is not supported; only \"bilinear\"", im.resize))?;
        check(im.scale > 0.0 && im.std.iter().all(|s| *s > 0.0), "image.scale/std", || "must be positive".into())?;
        let c = &self.clahe;
        check(c.colour_space == "yuv", "clahe.colour_space", || format!("{:?} is not supported; only \"yuv\"", c.colour_space))?;
        check(c.clip_limit >= 0.0 && c.tile_grid.iter().all(|t| (1..=64).contains(t)), "clahe", || "clip_limit must be ≥ 0 and tile_grid within 1..=64".into())?;
        let w = &self.words;
        check(VectorStorage::parse(&w.dtype).is_some(), "words.dtype", || format!("{:?} is not supported; only \"f16\" or \"i8\"", w.dtype))?;
        check(w.tokenizer == "lowercase_alnum_runs", "words.tokenizer", || format!("{:?} is not supported; only \"lowercase_alnum_runs\"", w.tokenizer))?;
        check(w.dim > 0 && w.max_query_len > 0, "words.dim/max_query_len", || "must be positive".into())?;
        let a = &self.anchors;
        check(!a.ratios.is_empty() && !a.scales.is_empty() && a.ratios.iter().chain(&a.scales).all(|v| *v > 0.0), "anchors.ratios/scales", || "must be non-empty and positive".into())?;
        check(a.per_cell == a.ratios.len() * a.scales.len(), "anchors.per_cell", || format!("is {} but ratios × scales = {}", a.per_cell, a.ratios.len() * a.scales.len()))?;
        check(!a.feature_maps.is_empty() && a.feature_maps.iter().all(|[h, w]| (1..=im.height).contains(h) && (1..=im.width).contains(w)), "anchors.feature_maps", || {
            format!("must be a non-empty list of positive [h, w], none finer than the {}×{} input", im.width, im.height)
        })?;
        check(a.feature_maps.len() <= 16 && a.per_cell <= 256, "anchors", || format!("{} feature maps of {} anchors per cell: at most 16 maps of 256", a.feature_maps.len(), a.per_cell))?;
        check(a.anchor_scale > 0.0, "anchors.anchor_scale", || "must be positive".into())?;
        check(self.boxes.convention == "yxyx_minus1_1", "boxes.convention", || format!("{:?} is not supported; only \"yxyx_minus1_1\" (upstream ZSGNet)", self.boxes.convention))?;
        check(self.boxes.regression == "zsgnet_cthw_exp", "boxes.regression", || format!("{:?} is not supported; only \"zsgnet_cthw_exp\"", self.boxes.regression))?;
        if let Some(v) = self.boxes.voting {
            check(v.min_iou > 0.0 && v.min_iou <= 1.0 && v.top >= 1, "boxes.voting", || format!("min_iou {} must be in (0, 1] and top {} at least 1", v.min_iou, v.top))?;
        }
        check(self.outputs.plural.is_some() == self.boxes.plural.is_some(), "boxes.plural", || {
            "must be given exactly when outputs.plural is (a plurality output needs its decoding rule, and the rule its output)".into()
        })?;
        if let Some(p) = self.boxes.plural {
            check((0.0..=1.0).contains(&p.min_score) && p.nms_iou > 0.0 && p.nms_iou <= 1.0 && (1..=100).contains(&p.max_boxes), "boxes.plural", || {
                format!("min_score {} must be in [0, 1], nms_iou {} in (0, 1] and max_boxes {} within 1..=100", p.min_score, p.nms_iou, p.max_boxes)
            })?;
        }
        if let Some(c) = self.boxes.confidence {
            check(c.a.is_finite() && c.a > 0.0 && c.b.is_finite() && (0.0..=1.0).contains(&c.min_confidence), "boxes.confidence", || {
                format!("a {} must be positive, b {} finite and min_confidence {} in [0, 1]", c.a, c.b, c.min_confidence)
            })?;
        }
        if let Some(c) = &self.composed {
            check((32..=1024).contains(&c.detector_size) && c.detector_size % 32 == 0, "composed.detector_size", || format!("{} must be a multiple of 32 within 32..=1024", c.detector_size))?;
            let k = &c.confidence;
            check(
                k.bias.is_finite() && k.weights.values().all(|w| w.is_finite()) && (0.0..=1.0).contains(&k.min_confidence) && (-1.0..=1.0).contains(&k.min_similarity),
                "composed.confidence",
                || format!("bias and weights must be finite, min_confidence {} in [0, 1] and min_similarity {} in [-1, 1]", k.min_confidence, k.min_similarity),
            )?;
        }
        Ok(())
    }

    /// Total anchors the graph must output.
    pub fn anchor_count(&self) -> usize {
        self.anchors.feature_maps.iter().map(|[h, w]| h * w).sum::<usize>() * self.anchors.per_cell
    }
}

/// How a bundle stores its word vectors (the manifest's `words.dtype`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum VectorStorage {
    /// Little-endian float16, words × dim.
    F16,
    /// Per word: its scale as little-endian float16, then dim signed bytes; value = byte × scale.
    I8,
}

impl VectorStorage {
    /// The storage a manifest's `words.dtype` names, if supported.
    pub fn parse(dtype: &str) -> Option<Self> {
        match dtype {
            "f16" => Some(Self::F16),
            "i8" => Some(Self::I8),
            _ => None,
        }
    }

    /// The manifest's name for it.
    pub fn name(self) -> &'static str {
        match self {
            Self::F16 => "f16",
            Self::I8 => "i8",
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn default_bundle() -> serde_json::Value {
        serde_json::from_str(include_str!("../../models/zsg-lite-synth/manifest.json")).unwrap()
    }

    /// Every leaf of a JSON document, as a JSON pointer.
    fn leaves(v: &serde_json::Value, at: String, out: &mut Vec<String>) {
        match v {
            serde_json::Value::Object(o) => o.iter().for_each(|(k, v)| leaves(v, format!("{at}/{k}"), out)),
            serde_json::Value::Array(a) => a.iter().enumerate().for_each(|(i, v)| leaves(v, format!("{at}/{i}"), out)),
            _ => out.push(at),
        }
    }

    fn any_json() -> impl proptest::strategy::Strategy<Value = serde_json::Value> {
        use proptest::prelude::*;
        use serde_json::json;
        prop_oneof![
            Just(serde_json::Value::Null),
            any::<bool>().prop_map(|b| json!(b)),
            any::<i64>().prop_map(|v| json!(v)),
            any::<u64>().prop_map(|v| json!(v)),
            any::<f64>().prop_map(|v| json!(v)),
            "[a-z_]{0,8}".prop_map(|s| json!(s)),
            Just(json!([])),
            Just(json!({}))
        ]
    }

    proptest::proptest! {
        #![proptest_config(crate::fuzz::config())]

        /// The default bundle's manifest with random leaves replaced by random JSON: it parses
        /// and validates, or is refused naming a field; what validates decodes without panicking.
        #[test]
        fn fuzz_a_damaged_manifest_is_refused_or_usable(edits in proptest::collection::vec((proptest::prelude::any::<usize>(), any_json()), 1..4)) {
            let mut m = default_bundle();
            let mut paths = Vec::new();
            leaves(&m, String::new(), &mut paths);
            for (i, value) in edits {
                if let Some(leaf) = m.pointer_mut(&paths[i % paths.len()]) {
                    *leaf = value;
                }
            }
            let Ok(manifest) = serde_json::from_value::<Manifest>(m) else { return Ok(()) };
            match manifest.validate() {
                Ok(()) => {
                    let decoder = crate::model::Decoder::from_manifest(&manifest);
                    proptest::prop_assert_eq!(decoder.anchors.len(), manifest.anchor_count());
                }
                Err(e) => proptest::prop_assert!(!e.field.is_empty()),
            }
        }
    }

    #[test]
    fn box_voting_is_read_checked_and_optional() {
        let m: Manifest = serde_json::from_value(default_bundle()).unwrap();
        m.validate().unwrap();
        assert_eq!(m.boxes.voting, Some(BoxVoting { min_iou: 0.5, top: 5 }));
        // Older bundles and upstream models have none: boxes are decoded as they come.
        let mut old = default_bundle();
        old["boxes"].as_object_mut().unwrap().remove("voting");
        let m: Manifest = serde_json::from_value(old).unwrap();
        assert!(m.validate().is_ok() && m.boxes.voting.is_none());
        let mut bad = default_bundle();
        bad["boxes"]["voting"]["top"] = 0.into();
        let e = serde_json::from_value::<Manifest>(bad).unwrap().validate().unwrap_err();
        assert_eq!(e.field, "boxes.voting");
    }

    #[test]
    fn plural_union_needs_its_output_and_sane_settings() {
        let mut m = default_bundle();
        m["outputs"]["plural"] = "plural_out".into();
        m["boxes"]["plural"] = serde_json::json!({"min_score": 0.3, "nms_iou": 0.4, "max_boxes": 10});
        let ok: Manifest = serde_json::from_value(m.clone()).unwrap();
        ok.validate().unwrap();
        assert_eq!(ok.boxes.plural, Some(PluralUnion { min_score: 0.3, nms_iou: 0.4, max_boxes: 10 }));
        for (field, bad) in [("outputs", serde_json::Value::Null), ("max_boxes", 0.into()), ("min_score", 1.5.into())] {
            let mut b = m.clone();
            if field == "outputs" {
                b["outputs"].as_object_mut().unwrap().remove("plural");
            } else {
                b["boxes"]["plural"][field] = bad;
            }
            let e = serde_json::from_value::<Manifest>(b).unwrap().validate().unwrap_err();
            assert_eq!(e.field, "boxes.plural", "{field}: {e}");
        }
    }

    #[test]
    fn a_confidence_rule_is_optional_and_checked_and_is_platt_scaling_of_the_logit() {
        let mut m = default_bundle();
        m["boxes"]["confidence"] = serde_json::json!({"a": 2.0, "b": -1.0, "min_confidence": 0.4});
        let ok: Manifest = serde_json::from_value(m.clone()).unwrap();
        ok.validate().unwrap();
        let rule = ok.boxes.confidence.unwrap();
        // A score of sigmoid(1.5) is a logit of 1.5: confidence sigmoid(2·1.5 − 1) = sigmoid(2).
        let score = 1.0 / (1.0 + (-1.5f32).exp());
        assert!((rule.of_score(score) - 1.0 / (1.0 + (-2.0f32).exp())).abs() < 1e-5);
        assert!(rule.of_score(0.0) < 1e-6 && rule.of_score(1.0) > 1.0 - 1e-6);
        for (field, bad) in [("a", serde_json::json!(-1.0)), ("min_confidence", serde_json::json!(1.2))] {
            let mut b = m.clone();
            b["boxes"]["confidence"][field] = bad;
            let e = serde_json::from_value::<Manifest>(b).unwrap().validate().unwrap_err();
            assert_eq!(e.field, "boxes.confidence", "{field}: {e}");
        }
    }
}
