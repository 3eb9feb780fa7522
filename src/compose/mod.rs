//! The composed route for photographs: the phrase's noun is mapped through the lexicon onto the
//! COCO detector's classes, the detector's peaks for those classes are the candidates, and the
//! phrase's colours, place among the kind, landmark and plurality choose among them. Each
//! candidate's confidence is a logistic function of its features (detector score, margin over
//! the rival classes at the same cell, how the noun names the class, colour share, relation),
//! with weights and a threshold from the bundle's manifest: a margin, not a raw score, says
//! "this is a cup".
//!
//! A phrase whose noun maps to no class is not this route's to answer (`Composer::answer` says
//! None); `grounding` then decides who does.

pub mod bank;
pub mod colour;
pub mod gate;
pub mod lexicon;

use std::collections::BTreeMap;
use std::path::Path;

use crate::model::anchors::iou;
use crate::model::classifier::ClassifiedBoxes;
use crate::model::detector::DetectorMaps;
use crate::model::manifest::ComposedConfidence;
use crate::model::trunk::PatchTokens;
use crate::model::ScoredBox;
use crate::preprocess::phrase::{Phrase, Place, Relation};
use crate::preprocess::words::WordVectors;
pub use bank::{Bank, Example, FramePatches};
pub use gate::Gate;
pub use lexicon::{ImageNetResolved, Kind, Lexicon, PartError, Resolved};

/// Classes the detector scores (COCO's 80); the lexicon must name as many.
pub const DETECTOR_CLASSES: usize = 80;
/// Least detector score for a peak to be a candidate at all (the calibration decides the rest).
const MIN_PEAK: f32 = 0.02;
/// Least score of any class for a peak to be a candidate box for a taught noun: the detector's
/// peaks are boxes around things, whatever it calls them.
const MIN_OBJECT_PEAK: f32 = 0.03;
/// Most such class-agnostic boxes read per frame.
const MAX_OBJECT_PEAKS: usize = 100;
/// Most candidates read per phrase.
const MAX_CANDIDATES: usize = 30;
/// Peaks of different classes on one object: the weaker is dropped above this IoU.
const SAME_OBJECT_IOU: f32 = 0.6;
/// The least detector score, as a share of the best candidate's, of a candidate counted among
/// those a place word chooses from.
const PLACE_SHARE: f32 = 0.4;
/// A colour word rules a candidate out when its share of the colour is under this part of the
/// most coloured candidate's: measured against the candidates' own colours, and only where the
/// two differ by far, because the palette misnames photographs' shaded and lit pixels often
/// enough (a black lens cap's pixels mostly grey) that a nearer call loses right answers.
const COLOUR_RIVAL_SHARE: f32 = 0.1;
/// The least share of the colour the most coloured candidate needs before the colour word rules
/// any other out (below it the colour is not clearly anywhere, and no candidate is ruled out).
const COLOUR_EVIDENCE: f32 = 0.5;
/// The features a confidence is computed from, by name (the manifest's weights use these names).
pub const FEATURES: &[&str] = &[
    "score",
    "margin",
    "kind_name",
    "kind_kind_of",
    "kind_group",
    "kind_sibling",
    "kind_nearest",
    "similarity",
    "colour",
    "colour_asked",
    "relation",
    "relation_asked",
    "taught",
    "taught_fit",
    "taught_mean",
    "taught_margin",
    "taught_name",
    "taught_name_margin",
    "taught_objectness",
    "imagenet",
    "imagenet_prob",
    "imagenet_margin",
    "imagenet_objectness",
    "imagenet_level",
];
/// The most of the noun's ImageNet classes an answer names (those the box is most likely of).
const NAMED_CLASSES: usize = 3;

/// Which part of the service answered a phrase.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Route {
    /// The ZSG network: frames the gate calls renders, and bundles without the composed route
    /// (or without a gate: phrases whose noun maps to no detector class).
    ZsgNetwork,
    /// The detector's class for the noun, through the lexicon.
    DetectorClass,
    /// The detector's class whose name is nearest the noun's word vector.
    NearestNoun,
    /// Nothing was searched for: the phrase's noun is a word no part of the bundle can read, or
    /// (on a photograph) one no class, name or taught example knows.
    UnknownNoun,
    /// The noun's taught examples in the prototype bank, matched on the trunk's patch tokens.
    Prototype,
    /// The detector's strongest boxes, whatever their class, named by the ImageNet classifier.
    ImageNetClass,
}

impl Route {
    /// Every route, for what must name each one (the demo page's descriptions).
    pub const ALL: [Route; 6] = [Self::ZsgNetwork, Self::DetectorClass, Self::NearestNoun, Self::UnknownNoun, Self::Prototype, Self::ImageNetClass];

    /// Its name in answers.
    pub fn name(self) -> &'static str {
        match self {
            Self::ZsgNetwork => "zsg_network",
            Self::DetectorClass => "detector_class",
            Self::NearestNoun => "nearest_noun",
            Self::UnknownNoun => "unknown_noun",
            Self::Prototype => "prototype",
            Self::ImageNetClass => "imagenet_class",
        }
    }
}

/// One detector candidate for the phrase.
#[derive(Clone, Debug)]
struct Candidate {
    /// (x1, y1, x2, y2) in frame pixels.
    xyxy: [f32; 4],
    /// Its class's detector score (for a taught noun, the best class's: how much of a thing it is).
    score: f32,
    /// How strongly it is of the kind, for choosing by place among the strong ones.
    strength: f32,
    /// Feature values in `FEATURES` order.
    features: Vec<f32>,
    /// Which of the frame's classified boxes it is (the ImageNet route).
    classified: Option<usize>,
    /// The calibrated confidence.
    confidence: f32,
    /// What orders candidates: the logit, or for a taught noun the bundle's ranking of its boxes.
    rank: f32,
}

/// A candidate's box and the values of its `FEATURES`.
#[derive(Clone, Debug, PartialEq)]
pub struct CandidateFeatures {
    /// (x1, y1, x2, y2) in frame pixels.
    pub xyxy: [f32; 4],
    /// One value per name of `FEATURES`.
    pub values: Vec<f32>,
    /// Its confidence: for a phrase that means one object, the probability that it is the one.
    pub confidence: f32,
}

