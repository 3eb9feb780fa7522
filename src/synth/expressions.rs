//! Referring expressions. A query's meaning is a [`Reference`] (category, optional colour,
//! optional spatial relation to an optional landmark, or plural); [`resolve`] evaluates a
//! reference against a scene's objects and refuses anything ambiguous. Generation enumerates
//! references, keeps those that resolve to a target a person could see, and phrases them.

use rand::seq::SliceRandom;
use rand::Rng;

use super::catalog::{self, Category};
use crate::dataset::{Needs, ObjectRecord, Reference, TargetKind};

/// Ambiguity margins: left/right needs this fraction of the image width between candidates.
const MARGIN_U: f32 = 0.04;
/// Near/far needs this much depth difference (metres).
const MARGIN_Z: f32 = 0.06;
/// "next to": nearest within this distance (metres) and at most this ratio of the second.
const NEXT_TO_MAX: f32 = 0.3;
const NEXT_TO_RATIO: f32 = 0.6;

/// Objects with fewer visible pixels (as a fraction of the image) are not counted as present.
pub const PRESENT_FRACTION: f32 = 0.0001;
/// Objects need this many visible pixels (fraction of the image) to be a target.
pub const TARGET_FRACTION: f32 = 0.0012;

/// The relations the generator speaks.
pub const RELATIONS: [&str; 7] = ["leftmost", "rightmost", "closest", "farthest", "left_of", "right_of", "next_to"];

/// Objects a person would count as visible.
pub fn present(objects: &[ObjectRecord], width: u32, height: u32) -> Vec<&ObjectRecord> {
    let min = (PRESENT_FRACTION * (width * height) as f32).max(1.0) as u32;
    objects.iter().filter(|o| o.pixels >= min).collect()
}

fn dist(a: &ObjectRecord, b: &ObjectRecord) -> f32 {
    a.centroid.iter().zip(b.centroid.iter()).map(|(x, y)| (x - y).powi(2)).sum::<f32>().sqrt()
}

/// The ids a reference picks out among the visible objects, or None when it is ambiguous or empty.
pub fn resolve(r: &Reference, objects: &[ObjectRecord], width: u32, height: u32) -> Option<Vec<u16>> {
    let seen = present(objects, width, height);
    let cands: Vec<&ObjectRecord> = seen.iter().copied().filter(|o| o.category == r.category && r.colour.as_ref().is_none_or(|c| &o.colour == c)).collect();
    if cands.is_empty() {
        return None;
    }
    let mu = MARGIN_U * width as f32;
    let one = |o: &ObjectRecord| Some(vec![o.id]);
    let Some(rel) = r.relation.as_deref() else {
        return match (r.plural, cands.len()) {
            (true, n) if n >= 2 => Some(cands.iter().map(|o| o.id).collect()),
            (false, 1) => one(cands[0]),
            _ => None,
        };
    };
    if r.plural {
        return None;
    }
    let extreme = |key: &dyn Fn(&ObjectRecord) -> f32, margin: f32| -> Option<Vec<u16>> {
        if cands.len() < 2 {
            return None;
        }
        let mut sorted = cands.clone();
        sorted.sort_by(|a, b| key(a).total_cmp(&key(b)));
        (key(sorted[1]) - key(sorted[0]) >= margin).then(|| vec![sorted[0].id])
    };
    match rel {
        "leftmost" => extreme(&|o| o.center_px[0], mu),
        "rightmost" => extreme(&|o| -o.center_px[0], mu),
        "closest" => extreme(&|o| o.centroid[2], MARGIN_Z),
        "farthest" => extreme(&|o| -o.centroid[2], MARGIN_Z),
        "left_of" | "right_of" | "next_to" => {
            let lname = r.landmark.as_deref()?;
            if lname == r.category {
                return None;
            }
            let landmarks: Vec<&&ObjectRecord> = seen.iter().filter(|o| o.category == lname).collect();
            let [l] = landmarks.as_slice() else { return None };
            if rel == "next_to" {
                let mut d: Vec<(f32, &ObjectRecord)> = cands.iter().map(|o| (dist(o, l), *o)).collect();
                d.sort_by(|a, b| a.0.total_cmp(&b.0));
                let ok = d[0].0 <= NEXT_TO_MAX && d.get(1).is_none_or(|s| d[0].0 <= NEXT_TO_RATIO * s.0);
                return ok.then(|| vec![d[0].1.id]);
            }
            let sign = if rel == "left_of" { 1.0 } else { -1.0 };
            let offset = |o: &ObjectRecord| sign * (l.center_px[0] - o.center_px[0]);
            if cands.iter().any(|o| offset(o).abs() < mu) {
                return None;
            }
            let sat: Vec<&&ObjectRecord> = cands.iter().filter(|o| offset(o) >= mu).collect();
            let [o] = sat.as_slice() else { return None };
            one(o)
        }
        _ => None,
    }
}

