//! Which part of a bundle answers a phrase, and its answer: on a frame the gate calls a render,
//! or for a bundle without the composed route, the ZSG network; on a photograph, the composed
//! route when the phrase's noun maps to detector classes, else nothing can be found for it. A
//! phrase whose noun the bundle cannot read at all is never found, whichever part would take it.

use crate::compose::{Bank, CandidateFeatures, Composer, Route, Scene};
use crate::frame::RgbFrame;
use crate::model::classifier::ClassifiedBoxes;
use crate::model::detector::DetectorMaps;
use crate::model::session::RawOutput;
use crate::model::{Answer, ScoredBox};
use crate::preprocess::phrase::Phrase;
use crate::preprocess::PreparedQuery;

use super::{GroundError, LoadedModel, Options};
use crate::config::Frames;

/// An answer with what produced it.
pub(crate) struct Routed {
    /// The boxes at the threshold, whether any passed, the best confidence.
    pub answer: Answer,
    /// Which part answered.
    pub route: Route,
    /// For the composed route: the noun as its lexicon knew it and the classes searched.
    pub noun: Option<(String, Vec<String>)>,
    /// For the composed route: every candidate's box and features, best first.
    pub candidates: Vec<CandidateFeatures>,
    /// The best candidate's box, found or not.
    pub best_box: Option<[f32; 4]>,
    /// Why nothing could be searched for, or that the gate sent a frame to the network.
    pub warning: Option<String>,
    /// The frame gate's probability that the frame is a render (bundles with a gate).
    pub render_probability: Option<f32>,
}

/// Whether the photograph route answers a frame with these detector maps: as the request or the
/// server says the frames are, else as the bundle's gate decides.
pub(crate) fn is_photo(composer: &Composer, maps: &DetectorMaps, frames: Frames) -> bool {
    match frames {
        Frames::Photo => true,
        Frames::Render => false,
        Frames::Auto => !composer.is_render(maps),
    }
}

/// Whether the detector must run for this phrase: always where the gate decides on the frame,
/// else only for phrases the composed route can map.
pub(crate) fn needs_detector(model: &LoadedModel, phrase: &Phrase) -> bool {
    model.composer.as_ref().is_some_and(|c| c.gates() || c.resolve(phrase, &model.preprocessor.words).is_some() || c.wants_classes(phrase, &model.preprocessor.words, None))
}

/// Whether the classifier must name the frame's strongest boxes for this phrase: its noun (or
/// its landmark's) has ImageNet classes, no detector class names it and it was not taught.
pub(crate) fn needs_classes(model: &LoadedModel, phrase: &Phrase, taught: Option<&Bank>) -> bool {
    model.preprocessor.classifier_size.is_some() && model.composer.as_ref().is_some_and(|c| c.wants_classes(phrase, &model.preprocessor.words, taught))
}

/// Whether the trunk must run for this phrase: its noun (or its landmark's) is taught and no
/// detector class names it.
pub(crate) fn needs_tokens(model: &LoadedModel, phrase: &Phrase, taught: Option<&Bank>) -> bool {
    model.preprocessor.trunk_size.is_some() && model.composer.as_ref().is_some_and(|c| c.wants_tokens(phrase, &model.preprocessor.words, taught))
}

/// Why a phrase cannot be read, when its head noun (or every word of it) has no word vector: the
/// network would still rank boxes for it, but a box for words it cannot read is a guess, and a
/// robot must not act on one. None when the phrase can be read.
pub(crate) fn unreadable(phrase: &Phrase, query: &PreparedQuery, words: &crate::preprocess::words::WordVectors) -> Option<String> {
    let quoted = |w: &[String]| w.iter().map(|w| format!("\"{w}\"")).collect::<Vec<_>>().join(", ");
    if !query.tokens.is_empty() && query.unknown.len() == query.tokens.len() {
        return Some(format!(
            "no word of the phrase is one this model knows ({}), so nothing was searched for: a box would be a guess. Say it in English, naming the object (\"the red mug\")",
            quoted(&query.unknown)
        ));
    }
    let head = phrase.noun.last()?;
    if words.lookup(head).is_some() || words.lookup(&phrase.said).is_some() {
        return None;
    }
    Some(format!(
        "the phrase's noun \"{}\" is not a word this model knows (unknown: {}), so nothing was searched for: a box would be a guess. Name the object with a more common English word, or teach it where the bundle can be taught (POST /captures with its box)",
        phrase.said,
        quoted(&query.unknown)
    ))
}