/// The composed route's answer to a phrase.
#[derive(Clone, Debug)]
pub struct ComposedAnswer {
    /// The boxes that reached the threshold, best first (for a plural phrase the first is the
    /// union of its objects).
    pub boxes: Vec<ScoredBox>,
    /// Whether the best answer reached the threshold.
    pub found: bool,
    /// The best answer's confidence, found or not.
    pub best_confidence: f32,
    /// The best answer's box, found or not.
    pub best_box: Option<[f32; 4]>,
    /// How the noun was mapped.
    pub route: Route,
    /// The noun as the lexicon knew it, and the classes it named.
    pub noun: String,
    /// The detector classes searched.
    pub classes: Vec<String>,
    /// Every candidate's box and features, best first (for calibration and for the curious).
    pub candidates: Vec<CandidateFeatures>,
}

/// What a phrase's noun is searched as.
enum Source<'a> {
    /// Detector classes, through the lexicon.
    Classes(Resolved),
    /// Taught examples: the noun as taught, how the frame's patches light up for it, and the
    /// frame's patches with the banks to name a box by.
    Taught(String, bank::NounMap, Box<TaughtFrame<'a>>),
    /// ImageNet classes, on the frame's boxes the classifier named, beside the detector classes
    /// of the lexicon's looser reading of the noun (a group, a sibling, the nearest name), if any.
    ImageNet(ImageNetResolved, &'a ClassifiedBoxes, Option<Resolved>),
}

/// A frame's patches and the banks that name its boxes.
struct TaughtFrame<'a> {
    /// The frame's tokens, mean-removed.
    patches: FramePatches,
    /// The server's taught examples, beside the bundle's bank.
    taught: Option<&'a Bank>,
}

/// The frame a phrase is answered on.
pub struct Scene<'a> {
    /// The detector's maps of the frame.
    pub maps: &'a DetectorMaps,
    /// The trunk's patch tokens of the frame, when the phrase's noun is taught.
    pub tokens: Option<&'a PatchTokens>,
    /// The server's taught examples (captures), beside the bundle's own bank.
    pub taught: Option<&'a Bank>,
    /// The frame's strongest boxes as the classifier named them, when the phrase needs them.
    pub classified: Option<&'a ClassifiedBoxes>,
    /// The frame, RGB8.
    pub rgb: &'a [u8],
    /// Its width.
    pub width: u32,
    /// Its height.
    pub height: u32,
}

/// A singular phrase means one object: its words that select (a place among the objects of the
/// kind, a landmark's side, a colour) choose among the candidates first, and each candidate's confidence
/// becomes the probability that it is the one the phrase means — of the kind, at the landmark's
/// side, and (with a place word) with exactly as many of the kind before it in the place's order
/// as the phrase says. These sum to at most 1 (the rest: the object is not there), so a rival
/// the words rule out is never the answer, and below the threshold the answer is "not found",
/// never the next candidate. Returns the candidates, most probable first, with those confidences.
fn select(phrase: &Phrase, scene: &Scene, cands: Vec<Candidate>, has_landmark: bool) -> Vec<Candidate> {
    let feature = |name: &str| FEATURES.iter().position(|n| *n == name).expect("a feature of FEATURES");
    let (relation, colour) = (feature("relation"), feature("colour"));
    let top = cands[0].strength;
    // A candidate the words can mean: at the landmark's side, and (for a place word) near the
    // best in strength (weak peaks on parts of an object are not objects of their own).
    let placed = |c: &Candidate| (!has_landmark || c.features[relation] > 0.0) && (phrase.place.is_none() || c.strength >= PLACE_SHARE * top);
    // And of the colour asked, as the candidates' own colours compare.
    let most_coloured = cands.iter().filter(|c| placed(c)).map(|c| c.features[colour]).fold(0.0, f32::max);
    let coloured = |c: &Candidate| phrase.colours.is_empty() || most_coloured < COLOUR_EVIDENCE || c.features[colour] >= COLOUR_RIVAL_SHARE * most_coloured;
    let mut order: Vec<usize> = (0..cands.len()).filter(|&i| placed(&cands[i]) && coloured(&cands[i])).collect();
    let rank = match phrase.place {
        Some((place, rank)) => {
            let key = |c: &Candidate| -> f32 {
                let b = c.xyxy;
                let (cx, cy) = ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0);
                let area = (b[2] - b[0]) * (b[3] - b[1]);
                match place {
                    Place::Left => cx,
                    Place::Right => -cx,
                    Place::Top => cy,
                    Place::Bottom => -cy,
                    Place::Middle => (cx - scene.width as f32 / 2.0).hypot(cy - scene.height as f32 / 2.0),
                    Place::Largest => -area,
                    Place::Smallest => area,
                    Place::Nearest => -b[3],
                    Place::Farthest => b[3],
                }
            };
            order.sort_by(|&a, &b| key(&cands[a]).total_cmp(&key(&cands[b])));
            rank
        }
        // Without a place word the order is the candidates' own (most confident first): the
        // best keeps its confidence, and each other is the object only if no better one is.
        None => 0,
    };
    let mut meant = vec![0.0f32; cands.len()];
    // `before[k]`: the probability that exactly k of the candidates already passed are of the kind.
    let mut before = vec![0.0f32; rank + 1];
    before[0] = 1.0;
    for &i in &order {
        let p = cands[i].confidence;
        meant[i] = p * before[rank];
        for k in (0..=rank).rev() {
            before[k] = before[k] * (1.0 - p) + if k > 0 { before[k - 1] * p } else { 0.0 };
        }
    }
    let mut cands: Vec<(f32, Candidate)> = meant.into_iter().zip(cands).collect();
    cands.sort_by(|a, b| b.0.total_cmp(&a.0).then(b.1.rank.total_cmp(&a.1.rank)));
    cands.into_iter().map(|(q, c)| Candidate { confidence: q, ..c }).collect()
}

/// The composed route of a bundle.
pub struct Composer {
    /// Nouns to classes.
    lexicon: Lexicon,
    /// The calibration.
    rule: ComposedConfidence,
    /// Which frames are renders, for the ZSG network (none: every frame is the route's).
    gate: Option<Gate>,
    /// The bundle's prototype bank (bundles with a trunk): its mean token and taught examples.
    bank: Option<Bank>,
    /// How many of a frame's boxes the ImageNet classifier names (0: the bundle has none).
    classified_boxes: usize,
}

/// The detector's peaks of any class, strongest first: boxes around things, whatever it calls them.
fn object_peaks(maps: &DetectorMaps) -> Vec<crate::model::detector::Peak> {
    let all: Vec<usize> = (0..maps.classes).collect();
    maps.peaks(&all, MIN_OBJECT_PEAK, MAX_OBJECT_PEAKS)
}