/// A generated query with its labels.
#[derive(Clone, Debug)]
pub struct Query {
    /// The phrase, with the trained words.
    pub text: String,
    /// The same phrase with the category's held-out synonym, if it has one.
    pub synonym_text: Option<String>,
    /// Its meaning.
    pub reference: Reference,
    /// Target object ids.
    pub targets: Vec<u16>,
    /// Expression kind.
    pub kind: TargetKind,
    /// What resolving it needs.
    pub needs: Needs,
    /// Target shares its category with another visible object.
    pub disambiguation: bool,
}

/// Every reference that resolves to a target big enough to point at.
pub fn candidates(objects: &[ObjectRecord], width: u32, height: u32) -> Vec<(Reference, Vec<u16>)> {
    let seen = present(objects, width, height);
    let min_target = (TARGET_FRACTION * (width * height) as f32) as u32;
    let mut cats: Vec<&str> = seen.iter().map(|o| o.category.as_str()).collect();
    cats.sort_unstable();
    cats.dedup();
    let mut out = Vec::new();
    let mut push = |r: Reference| {
        if let Some(ids) = resolve(&r, objects, width, height) {
            if ids.iter().all(|id| objects.iter().any(|o| o.id == *id && o.pixels >= min_target)) {
                out.push((r, ids));
            }
        }
    };
    for &cat in &cats {
        let base = Reference { category: cat.to_string(), colour: None, relation: None, landmark: None, plural: false };
        push(base.clone());
        push(Reference { plural: true, ..base.clone() });
        let mut colours: Vec<&str> = seen.iter().filter(|o| o.category == cat).map(|o| o.colour.as_str()).collect();
        colours.sort_unstable();
        colours.dedup();
        for c in colours {
            push(Reference { colour: Some(c.to_string()), ..base.clone() });
        }
        for rel in &RELATIONS[..4] {
            push(Reference { relation: Some(rel.to_string()), ..base.clone() });
        }
        for &l in cats.iter().filter(|&&l| l != cat) {
            for rel in &RELATIONS[4..] {
                push(Reference { relation: Some(rel.to_string()), landmark: Some(l.to_string()), ..base.clone() });
            }
        }
    }
    out
}

fn noun(cat: &Category, plural: bool, synonym: bool) -> &'static str {
    match (synonym, cat.synonym) {
        (true, Some((s, p))) => {
            if plural {
                p
            } else {
                s
            }
        }
        _ => {
            if plural {
                cat.plural
            } else {
                cat.name
            }
        }
    }
}

/// Phrases a reference; `synonym` swaps in the held-out noun (None if the category has none).
pub fn phrase(r: &Reference, template: usize, synonym: bool) -> Option<String> {
    let cat = catalog::category(&r.category)?;
    if synonym && cat.synonym.is_none() {
        return None;
    }
    let n = noun(cat, r.plural, synonym);
    let lm = |l: &str| catalog::category(l).map_or_else(|| l.to_string(), |c| c.name.to_string());
    let np = match (r.relation.as_deref(), &r.colour) {
        (None, None) if r.plural => format!("the {n}"),
        (None, None) => format!("the {n}"),
        (None, Some(c)) => format!("the {c} {n}"),
        (Some("leftmost"), _) => format!("the leftmost {n}"),
        (Some("rightmost"), _) => format!("the rightmost {n}"),
        (Some("closest"), _) => format!("the {} {n}", if template.is_multiple_of(2) { "closest" } else { "nearest" }),
        (Some("farthest"), _) => format!("the farthest {n}"),
        (Some("left_of"), _) => format!("the {n} left of the {}", lm(r.landmark.as_deref()?)),
        (Some("right_of"), _) => format!("the {n} right of the {}", lm(r.landmark.as_deref()?)),
        (Some("next_to"), _) => format!("the {n} {} the {}", if template.is_multiple_of(2) { "next to" } else { "beside" }, lm(r.landmark.as_deref()?)),
        _ => return None,
    };
    const TEMPLATES: [&str; 12] = ["{}", "{}", "{}", "grab {}", "pick up {}", "{} please", "find {}", "point at {}", "where is {}", "give me {}", "show me {}", "look at {}"];
    Some(TEMPLATES[template % TEMPLATES.len()].replace("{}", &np))
}

