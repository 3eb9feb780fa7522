//! The noun lexicon (the bundle's `lexicon.json`, written by `training/zsg_train/lexicon.py` from
//! WordNet): which detector classes a noun names and how closely. A noun it lacks is read as its
//! nearest class names by word vector, when near enough ("pencil" is near "scissors" and "knife").

use std::collections::HashMap;
use std::path::Path;

use serde::Deserialize;

use crate::preprocess::words::WordVectors;

/// How many of the nearest class names a noun the lexicon lacks is searched as: a squirrel may be
/// boxed as a cat or as a bird, and either box is the squirrel's.
const NEAREST_CLASSES: usize = 5;

/// How a noun names a class.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kind {
    /// One of the class's own names ("bike" for bicycle).
    Name,
    /// A kind of the class ("eagle", a bird).
    KindOf,
    /// A group of a few classes ("fruit": banana, apple, orange).
    Group,
    /// A thing beside the class under a narrow parent ("lemon", beside the orange).
    Sibling,
    /// Not in the lexicon: the class whose name's word vector is nearest the noun's.
    Nearest,
}

impl Kind {
    /// The name of the kind in the lexicon file, in features and in answers.
    pub fn name(self) -> &'static str {
        match self {
            Self::Name => "name",
            Self::KindOf => "kind_of",
            Self::Group => "group",
            Self::Sibling => "sibling",
            Self::Nearest => "nearest",
        }
    }
}

/// What a noun resolved to.
#[derive(Clone, Debug, PartialEq)]
pub struct Resolved {
    /// The words of the noun that were found ("man" of "bald man").
    pub noun: String,
    /// The classes it names.
    pub classes: Vec<usize>,
    /// How it names them.
    pub kind: Kind,
    /// For each class, the word-vector cosine of its name with the noun (`Nearest`; 1 otherwise).
    pub similarity: Vec<f32>,
}

/// Why one of the composed route's files (its lexicon, its gate) could not be loaded.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // each variant's message names its fields
pub enum PartError {
    #[error("cannot read {path}: {problem}")]
    Read { path: String, problem: String },
    #[error("{path} is not what the bundle's composed route needs: {problem}")]
    Format { path: String, problem: String },
}

#[derive(Deserialize)]
struct File {
    format: String,
    format_version: u32,
    classes: Vec<String>,
    kinds: Vec<String>,
    nouns: HashMap<String, Vec<(usize, usize, u32)>>,
    #[serde(default)]
    imagenet: Option<ImageNetFile>,
}

/// The lexicon's ImageNet part: the classifier's class names and each noun's classes.
#[derive(Deserialize)]
struct ImageNetFile {
    classes: Vec<String>,
    /// Noun → (how many hypernym steps it climbed to reach classes, the classes).
    nouns: HashMap<String, (u8, Vec<usize>)>,
}

/// What a noun resolved to among the ImageNet classifier's classes.
#[derive(Clone, Debug, PartialEq)]
pub struct ImageNetResolved {
    /// The words of the noun that were found.
    pub noun: String,
    /// The classes that are kinds of it.
    pub classes: Vec<usize>,
    /// Hypernym steps the noun climbed to reach them (0: they are kinds of the noun itself).
    pub level: u8,
}

/// The lexicon, with each class name's word vector for the nearest-name reading.
pub struct Lexicon {
    /// The detector's class names.
    pub classes: Vec<String>,
    /// Noun → the classes it names and how.
    nouns: HashMap<String, (Vec<usize>, Kind)>,
    /// Each class name's unit word vector (the mean of its words'), none when a word is unknown.
    class_vectors: Vec<Option<Vec<f32>>>,
    /// The ImageNet classifier's class names (empty where the lexicon has no ImageNet part).
    pub imagenet_classes: Vec<String>,
    /// Noun → its ImageNet classes and the steps climbed to reach them.
    imagenet_nouns: HashMap<String, (u8, Vec<usize>)>,
}

fn unit(v: Vec<f32>) -> Option<Vec<f32>> {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    (n > 0.0).then(|| v.into_iter().map(|x| x / n).collect())
}

/// The unit mean vector of `words`, when every one of them is known.
fn phrase_vector(words: &WordVectors, text: &str) -> Option<Vec<f32>> {
    let mut sum = vec![0f32; words.dim];
    for w in text.split(' ') {
        for (s, x) in sum.iter_mut().zip(words.vector(w)?) {
            *s += x;
        }
    }
    unit(sum)
}