/// Sets a candidate's ImageNet features from its box's class probabilities and detector score;
/// returns the noun's probability (the sum over its classes).
fn imagenet_features(features: &mut [f32], r: &ImageNetResolved, probs: &[f32], objectness: f32) -> f32 {
    let prob: f32 = r.classes.iter().map(|&c| probs[c]).sum();
    let rival = probs.iter().enumerate().filter(|(c, _)| !r.classes.contains(c)).map(|(_, &p)| p).fold(0.0, f32::max);
    for (name, v) in [("imagenet", 1.0), ("imagenet_prob", prob), ("imagenet_margin", prob - rival), ("imagenet_objectness", objectness), ("imagenet_level", r.level as f32)] {
        features[FEATURES.iter().position(|n| *n == name).expect("a feature of FEATURES")] = v;
    }
    prob
}

/// Whether `a` stands to `b` as `rel` says (boxes in pixels, y down).
fn holds(rel: Relation, a: [f32; 4], b: [f32; 4]) -> bool {
    let (ax, ay) = ((a[0] + a[2]) / 2.0, (a[1] + a[3]) / 2.0);
    let (bx, by) = ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0);
    let size = ((b[2] - b[0]).max(b[3] - b[1]) + (a[2] - a[0]).max(a[3] - a[1])) / 2.0;
    match rel {
        Relation::LeftOf => ax < bx,
        Relation::RightOf => ax > bx,
        Relation::Above => ay < by,
        Relation::Below => ay > by,
        Relation::NextTo => ((ax - bx).powi(2) + (ay - by).powi(2)).sqrt() < 2.5 * size,
        // Nearer the camera sits lower in a tabletop view.
        Relation::InFrontOf => a[3] > b[3],
        Relation::Behind => a[3] < b[3],
    }
}

impl Composer {
    /// The route a bundle's manifest describes, with its lexicon read from `dir`.
    pub fn load(dir: &Path, spec: &crate::model::manifest::ComposedSpec, classes: usize, words: &WordVectors) -> Result<Self, PartError> {
        let gate = spec.gate.as_ref().map(|g| Gate::load(&dir.join(g))).transpose()?;
        let bank = match (&spec.trunk, &spec.bank) {
            (Some(_), Some(b)) => Some(Bank::load(&dir.join(b))?),
            (Some(_), None) => {
                return Err(PartError::Format { path: dir.join("manifest.json").display().to_string(), problem: "`composed.trunk` needs `composed.bank` (the trunk's mean token)".into() })
            }
            (None, _) => None,
        };
        let lexicon = Lexicon::load(&dir.join(&spec.lexicon), classes, words)?;
        let classified_boxes = spec.classifier.as_ref().map_or(0, |c| c.boxes);
        if classified_boxes > 0 && lexicon.imagenet_classes.is_empty() {
            return Err(PartError::Format { path: dir.join(&spec.lexicon).display().to_string(), problem: "`composed.classifier` needs the lexicon's `imagenet` part (its nouns' classes)".into() });
        }
        Ok(Self { lexicon, rule: spec.confidence.clone(), gate, bank, classified_boxes })
    }

    /// Whether the gate sends the frame with these detector maps to the ZSG network.
    pub fn is_render(&self, maps: &DetectorMaps) -> bool {
        self.gate.as_ref().zip(self.render_probability(maps)).is_some_and(|(g, p)| p >= g.min_render)
    }

    /// The gate's probability that the frame with these detector maps is a render (None: no gate).
    pub fn render_probability(&self, maps: &DetectorMaps) -> Option<f32> {
        self.gate.as_ref().and_then(|g| g.render_probability(&maps.pooled))
    }

    /// The confidence a candidate needs to be "found" unless a request says otherwise.
    pub fn min_confidence(&self) -> f32 {
        self.rule.min_confidence
    }

    /// Whether the route needs the detector for every frame (to gate it), not only for phrases it can map.
    pub fn gates(&self) -> bool {
        self.gate.is_some()
    }

    /// The lexicon's reading of a phrase's noun, if this route can answer it.
    pub fn resolve(&self, phrase: &Phrase, words: &WordVectors) -> Option<Resolved> {
        self.lexicon.resolve(&phrase.noun, &phrase.said, words, self.rule.min_similarity)
    }

    /// The logit of a candidate's confidence.
    fn logit(&self, f: &[f32]) -> f32 {
        Self::weighed(&self.rule.weights, self.rule.bias, f)
    }

    /// The bias plus each feature by its weight (a missing weight is 0).
    fn weighed(weights: &BTreeMap<String, f32>, bias: f32, f: &[f32]) -> f32 {
        bias + FEATURES.iter().zip(f).map(|(n, v)| weights.get(*n).copied().unwrap_or(0.0) * v).sum::<f32>()
    }