/// Every word the generator can emit, so a test can check them against GloVe.
pub fn vocabulary() -> Vec<String> {
    let mut words: Vec<String> = Vec::new();
    let mut add = |s: &str| words.extend(s.split_whitespace().map(str::to_string));
    for c in &catalog::CATEGORIES {
        add(c.name);
        add(c.plural);
        if let Some((s, p)) = c.synonym {
            add(s);
            add(p);
        }
    }
    for c in &catalog::PALETTE {
        add(c.name);
    }
    add("the leftmost rightmost closest nearest farthest left right of next to beside grab pick up please find point at where is give me show look");
    words.sort();
    words.dedup();
    words
}

/// Labels a resolved reference.
fn classify(r: &Reference, objects: &[ObjectRecord], width: u32, height: u32) -> (TargetKind, Needs, bool) {
    let same = present(objects, width, height).iter().filter(|o| o.category == r.category).count();
    let kind = if r.plural {
        TargetKind::Plural
    } else if r.relation.is_some() {
        TargetKind::Spatial
    } else if r.colour.is_some() {
        TargetKind::Attribute
    } else {
        TargetKind::Category
    };
    let disamb = !r.plural && same >= 2;
    let needs = match (disamb, r.relation.is_some()) {
        (false, _) => Needs::Category,
        (true, true) => Needs::Position,
        (true, false) => Needs::Colour,
    };
    (kind, needs, disamb)
}

/// Picks `total` queries of which `disamb` are disambiguation queries, contrasting the same
/// group by colour or by position when several are asked. None when the scene cannot supply them.
pub fn choose(objects: &[ObjectRecord], width: u32, height: u32, total: usize, disamb: usize, rng: &mut impl Rng) -> Option<Vec<Query>> {
    let mut cands: Vec<(Reference, Vec<u16>, TargetKind, Needs, bool)> = candidates(objects, width, height)
        .into_iter()
        .map(|(r, ids)| {
            let (k, n, d) = classify(&r, objects, width, height);
            (r, ids, k, n, d)
        })
        .collect();
    cands.shuffle(rng);
    let mut chosen: Vec<usize> = Vec::new();
    // Disambiguation: prefer one contrast mode, and distinct targets of the same group.
    let mode = if rng.gen_bool(0.5) { Needs::Colour } else { Needs::Position };
    let mut order: Vec<usize> = (0..cands.len()).filter(|&i| cands[i].4).collect();
    order.sort_by_key(|&i| (cands[i].3 != mode) as u8);
    for i in order {
        if chosen.len() == disamb {
            break;
        }
        if chosen.iter().all(|&j| cands[j].1 != cands[i].1) {
            chosen.push(i);
        }
    }
    if chosen.len() < disamb {
        return None;
    }
    // The rest: one kind at a time, weighted like natural speech, distinct targets first.
    let kinds = [TargetKind::Category, TargetKind::Category, TargetKind::Attribute, TargetKind::Attribute, TargetKind::Spatial, TargetKind::Plural];
    let mut others: Vec<usize> = (0..cands.len()).filter(|&i| !cands[i].4).collect();
    while chosen.len() < total && !others.is_empty() {
        let want = kinds[rng.gen_range(0..kinds.len())];
        let pos = others
            .iter()
            .position(|&i| cands[i].2 == want && chosen.iter().all(|&j| cands[j].1 != cands[i].1))
            .or_else(|| others.iter().position(|&i| chosen.iter().all(|&j| cands[j].1 != cands[i].1)))
            .unwrap_or(0);
        chosen.push(others.remove(pos));
    }
    if chosen.len() < total {
        return None;
    }
    Some(
        chosen
            .into_iter()
            .map(|i| {
                let (r, ids, kind, needs, d) = cands[i].clone();
                let template = rng.gen_range(0..1000);
                Query { text: phrase(&r, template, false).expect("generated references phrase"), synonym_text: phrase(&r, template, true), reference: r, targets: ids, kind, needs, disambiguation: d }
            })
            .collect(),
    )
}