/// The answer when nothing can be searched for, and why.
fn nothing(warning: String, render_probability: Option<f32>) -> Routed {
    let answer = Answer { boxes: Vec::new(), found: false, best_confidence: Some(0.0) };
    Routed { answer, route: Route::UnknownNoun, noun: None, candidates: Vec::new(), best_box: None, warning: Some(warning), render_probability }
}

/// The answer of the part that takes this phrase on this frame.
#[allow(clippy::too_many_arguments)]
pub(crate) fn answer(
    model: &LoadedModel,
    phrase: &Phrase,
    query: &PreparedQuery,
    out: &RawOutput,
    classified: Option<&ClassifiedBoxes>,
    frame: &RgbFrame,
    taught: Option<&Bank>,
    options: Options,
) -> Result<Routed, GroundError> {
    let words = &model.preprocessor.words;
    let composed = model.composer.as_ref().zip(out.detections.as_deref());
    let render_probability = composed.and_then(|(c, maps)| c.render_probability(maps));
    let frames = options.frames.unwrap_or_default();
    let mut network_warning = None;
    if let Some((c, maps)) = composed {
        let photo = is_photo(c, maps, frames);
        if !photo && frames == Frames::Auto {
            network_warning = Some(format!(
                "the frame gate took this frame for one of our renderer's scenes (P(render) = {:.2}), so the ZSG network answered: if it is a camera frame, send frames=photo (or start the server with --frames photo)",
                render_probability.unwrap_or(1.0)
            ));
        }
        if photo {
            let scene = Scene { maps, rgb: &frame.pixels, width: frame.width, height: frame.height, tokens: out.tokens.as_deref(), taught, classified };
            if let Some(a) = c.answer(phrase, &scene, words, options.top_k, options.min_confidence) {
                let boxes: Vec<ScoredBox> = a.boxes.into_iter().filter(|b| b.score >= options.min_score).collect();
                let answer = Answer { found: a.found && !boxes.is_empty(), boxes, best_confidence: Some(a.best_confidence) };
                return Ok(Routed { answer, route: a.route, noun: Some((a.noun, a.classes)), candidates: a.candidates, best_box: a.best_box, warning: None, render_probability });
            }
            if let Some(warning) = unreadable(phrase, query, words) {
                return Ok(nothing(warning, render_probability));
            }
            if c.gates() {
                let noun = phrase.noun.join(" ");
                let warning = if noun.is_empty() {
                    "the phrase names no kind of object, so nothing can be searched for in a photograph: name it (\"the cup on the left\")".to_string()
                } else {
                    format!("no detector class is named by \"{noun}\", nor is any class name near it, and no capture taught it: it cannot be found in a photograph (try a more common word for it, or teach it: POST /captures with its box)")
                };
                return Ok(nothing(warning, render_probability));
            }
        }
    }
    if let Some(warning) = unreadable(phrase, query, words) {
        return Ok(nothing(warning, render_probability));
    }
    let boxes = model.decoder.boxes(out, options.top_k, options.min_score, frame.width, frame.height);
    let best_box = boxes.first().map(|b| b.xyxy);
    let answer = model.decoder.threshold(boxes, options.min_confidence, model.decoder.best_confidence(out)).map_err(|e| GroundError::Option { field: "min_confidence", problem: e.to_string() })?;
    Ok(Routed { answer, route: Route::ZsgNetwork, noun: None, candidates: Vec::new(), best_box, warning: network_warning, render_probability })
}