/// The ways a noun phrase may be known, longest first: its endings ("coffee mug", then "mug"),
/// written apart or together ("flower pot", "flowerpot"), then the last word as said and that
/// without its plural "s".
fn endings(noun: &[String], said: &str) -> Vec<String> {
    let mut out: Vec<String> = Vec::new();
    for start in 0..noun.len() {
        let part = &noun[start..];
        out.push(part.join(" "));
        if part.len() > 1 {
            out.push(part.concat());
        }
    }
    if noun.last().is_some_and(|last| said != last) && !said.is_empty() {
        out.push(said.to_string());
        out.push(said.trim_end_matches('s').to_string());
    }
    out
}

impl Lexicon {
    /// Reads `path`, checking that it names `classes` detector classes.
    pub fn load(path: &Path, classes: usize, words: &WordVectors) -> Result<Self, PartError> {
        let p = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| PartError::Read { path: p.clone(), problem: e.to_string() })?;
        let f: File = serde_json::from_str(&text).map_err(|e| PartError::Format { path: p.clone(), problem: e.to_string() })?;
        let bad = |problem: String| PartError::Format { path: p.clone(), problem };
        if f.format != "zsg-lexicon" || f.format_version != 1 {
            return Err(bad(format!("it is format {:?} version {}, not zsg-lexicon 1", f.format, f.format_version)));
        }
        if f.classes.len() != classes {
            return Err(bad(format!("it names {} classes but the detector scores {classes}", f.classes.len())));
        }
        let kinds: Vec<Kind> = f
            .kinds
            .iter()
            .map(|k| [Kind::Name, Kind::KindOf, Kind::Group, Kind::Sibling].into_iter().find(|x| x.name() == k).ok_or_else(|| bad(format!("unknown kind {k:?}"))))
            .collect::<Result<_, _>>()?;
        let mut nouns = HashMap::with_capacity(f.nouns.len());
        for (noun, maps) in f.nouns {
            let Some(&(_, kind, _)) = maps.first() else { continue };
            if maps.iter().any(|&(c, k, _)| c >= classes || k >= kinds.len()) {
                return Err(bad(format!("{noun:?} names a class or kind out of range")));
            }
            nouns.insert(noun, (maps.iter().map(|m| m.0).collect(), kinds[kind]));
        }
        let class_vectors = f.classes.iter().map(|c| phrase_vector(words, c)).collect();
        let (imagenet_classes, imagenet_nouns) = match f.imagenet {
            Some(i) => {
                if let Some((noun, _)) = i.nouns.iter().find(|(_, (_, cs))| cs.iter().any(|&c| c >= i.classes.len())) {
                    return Err(bad(format!("{noun:?} names an ImageNet class out of range")));
                }
                (i.classes, i.nouns)
            }
            None => (Vec::new(), HashMap::new()),
        };
        Ok(Self { classes: f.classes, nouns, class_vectors, imagenet_classes, imagenet_nouns })
    }

    /// The ImageNet classes a noun phrase names, by its longest known ending (as `resolve`).
    pub fn resolve_imagenet(&self, noun: &[String], said: &str) -> Option<ImageNetResolved> {
        endings(noun, said).into_iter().find_map(|e| self.imagenet_nouns.get(&e).map(|(level, classes)| ImageNetResolved { noun: e.clone(), classes: classes.clone(), level: *level }))
    }

    /// The classes a noun phrase names: its longest known ending ("coffee mug", then "mug"),
    /// written apart or together ("flower pot", "flowerpot"), the last word as said besides its
    /// singular; else the class name nearest its last word's vector, if at least `min_similarity`.
    pub fn resolve(&self, noun: &[String], said: &str, words: &WordVectors, min_similarity: f32) -> Option<Resolved> {
        let last = noun.last()?;
        for e in &endings(noun, said) {
            if let Some((classes, kind)) = self.nouns.get(e) {
                return Some(Resolved { noun: e.clone(), classes: classes.clone(), kind: *kind, similarity: vec![1.0; classes.len()] });
            }
        }
        let v = unit(words.vector(last).or_else(|| words.vector(said))?.to_vec())?;
        let mut near: Vec<(usize, f32)> = self.class_vectors.iter().enumerate().filter_map(|(c, cv)| cv.as_ref().map(|cv| (c, cv.iter().zip(&v).map(|(a, b)| a * b).sum::<f32>()))).collect();
        near.sort_by(|a, b| b.1.total_cmp(&a.1));
        near.truncate(NEAREST_CLASSES);
        near.retain(|&(_, s)| s >= min_similarity);
        (!near.is_empty()).then(|| Resolved { noun: last.clone(), classes: near.iter().map(|n| n.0).collect(), kind: Kind::Nearest, similarity: near.iter().map(|n| n.1).collect() })
    }
}