/// A phrase naming something the scene does not hold: a category none of its visible objects
/// has, sometimes with a colour — the query a grounding model must answer with "not found".
pub fn absent(objects: &[ObjectRecord], width: u32, height: u32, rng: &mut impl Rng) -> Option<(Reference, String)> {
    let seen = present(objects, width, height);
    let missing: Vec<&Category> = catalog::CATEGORIES.iter().filter(|c| seen.iter().all(|o| o.category != c.name)).collect();
    let cat = missing.choose(rng)?;
    let colour = rng.gen_bool(0.5).then(|| cat.colours[rng.gen_range(0..cat.colours.len())].to_string());
    let r = Reference { category: cat.name.to_string(), colour, relation: None, landmark: None, plural: false };
    let text = phrase(&r, rng.gen_range(0..1000), false)?;
    Some((r, text))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obj(id: u16, cat: &str, colour: &str, u: f32, z: f32) -> ObjectRecord {
        ObjectRecord { id, category: cat.into(), colour: colour.into(), bbox: [u - 10.0, 100.0, u + 10.0, 140.0], pixels: 800, center_px: [u, 120.0], centroid: [u / 600.0, 0.0, z], pose: None }
    }
    fn r(cat: &str, colour: Option<&str>, rel: Option<&str>, lm: Option<&str>, plural: bool) -> Reference {
        Reference { category: cat.into(), colour: colour.map(Into::into), relation: rel.map(Into::into), landmark: lm.map(Into::into), plural }
    }

    #[test]
    fn references_resolve_only_when_unambiguous() {
        let objs = vec![obj(1, "coffee mug", "red", 100.0, 1.0), obj(2, "coffee mug", "blue", 400.0, 1.2), obj(3, "bowl", "white", 250.0, 1.1)];
        assert_eq!(resolve(&r("coffee mug", None, None, None, false), &objs, 640, 480), None);
        assert_eq!(resolve(&r("coffee mug", Some("blue"), None, None, false), &objs, 640, 480), Some(vec![2]));
        assert_eq!(resolve(&r("coffee mug", None, Some("leftmost"), None, false), &objs, 640, 480), Some(vec![1]));
        assert_eq!(resolve(&r("coffee mug", None, Some("closest"), None, false), &objs, 640, 480), Some(vec![1]));
        assert_eq!(resolve(&r("coffee mug", None, Some("right_of"), Some("bowl"), false), &objs, 640, 480), Some(vec![2]));
        assert_eq!(resolve(&r("coffee mug", None, None, None, true), &objs, 640, 480), Some(vec![1, 2]));
        assert_eq!(resolve(&r("bowl", None, None, None, true), &objs, 640, 480), None);
        // Two mugs too close to tell apart by position.
        let close = vec![obj(1, "coffee mug", "red", 100.0, 1.0), obj(2, "coffee mug", "red", 110.0, 1.02)];
        assert_eq!(resolve(&r("coffee mug", None, Some("leftmost"), None, false), &close, 640, 480), None);
        assert_eq!(resolve(&r("coffee mug", Some("red"), None, None, false), &close, 640, 480), None);
    }

    #[test]
    fn phrases_use_the_trained_or_the_held_out_noun() {
        let q = r("can", Some("red"), None, None, false);
        assert_eq!(phrase(&q, 0, false).unwrap(), "the red can");
        assert_eq!(phrase(&q, 0, true).unwrap(), "the red tin");
        assert_eq!(phrase(&r("bowl", None, None, None, false), 0, true), None);
        assert_eq!(phrase(&r("soda can", None, None, None, true), 4, false).unwrap(), "pick up the soda cans");
    }
}
