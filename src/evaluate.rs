//! A bundle measured on a labelled dataset (format v1, `docs/dataset.md`) exactly as the service
//! answers: every query goes through the grounding core at the bundle's own threshold. A present
//! object's query is right when the answer is found and its first box overlaps the target (the
//! union of a plural query's boxes) at IoU ≥ 0.5; an absent one's when nothing is found. `zsg eval`
//! prints the summary and can write each query's row, with the features its confidence weighed
//! (what `training/zsg_train/calibrate.py` fits the composed route's confidence on).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use crate::compose::FEATURES;
use crate::dataset::Sample;
use crate::frame::RgbFrame;
use crate::grounding::{Grounder, Options, Request};
use crate::input::{self, Limits};
use crate::model::anchors::iou;

/// How one query was answered.
#[derive(Clone, Debug, Serialize)]
pub struct Row {
    /// The sample's id.
    pub id: String,
    /// The phrase.
    pub query: String,
    /// Whether the phrase names nothing in the image.
    pub absent: bool,
    /// Whether the answer was found.
    pub found: bool,
    /// Whether the answer is right (present: found and on the target; absent: not found).
    pub right: bool,
    /// Whether the best candidate is on the target, found or not (present objects).
    pub right_any: bool,
    /// IoU of the best candidate's box (found or not) with the target, for present objects.
    pub iou: Option<f32>,
    /// The route that answered.
    pub route: &'static str,
    /// The noun as the lexicon knew it (detector routes).
    pub noun: Option<String>,
    /// The best candidate's confidence.
    pub confidence: Option<f32>,
    /// The best candidate's features, by name (detector routes).
    pub features: BTreeMap<&'static str, f32>,
    /// Every candidate's box, its IoU with the target and its features, best first (detector routes).
    pub candidates: Vec<RowCandidate>,
    /// The best candidate's box, found or not.
    pub xyxy: Option<[f32; 4]>,
}

/// One candidate of a query.
#[derive(Clone, Debug, Serialize)]
pub struct RowCandidate {
    /// Its box.
    pub xyxy: [f32; 4],
    /// Its IoU with the target (0 for an absent object's query).
    pub iou: f32,
    /// Its features, by name.
    pub features: BTreeMap<&'static str, f32>,
    /// Its confidence (for a phrase that means one object, the probability that it is the one).
    pub confidence: f32,
}

/// Rates over a set of rows.
#[derive(Clone, Debug, Default, Serialize)]
pub struct Summary {
    /// Present-object queries.
    pub present: usize,
    /// Of them, found and on the target.
    pub right_and_found: usize,
    /// Of them, the best candidate on the target whatever its confidence (accuracy@0.5).
    pub right_any: usize,
    /// Of them, answered found.
    pub found: usize,
    /// Found answers (present or absent) that are wrong.
    pub wrong_found: usize,
    /// All found answers.
    pub all_found: usize,
    /// Absent-object queries.
    pub absent: usize,
    /// Of them, answered "not found".
    pub absent_not_found: usize,
}

impl Summary {
    /// The rates of `rows`.
    pub fn of<'a>(rows: impl IntoIterator<Item = &'a Row>) -> Self {
        let mut s = Self::default();
        for r in rows {
            if r.absent {
                s.absent += 1;
                s.absent_not_found += !r.found as usize;
            } else {
                s.present += 1;
                s.found += r.found as usize;
                s.right_and_found += r.right as usize;
                s.right_any += r.right_any as usize;
            }
            s.all_found += r.found as usize;
            s.wrong_found += (r.found && !r.right) as usize;
        }
        s
    }

    /// The summary as the README's tables show it.
    pub fn line(&self) -> String {
        let pct = |a: usize, b: usize| if b == 0 { "-".to_string() } else { format!("{:.1} %", 100.0 * a as f64 / b as f64) };
        format!(
            "right and found {} ({}/{}), accuracy@0.5 {}, wrong among found {} ({}/{}), absent not found {} ({}/{})",
            pct(self.right_and_found, self.present),
            self.right_and_found,
            self.present,
            pct(self.right_any, self.present),
            pct(self.wrong_found, self.all_found),
            self.wrong_found,
            self.all_found,
            pct(self.absent_not_found, self.absent),
            self.absent_not_found,
            self.absent
        )
    }
}