    /// What a phrase's noun is searched as on this scene: the detector's classes where the
    /// lexicon names or classes it, else the noun's taught examples (where the frame's tokens
    /// are at hand), else the lexicon's looser readings (a group, a sibling, the nearest name).
    fn source<'a>(&self, phrase: &Phrase, scene: &Scene<'a>, words: &WordVectors) -> Option<Source<'a>> {
        let lexical = self.resolve(phrase, words);
        if lexical.as_ref().is_some_and(|r| matches!(r.kind, Kind::Name | Kind::KindOf)) {
            return lexical.map(Source::Classes);
        }
        if let (Some(bank), Some(tokens)) = (self.bank.as_ref(), scene.tokens) {
            if let Some(noun) = self.taught_noun(phrase, scene.taught) {
                let frame = bank.frame(tokens);
                let mut map = bank.map(&frame, &noun);
                if let Some(t) = scene.taught {
                    map.join(&t.map(&frame, &noun));
                }
                return Some(Source::Taught(noun, map, Box::new(TaughtFrame { patches: frame, taught: scene.taught })));
            }
        }
        if let (Some(classified), Some(r)) = (scene.classified, self.imagenet(phrase)) {
            // The nearest class name by word vectors is a guess the classifier's own names of the
            // noun overrule; a group or sibling reading still says what the detector can see.
            let lexical = lexical.filter(|l| l.kind != Kind::Nearest);
            return Some(Source::ImageNet(r, classified, lexical));
        }
        lexical.map(Source::Classes)
    }

    /// Whether a detector class is the phrase's noun or a kind of it (the lexicon's firm readings).
    fn names_a_class(&self, phrase: &Phrase, words: &WordVectors) -> bool {
        self.resolve(phrase, words).is_some_and(|r| matches!(r.kind, Kind::Name | Kind::KindOf))
    }

    /// The noun's ImageNet classes, where the bundle has a classifier.
    fn imagenet(&self, phrase: &Phrase) -> Option<ImageNetResolved> {
        (self.classified_boxes > 0).then(|| self.lexicon.resolve_imagenet(&phrase.noun, &phrase.said)).flatten()
    }

    /// Whether answering the phrase needs the frame's boxes named by the classifier: its noun
    /// (or its landmark's) has ImageNet classes, no detector class names it and it was not taught.
    pub fn wants_classes(&self, phrase: &Phrase, words: &WordVectors, taught: Option<&Bank>) -> bool {
        let wants = |p: &Phrase| !self.names_a_class(p, words) && self.taught_noun(p, taught).is_none() && self.imagenet(p).is_some();
        wants(phrase) || phrase.landmark.as_ref().is_some_and(|(_, l)| wants(l))
    }

    /// The boxes of a frame the classifier names: the detector's strongest peaks, whatever their
    /// class (a box around a thing the detector cannot name still scores as some thing), each in
    /// frame pixels with that score.
    pub fn classifier_boxes(&self, maps: &DetectorMaps, width: u32, height: u32) -> Vec<([f32; 4], f32)> {
        let (w, h) = (width as f32, height as f32);
        let mut out: Vec<([f32; 4], f32)> = Vec::new();
        for p in object_peaks(maps) {
            if out.len() == self.classified_boxes {
                break;
            }
            let b = maps.box_at(p.row, p.col);
            let xyxy = [b[0] * w, b[1] * h, b[2] * w, b[3] * h];
            if xyxy[2] - xyxy[0] >= 2.0 && xyxy[3] - xyxy[1] >= 2.0 && !out.iter().any(|(o, _)| iou(*o, xyxy) > SAME_OBJECT_IOU) {
                out.push((xyxy, p.score));
            }
        }
        out
    }

    /// The noun (or its longest ending) that the bundle's bank or the server's taught examples know.
    fn taught_noun(&self, phrase: &Phrase, taught: Option<&Bank>) -> Option<String> {
        self.bank.as_ref()?;
        self.bank.as_ref().and_then(|b| b.knows(&phrase.noun)).or_else(|| taught.and_then(|t| t.knows(&phrase.noun)))
    }

    /// Whether answering the phrase needs the trunk's tokens of the frame: its noun is taught
    /// and the detector has no class that names it.
    pub fn wants_tokens(&self, phrase: &Phrase, words: &WordVectors, taught: Option<&Bank>) -> bool {
        let wants = |p: &Phrase| !self.names_a_class(p, words) && self.taught_noun(p, taught).is_some();
        wants(phrase) || phrase.landmark.as_ref().is_some_and(|(_, l)| wants(l))
    }

    /// The bundle's prototype bank (bundles with a trunk).
    pub fn bank(&self) -> Option<&Bank> {
        self.bank.as_ref()
    }

    /// The candidates for the noun, each with its features and confidence, best first.
    fn candidates(&self, phrase: &Phrase, source: &Source, scene: &Scene, landmark: Option<(Relation, [f32; 4])>) -> Vec<Candidate> {
        let maps = scene.maps;
        let (w, h) = (scene.width as f32, scene.height as f32);
        let none = crate::model::detector::Peak { row: 0, col: 0, score: 0.0, class: usize::MAX };
        let boxes: Vec<(crate::model::detector::Peak, [f32; 4], Option<usize>)> = match source {
            Source::Classes(r) => maps.peaks(&r.classes, MIN_PEAK, MAX_CANDIDATES).into_iter().map(|p| (p, maps.box_at(p.row, p.col), None)).collect(),
            Source::ImageNet(_, classified, lexical) => {
                let peaks = lexical.iter().flat_map(|r| maps.peaks(&r.classes, MIN_PEAK, MAX_CANDIDATES)).map(|p| (p, maps.box_at(p.row, p.col), None));
                let named = classified.boxes.iter().zip(&classified.objectness).enumerate();
                peaks.chain(named.map(|(k, (b, &score))| (crate::model::detector::Peak { score, ..none }, [b[0] / w, b[1] / h, b[2] / w, b[3] / h], Some(k)))).collect()
            }
            Source::Taught(_, map, _) => {
                let peaks = object_peaks(maps).into_iter().map(|p| (p, maps.box_at(p.row, p.col), None));
                peaks.chain(map.regions().into_iter().map(|b| (none, b, None))).collect()
            }
        };
        let mut out: Vec<Candidate> = Vec::new();
        for (p, b, classified) in boxes {
            let xyxy = [b[0] * w, b[1] * h, b[2] * w, b[3] * h];
            if xyxy[2] - xyxy[0] < 1.0 || xyxy[3] - xyxy[1] < 1.0 {
                continue;
            }
            if let Some(same) = out.iter_mut().find(|c| iou(c.xyxy, xyxy) > SAME_OBJECT_IOU) {
                // The classifier's names of a box on a detector class's candidate join its features.
                if let (Source::ImageNet(r, named, _), Some(k), None) = (source, classified, same.classified) {
                    imagenet_features(&mut same.features, r, &named.probs[k], p.score);
                    same.classified = Some(k);
                    let logit = self.logit(&same.features);
                    same.rank = logit;
                    same.confidence = 1.0 / (1.0 + (-logit).exp());
                }
                continue;
            }
            let colour = match phrase.colours.as_slice() {
                [] => 0.0,
                cs => cs.iter().map(|&c| colour::share(scene.rgb, scene.width, scene.height, xyxy, c)).sum::<f32>() / cs.len() as f32,
            };
            let relation = landmark.map_or(0.0, |(rel, lb)| (iou(xyxy, lb) < 0.7 && holds(rel, xyxy, lb)) as u8 as f32);
            let mut features = vec![0.0; FEATURES.len()];
            let mut set = |name: &str, v: f32| features[FEATURES.iter().position(|n| *n == name).expect("a feature of FEATURES")] = v;
            set("colour", colour);
            set("colour_asked", (!phrase.colours.is_empty()) as u8 as f32);
            set("relation", relation);
            set("relation_asked", landmark.is_some() as u8 as f32);
            let strength = match (source, classified) {
                (Source::Classes(r), _) | (Source::ImageNet(_, _, Some(r)), None) => {
                    let rival = maps.best_among(p.row, p.col, |c| !r.classes.contains(&c)).map_or(0.0, |(_, s)| s);
                    set("score", p.score);
                    set("margin", p.score - rival);
                    let kind = match r.kind {
                        Kind::Name => "kind_name",
                        Kind::KindOf => "kind_kind_of",
                        Kind::Group => "kind_group",
                        Kind::Sibling => "kind_sibling",
                        Kind::Nearest => "kind_nearest",
                    };
                    set(kind, 1.0);
                    set("similarity", r.classes.iter().position(|&c| c == p.class).map_or(0.0, |i| r.similarity[i]));
                    p.score
                }
                (Source::Taught(noun, map, frame), _) => {
                    let fit = map.fit(b);
                    let bank = self.bank.as_ref().expect("a taught source comes from a bundle with a bank");
                    let (mut own, mut other) = bank.names(&frame.patches, b, noun);
                    if let Some(t) = frame.taught {
                        let (o, x) = t.names(&frame.patches, b, noun);
                        own = own.max(o);
                        other = match (other, x) {
                            (Some(a), Some(b)) => Some(a.max(b)),
                            (a, b) => a.or(b),
                        };
                    }
                    set("taught_objectness", p.score);
                    set("taught_name", own);
                    // Without a rival name there is no margin to speak of.
                    set("taught_name_margin", other.map_or(0.0, |o| own - o));
                    set("taught", 1.0);
                    set("taught_fit", fit.fit);
                    set("taught_mean", fit.mean);
                    set("taught_margin", fit.margin);
                    // Place words choose among every candidate that passes.
                    1.0
                }
                (Source::ImageNet(r, named, _), Some(k)) => imagenet_features(&mut features, r, &named.probs[k], p.score),
                (Source::ImageNet(_, _, None), None) => unreachable!("without a lexical reading every ImageNet candidate is a classified box"),
            };
            let logit = self.logit(&features);
            let rank = match source {
                Source::Taught(..) if !self.rule.taught_rank.is_empty() => Self::weighed(&self.rule.taught_rank, self.rule.bias, &features),
                _ => logit,
            };
            out.push(Candidate { xyxy, score: p.score, strength, features, classified, confidence: 1.0 / (1.0 + (-logit).exp()), rank });
        }
        out.sort_by(|a, b| b.rank.total_cmp(&a.rank));
        out
    }

    /// Answers `phrase` on the scene, or None when its noun maps to no class and was not
    /// taught. `top_k` boxes at most; `min_confidence` overrides the bundle's threshold.
    pub fn answer(&self, phrase: &Phrase, scene: &Scene, words: &WordVectors, top_k: usize, min_confidence: Option<f32>) -> Option<ComposedAnswer> {
        let source = self.source(phrase, scene, words)?;
        let t = min_confidence.unwrap_or(self.rule.min_confidence);
        // The landmark: its own best candidate, found or not.
        let landmark = phrase.landmark.as_ref().and_then(|(rel, lp)| {
            let ls = self.source(lp, scene, words)?;
            self.candidates(lp, &ls, scene, None).first().map(|c| (*rel, c.xyxy))
        });
        let cands = self.candidates(phrase, &source, scene, landmark);
        if cands.is_empty() {
            return Some(self.empty(&source));
        }
        let cands = if phrase.plural { cands } else { select(phrase, scene, cands, landmark.is_some()) };
        let best = &cands[0];
        let candidates = cands.iter().map(|c| CandidateFeatures { xyxy: c.xyxy, values: c.features.clone(), confidence: c.confidence }).collect();
        let best_confidence = best.confidence;
        let found = best_confidence >= t;
        let to_box = |c: &Candidate| ScoredBox { xyxy: c.xyxy, score: c.score, confidence: Some(c.confidence), objects: Vec::new() };
        let mut boxes: Vec<ScoredBox> = if phrase.plural && found {
            let objects: Vec<ScoredBox> = cands.iter().filter(|c| c.confidence >= t).map(to_box).collect();
            let u = objects.iter().fold([f32::MAX, f32::MAX, f32::MIN, f32::MIN], |u, o| [u[0].min(o.xyxy[0]), u[1].min(o.xyxy[1]), u[2].max(o.xyxy[2]), u[3].max(o.xyxy[3])]);
            vec![ScoredBox { xyxy: u, score: best.score, confidence: Some(best_confidence), objects }]
        } else {
            cands.iter().take(top_k.max(1)).filter(|c| c.confidence >= t).map(to_box).collect()
        };
        boxes.truncate(top_k.max(1));
        let best_box = Some(boxes.first().map_or(best.xyxy, |b| b.xyxy));
        let mut a = self.empty(&source);
        match (&source, best.classified) {
            (Source::ImageNet(r, classified, _), Some(k)) => a.classes = self.named_classes(r, &classified.probs[k]),
            // The best is a detector class's candidate the classifier did not name: that reading answered.
            (Source::ImageNet(_, _, Some(r)), None) => a = self.empty(&Source::Classes(r.clone())),
            _ => {}
        }
        a.boxes = boxes;
        a.found = found;
        a.best_confidence = best_confidence;
        a.best_box = best_box;
        a.candidates = candidates;
        Some(a)
    }

    /// The noun's classes a box is most likely of, most likely first.
    fn named_classes(&self, r: &ImageNetResolved, probs: &[f32]) -> Vec<String> {
        let mut classes = r.classes.clone();
        classes.sort_by(|&a, &b| probs[b].total_cmp(&probs[a]));
        classes.iter().take(NAMED_CLASSES).map(|&c| self.lexicon.imagenet_classes[c].clone()).collect()
    }

    /// The answer with nothing found, naming what was searched.
    fn empty(&self, source: &Source) -> ComposedAnswer {
        let (route, noun, classes) = match source {
            Source::Classes(r) => {
                (if r.kind == Kind::Nearest { Route::NearestNoun } else { Route::DetectorClass }, r.noun.clone(), r.classes.iter().map(|&c| self.lexicon.classes[c].clone()).collect())
            }
            Source::Taught(noun, _, _) => (Route::Prototype, noun.clone(), Vec::new()),
            Source::ImageNet(r, _, _) => (Route::ImageNetClass, r.noun.clone(), r.classes.iter().take(NAMED_CLASSES).map(|&c| self.lexicon.imagenet_classes[c].clone()).collect()),
        };
        ComposedAnswer { boxes: Vec::new(), found: false, best_confidence: 0.0, best_box: None, route, noun, classes, candidates: Vec::new() }
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::preprocess::phrase::parse;

    /// Three classes (person, cup, dog) on an 8×8 grid of a 32-pixel square input.
    struct Fixture {
        composer: Composer,
        words: WordVectors,
        _dir: tempfile::TempDir,
    }

    fn fixture() -> Fixture {
        fixture_with(None)
    }

    /// With an ImageNet part (ladybug, coffee mug, daisy) naming `boxes` boxes a frame.
    fn fixture_with(classified_boxes: Option<usize>) -> Fixture {
        let dir = tempfile::tempdir().unwrap();
        let lexicon = r#"{"format":"zsg-lexicon","format_version":1,"classes":["person","cup","dog"],"kinds":["name","kind_of","group","sibling"],
            "nouns":{"person":[[0,0,0]],"man":[[0,1,2]],"cup":[[1,0,0]],"dog":[[2,0,0]],"animal":[[2,2,3]],"mug":[[1,3,2]]},
            "imagenet":{"classes":["ladybug","coffee mug","daisy"],"nouns":{"beetle":[0,[0]],"mug":[0,[1]],"dahlia":[1,[2]],"dog":[0,[]],"puppy":[0,[0]]}}}"#;
        std::fs::write(dir.path().join("lexicon.json"), lexicon).unwrap();
        let words =
            WordVectors::from_words(&[("person", vec![1.0, 0.0, 0.0]), ("cup", vec![0.0, 1.0, 0.0]), ("dog", vec![0.0, 0.0, 1.0]), ("puppy", vec![0.1, 0.0, 0.9]), ("tractor", vec![0.5, 0.5, -0.7])]);
        let weights: BTreeMap<String, f32> = [
            ("score", 20.0),
            ("margin", 15.0),
            ("colour", 4.0),
            ("colour_asked", -2.0),
            ("kind_nearest", -1.0),
            ("kind_sibling", -2.0),
            ("relation", 2.0),
            ("relation_asked", -1.0),
            ("imagenet_prob", 6.0),
            ("imagenet_objectness", 2.0),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        let spec = crate::model::manifest::ComposedSpec {
            detector: "detector.onnx".into(),
            detector_size: 32,
            lexicon: "lexicon.json".into(),
            gate: None,
            trunk: None,
            bank: None,
            classifier: classified_boxes.map(|boxes| crate::model::manifest::ClassifierSpec { file: "classifier.onnx".into(), sha256: String::new(), size: 8, boxes, build: String::new() }),
            confidence: ComposedConfidence { weights, bias: -3.0, min_confidence: 0.5, min_similarity: 0.6, taught_rank: BTreeMap::new() },
        };
        let composer = Composer::load(dir.path(), &spec, 3, &words).unwrap();
        Fixture { composer, words, _dir: dir }
    }

    /// Peaks (class, row, col, score), each with a box reaching one cell out on every side.
    fn maps(peaks: &[(usize, usize, usize, f32)]) -> DetectorMaps {
        let (classes, rows, cols) = (3, 8, 8);
        let mut heat = vec![0.01; classes * rows * cols];
        let mut sides = vec![0.0; 4 * rows * cols];
        for &(c, r, k, s) in peaks {
            heat[(c * rows + r) * cols + k] = s;
            for side in 0..4 {
                // 6 px (1.5 cells) from the cell's centre: in units of 16 px.
                sides[side * rows * cols + r * cols + k] = 6.0 / 16.0;
            }
        }
        DetectorMaps { heat, sides, classes, rows, cols, pooled: Vec::new() }
    }

    fn ask(f: &Fixture, maps: &DetectorMaps, rgb: &[u8], text: &str) -> Option<ComposedAnswer> {
        ask_named(f, maps, rgb, text, None)
    }

    fn ask_named(f: &Fixture, maps: &DetectorMaps, rgb: &[u8], text: &str, classified: Option<&ClassifiedBoxes>) -> Option<ComposedAnswer> {
        let scene = Scene { maps, rgb, width: 32, height: 32, tokens: None, taught: None, classified };
        f.composer.answer(&parse(text), &scene, &f.words, 3, None)
    }

    /// The classifier's names of the frame's boxes: each box with its objectness and its
    /// probabilities of ladybug, coffee mug and daisy.
    fn classified(boxes: &[([f32; 4], f32, [f32; 3])]) -> ClassifiedBoxes {
        ClassifiedBoxes { boxes: boxes.iter().map(|b| b.0).collect(), objectness: boxes.iter().map(|b| b.1).collect(), probs: boxes.iter().map(|b| b.2.to_vec()).collect() }
    }

    fn centre(b: &ScoredBox) -> (f32, f32) {
        ((b.xyxy[0] + b.xyxy[2]) / 2.0, (b.xyxy[1] + b.xyxy[3]) / 2.0)
    }

    const GREY: [u8; 3 * 32 * 32] = [128; 3 * 32 * 32];

    /// A frame red on its left half and blue on its right.
    fn red_left_blue_right() -> [u8; 3 * 32 * 32] {
        let mut rgb = GREY;
        for y in 0..32 {
            for x in 0..32 {
                rgb[3 * (y * 32 + x)..][..3].copy_from_slice(if x < 16 { &[210, 30, 30] } else { &[30, 50, 210] });
            }
        }
        rgb
    }

    #[test]
    fn a_noun_the_lexicon_names_is_found_at_the_peak_of_its_class() {
        let f = fixture();
        let m = maps(&[(2, 1, 1, 0.9), (0, 6, 6, 0.8)]);
        let a = ask(&f, &m, &GREY, "the dog").unwrap();
        assert!(a.found && a.route == Route::DetectorClass && a.classes == ["dog"]);
        // Cell (1, 1) has its centre at (6, 6) px.
        assert_eq!(centre(&a.boxes[0]), (6.0, 6.0));
        let a = ask(&f, &m, &GREY, "the tall man").unwrap();
        assert!(a.found && a.noun == "man" && centre(&a.boxes[0]) == (26.0, 26.0));
        // The route does not answer a noun it cannot map.
        assert!(ask(&f, &m, &GREY, "the zebra").is_none());
    }

    #[test]
    fn an_absent_kind_or_one_a_rival_class_outscores_is_not_found() {
        let f = fixture();
        let a = ask(&f, &maps(&[(2, 1, 1, 0.9)]), &GREY, "the cup").unwrap();
        assert!(!a.found && a.boxes.is_empty() && a.best_confidence < 0.5);
        // A cup score of 0.3 where the dog scores 0.6: the margin says it is a dog.
        let mut m = maps(&[(2, 3, 3, 0.6)]);
        m.heat[(8 + 3) * 8 + 3] = 0.3;
        assert!(!ask(&f, &m, &GREY, "the cup").unwrap().found);
        assert!(ask(&f, &m, &GREY, "the dog").unwrap().found);
    }

    #[test]
    fn a_place_word_chooses_among_the_objects_of_the_kind() {
        let f = fixture();
        let m = maps(&[(0, 4, 1, 0.7), (0, 4, 6, 0.6)]);
        assert_eq!(centre(&ask(&f, &m, &GREY, "the man on the right").unwrap().boxes[0]).0, 26.0);
        assert_eq!(centre(&ask(&f, &m, &GREY, "the leftmost person").unwrap().boxes[0]).0, 6.0);
        // Without a place word, the stronger.
        assert_eq!(centre(&ask(&f, &m, &GREY, "the person").unwrap().boxes[0]).0, 6.0);
    }

    #[test]
    fn a_plural_phrase_is_answered_with_every_object_of_the_kind() {
        let f = fixture();
        let a = ask(&f, &maps(&[(2, 1, 1, 0.8), (2, 6, 6, 0.7), (0, 1, 6, 0.9)]), &GREY, "the dogs").unwrap();
        assert!(a.found && a.boxes[0].objects.len() == 2);
        assert_eq!(a.boxes[0].xyxy, [0.0, 0.0, 32.0, 32.0]);
    }

    #[test]
    fn a_colour_word_is_measured_on_each_candidates_own_pixels() {
        let f = fixture();
        // Two cups: the left one's pixels red, the right one's blue.
        let rgb = red_left_blue_right();
        let m = maps(&[(1, 4, 1, 0.6), (1, 4, 6, 0.5)]);
        assert_eq!(centre(&ask(&f, &m, &rgb, "the blue cup").unwrap().boxes[0]).0, 26.0);
        assert_eq!(centre(&ask(&f, &m, &rgb, "the red cup").unwrap().boxes[0]).0, 6.0);
    }

    #[test]
    fn a_colour_word_rules_out_the_candidates_far_less_of_that_colour_than_another() {
        let f = fixture();
        // The blue cup (right) is the detector's surer; the red cup (left) is the one asked for.
        let rgb = red_left_blue_right();
        let m = maps(&[(1, 4, 1, 0.3), (1, 4, 6, 0.9)]);
        let scene = Scene { maps: &m, rgb: &rgb, width: 32, height: 32, tokens: None, taught: None, classified: None };
        let a = f.composer.answer(&parse("the red cup"), &scene, &f.words, 3, Some(0.0)).unwrap();
        assert_eq!(centre(&a.boxes[0]).0, 6.0);
        assert!(a.boxes.iter().all(|b| centre(b).0 == 6.0 || b.confidence == Some(0.0)), "the blue cup is no answer: {:?}", a.boxes);
        // Above the red cup's confidence nothing is found: the blue one is not the fallback.
        let strict = a.best_confidence + (1.0 - a.best_confidence) / 2.0;
        let a = f.composer.answer(&parse("the red cup"), &scene, &f.words, 3, Some(strict)).unwrap();
        assert!(!a.found && a.boxes.is_empty(), "{:?}", a.boxes);
        assert_eq!(a.best_box.map(|b| (b[0] + b[2]) / 2.0), Some(6.0));
        // On a grey frame no cup shows the colour, and the word rules none out.
        let a = ask(&f, &m, &GREY, "the red cup").unwrap();
        assert_eq!(centre(&a.boxes[0]).0, 26.0);
    }

    #[test]
    fn a_landmark_places_the_object() {
        let f = fixture();
        let m = maps(&[(1, 4, 1, 0.6), (1, 4, 6, 0.6), (2, 4, 4, 0.9)]);
        assert_eq!(centre(&ask(&f, &m, &GREY, "the cup left of the dog").unwrap().boxes[0]).0, 6.0);
        assert_eq!(centre(&ask(&f, &m, &GREY, "the cup to the right of the dog").unwrap().boxes[0]).0, 26.0);
    }

    #[test]
    fn a_place_word_selects_before_the_threshold_and_never_falls_back_to_an_object_it_rules_out() {
        let f = fixture();
        // The leftmost person is the less sure of two.
        let m = maps(&[(0, 4, 1, 0.35), (0, 4, 6, 0.8)]);
        let scene = Scene { maps: &m, rgb: &GREY, width: 32, height: 32, tokens: None, taught: None, classified: None };
        let a = f.composer.answer(&parse("the leftmost person"), &scene, &f.words, 3, None).unwrap();
        assert!(a.found && centre(&a.boxes[0]).0 == 6.0);
        // Where the threshold is above the leftmost's confidence, nothing is found: not the right one.
        let strict = a.best_confidence + (1.0 - a.best_confidence) / 2.0;
        let a = f.composer.answer(&parse("the leftmost person"), &scene, &f.words, 3, Some(strict)).unwrap();
        assert!(!a.found && a.boxes.is_empty(), "{:?}", a.boxes);
        assert_eq!(a.best_box.map(|b| (b[0] + b[2]) / 2.0), Some(6.0), "the best guess is still the leftmost");
    }

    #[test]
    fn a_landmark_rules_out_the_objects_on_its_other_side() {
        let f = fixture();
        // The only cup is right of the dog.
        let m = maps(&[(1, 4, 6, 0.8), (2, 4, 3, 0.9)]);
        let a = ask(&f, &m, &GREY, "the cup left of the dog").unwrap();
        assert!(!a.found && a.best_confidence < 1e-6, "{}", a.best_confidence);
        assert!(ask(&f, &m, &GREY, "the cup right of the dog").unwrap().found);
    }

    #[test]
    fn the_candidates_of_a_phrase_that_means_one_object_are_exclusive() {
        let f = fixture();
        let confidences = |a: &ComposedAnswer| -> Vec<f32> { a.candidates.iter().map(|c| c.confidence).collect() };
        // Three people, each sure: one of them at most is "the person", "the leftmost person", "the second person from the left".
        let m = maps(&[(0, 4, 1, 0.8), (0, 4, 4, 0.8), (0, 4, 7, 0.8)]);
        for text in ["the person", "the leftmost person", "the second person from the left"] {
            let a = ask(&f, &m, &GREY, text).unwrap();
            let sum: f32 = a.boxes.iter().map(|b| b.confidence.unwrap()).sum();
            assert!(sum <= 1.0 + 1e-5, "{text}: boxes' confidences sum to {sum}");
            assert!(confidences(&a).iter().sum::<f32>() <= 1.0 + 1e-5, "{text}: {:?}", confidences(&a));
        }
        let second = ask(&f, &m, &GREY, "the second person from the left").unwrap();
        assert_eq!(centre(&second.boxes[0]).0, 18.0);
        // A plural phrase means them all.
        assert_eq!(ask(&f, &m, &GREY, "the people").unwrap().boxes[0].objects.len(), 3);
    }

    #[test]
    fn a_noun_the_lexicon_lacks_is_read_as_its_nearest_class_name_if_near_enough() {
        let f = fixture();
        let m = maps(&[(2, 1, 1, 0.9)]);
        let a = ask(&f, &m, &GREY, "the puppy").unwrap();
        assert_eq!((a.route, a.classes.first().map(String::as_str)), (Route::NearestNoun, Some("dog")));
        assert!(a.candidates[0].values[FEATURES.iter().position(|n| *n == "kind_nearest").unwrap()] == 1.0);
        // "tractor" is no nearer any class name than 0.6.
        assert!(ask(&f, &m, &GREY, "the tractor").is_none());
    }

    #[test]
    fn a_noun_only_imagenet_names_is_found_on_the_box_the_classifier_calls_it() {
        let f = fixture_with(Some(2));
        let m = maps(&[(0, 1, 1, 0.4), (2, 6, 6, 0.5)]);
        let p = parse("the beetle");
        assert!(f.composer.wants_classes(&p, &f.words, None));
        // A detector class names "dog": the classifier is not needed for it.
        assert!(!f.composer.wants_classes(&parse("the dog"), &f.words, None));
        let boxes = f.composer.classifier_boxes(&m, 32, 32);
        assert_eq!(boxes.len(), 2, "the two strongest peaks, whatever their class");
        let named = classified(&[([20.0, 20.0, 32.0, 32.0], 0.5, [0.05, 0.9, 0.05]), ([0.0, 0.0, 12.0, 12.0], 0.4, [0.95, 0.0, 0.05])]);
        let a = ask_named(&f, &m, &GREY, "the beetle", Some(&named)).unwrap();
        assert!(a.found && a.route == Route::ImageNetClass && a.classes == ["ladybug"]);
        assert_eq!(centre(&a.boxes[0]), (6.0, 6.0));
        // Where no box looks like one, nothing is found.
        let other = classified(&[([20.0, 20.0, 32.0, 32.0], 0.5, [0.02, 0.9, 0.08]), ([0.0, 0.0, 12.0, 12.0], 0.4, [0.01, 0.01, 0.98])]);
        let a = ask_named(&f, &m, &GREY, "the beetle", Some(&other)).unwrap();
        assert!(!a.found && a.route == Route::ImageNetClass && a.best_confidence < 0.5);
    }

    #[test]
    fn a_looser_detector_reading_competes_with_the_classifiers_and_a_box_both_name_has_both_features() {
        let f = fixture_with(Some(2));
        // "mug" is only a sibling of the detector's cup; the classifier names a coffee mug.
        let m = maps(&[(1, 1, 1, 0.6), (2, 6, 6, 0.5)]);
        let named = classified(&[([0.0, 0.0, 12.0, 12.0], 0.6, [0.0, 0.9, 0.1]), ([20.0, 20.0, 32.0, 32.0], 0.5, [0.1, 0.1, 0.8])]);
        let a = ask_named(&f, &m, &GREY, "the mug", Some(&named)).unwrap();
        assert!(a.found && a.route == Route::ImageNetClass && a.classes == ["coffee mug"]);
        let at = |n: &str| FEATURES.iter().position(|x| *x == n).unwrap();
        let best = &a.candidates[0];
        assert_eq!(best.values[at("kind_sibling")], 1.0, "the detector's cup peak");
        assert!((best.values[at("imagenet_prob")] - 0.9).abs() < 1e-6, "named by the classifier too");
        assert_eq!(a.candidates.len(), 2, "the box only the classifier named is a candidate of its own");
    }

    #[test]
    fn a_noun_the_classifier_names_is_not_also_read_as_its_nearest_detector_class() {
        // "puppy" is nearest the detector's dog by word vectors; the (fixture's) classifier names it.
        let f = fixture_with(Some(1));
        let m = maps(&[(2, 1, 1, 0.9)]);
        let named = classified(&[([20.0, 20.0, 32.0, 32.0], 0.5, [0.9, 0.05, 0.05])]);
        let a = ask_named(&f, &m, &GREY, "the puppy", Some(&named)).unwrap();
        assert_eq!(a.route, Route::ImageNetClass);
        assert_eq!(a.candidates.len(), 1, "the dog peak is no candidate: {:?}", a.candidates.iter().map(|c| c.xyxy).collect::<Vec<_>>());
        assert_eq!(a.candidates[0].values[FEATURES.iter().position(|n| *n == "kind_nearest").unwrap()], 0.0);
    }

    #[test]
    fn a_noun_that_climbed_to_reach_its_classes_carries_the_climb() {
        let f = fixture_with(Some(1));
        let m = maps(&[(0, 1, 1, 0.4)]);
        let named = classified(&[([0.0, 0.0, 12.0, 12.0], 0.4, [0.0, 0.0, 1.0])]);
        let a = ask_named(&f, &m, &GREY, "the dahlia", Some(&named)).unwrap();
        assert_eq!(a.candidates[0].values[FEATURES.iter().position(|x| *x == "imagenet_level").unwrap()], 1.0);
        // Without the classifier's names of the frame the route is not this one.
        assert!(ask_named(&f, &m, &GREY, "the dahlia", None).is_none());
    }

    #[test]
    fn the_demo_page_describes_every_route_an_answer_can_name() {
        let page = include_str!("../../static/app.js");
        let table = &page[page.find("const ROUTES = {").expect("the page's route table")..];
        let table = &table[..table.find("};").unwrap()];
        for r in Route::ALL {
            assert!(table.contains(&format!("\n  {}: \"", r.name())), "static/app.js's ROUTES lacks {}", r.name());
        }
    }
}