fn named(values: &[f32]) -> BTreeMap<&'static str, f32> {
    FEATURES.iter().copied().zip(values.iter().copied()).collect()
}

/// What to teach before measuring, as captures would.
pub struct Teaching {
    /// The dataset directory the examples come from.
    pub dir: PathBuf,
    /// Its samples to teach (present objects only are taught: each box under the phrase's noun).
    pub samples: Vec<Sample>,
    /// Whether a query is answered without what its own image taught (measuring on the set taught from).
    pub leave_image_out: bool,
}

fn frame_of(dir: &Path, s: &Sample) -> anyhow::Result<RgbFrame> {
    let bytes = std::fs::read(dir.join(&s.image)).map_err(|e| anyhow::anyhow!("cannot read {}: {e}", dir.join(&s.image).display()))?;
    Ok(input::frames(&bytes, None, None, None, &Limits::default()).map_err(|e| anyhow::anyhow!("{}: {e}", s.image))?.0)
}

/// Where an example taught from a dataset's image says it came from.
fn source_of(dir: &Path, image: &str) -> String {
    let path = dir.join(image);
    format!("{}#", path.canonicalize().unwrap_or(path).display())
}

/// Teaches what `t` holds; says how many boxes were taught.
pub async fn teach(grounder: &Grounder, t: &Teaching) -> anyhow::Result<usize> {
    let mut taught = 0;
    for s in t.samples.iter().filter(|s| !s.absent) {
        let frame = frame_of(&t.dir, s)?;
        for b in &s.boxes {
            let source = format!("{}{}", source_of(&t.dir, &s.image), s.id);
            taught += grounder.teach(&frame, &s.query, *b, &source).await?.is_some() as usize;
        }
    }
    Ok(taught)
}

/// Answers every sample of the dataset in `dir` with `grounder`, one at a time, after teaching
/// what `teaching` holds.
pub async fn run(grounder: &Grounder, dir: &Path, samples: &[Sample], teaching: Option<&Teaching>) -> anyhow::Result<Vec<Row>> {
    let mut rows = Vec::with_capacity(samples.len());
    let options = Options { top_k: 1, min_score: 0.0, min_confidence: None, clahe: None, frames: None, mask: false };
    if let Some(t) = teaching {
        teach(grounder, t).await?;
    }
    let all = grounder.taught().snapshot();
    for s in samples {
        if let (Some(bank), true) = (all.as_ref(), teaching.is_some_and(|t| t.leave_image_out)) {
            let mut without = (**bank).clone();
            let own = source_of(dir, &s.image);
            let sources: Vec<String> = without.examples().iter().filter(|e| e.source.starts_with(&own)).map(|e| e.source.clone()).collect();
            sources.iter().for_each(|src| _ = without.forget(src));
            grounder.taught().set(Some(std::sync::Arc::new(without)));
        }
        let frame = frame_of(dir, s)?;
        let g = grounder.ground(Request { frame, depth: None, query: s.query.clone(), options, start: Instant::now() }).await?;
        let best = g.best_box;
        let found = g.found;
        let target_iou = (!s.absent).then(|| best.map_or(0.0, |b| iou(b, s.union_box())));
        let right = if s.absent { !found } else { found && target_iou.is_some_and(|v| v >= 0.5) };
        rows.push(Row {
            id: s.id.clone(),
            query: s.query.clone(),
            absent: s.absent,
            found,
            right,
            right_any: target_iou.is_some_and(|v| v >= 0.5),
            iou: target_iou,
            route: g.route.name(),
            noun: g.noun.map(|n| n.0),
            confidence: g.best_confidence,
            features: g.candidates.first().map(|c| named(&c.values)).unwrap_or_default(),
            candidates: g
                .candidates
                .iter()
                .map(|c| RowCandidate { xyxy: c.xyxy, iou: if s.absent { 0.0 } else { iou(c.xyxy, s.union_box()) }, features: named(&c.values), confidence: c.confidence })
                .collect(),
            xyxy: best,
        });
    }
    Ok(rows)
}
