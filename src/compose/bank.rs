//! The prototype bank: examples of objects as the trunk sees them (patch tokens under the
//! object's box), each under the noun that names it. A capture adds its object at once, so a
//! noun nobody knew is found on the next frame; the bundle's own bank carries the trunk's mean
//! token (tokens are compared after it is taken away, so that what every patch of every photo
//! shares does not make everything look alike) and whatever the bundle was taught.
//!
//! Matching a frame: each patch's similarity to the noun's examples (the best cosine), and to
//! every other noun's (the rival); a candidate box scores how well it fits the patches that
//! light up: the sum, over the patches it covers, of their similarity less a floor — a box too
//! small leaves bright patches out, one too large takes dark ones in.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::lexicon::PartError;
use crate::model::trunk::PatchTokens;

/// The bank file's format name and version.
const FORMAT: &str = "zsg-bank";
const FORMAT_VERSION: u32 = 1;
/// Most patches one example keeps (spread evenly over its box): a large object would otherwise
/// weigh more than a small one, and cost more to match.
const MAX_PATCHES: usize = 48;
/// The share of its centre box a patch must cover to be part of an example: the box's edges
/// are mostly background.
const EXAMPLE_SHRINK: f32 = 0.8;
/// Below this similarity a patch counts against a box that covers it.
pub const FLOOR: f32 = 0.5;

/// One taught object.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Example {
    /// The noun it was taught under ("road sign").
    pub noun: String,
    /// Where it came from (a capture's id, or a file), so that deleting the capture removes it.
    pub source: String,
    /// Its patch tokens, mean-removed and of unit length, each `dim` values.
    pub patches: Vec<Vec<f32>>,
    /// Other names it answers to (a cut-out's synonyms and superordinate names: a "lemon" is a "fruit").
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub also: Vec<String>,
}

impl Example {
    /// Whether it answers to `noun`.
    pub fn is(&self, noun: &str) -> bool {
        self.noun == noun || self.also.iter().any(|a| a == noun)
    }
}

/// The bank as stored.
#[derive(Serialize, Deserialize)]
struct BankFile {
    format: String,
    format_version: u32,
    dim: usize,
    mean_token: Vec<f32>,
    examples: Vec<Example>,
    /// What untaught things look like: each one descriptor (its only patch), under its own name.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    background: Vec<Example>,
}

/// Taught examples and how to compare with them.
#[derive(Clone, Debug)]
pub struct Bank {
    /// The trunk's mean patch token, taken from every token before comparing.
    mean: Vec<f32>,
    /// The examples, oldest first.
    examples: Vec<Example>,
    /// Each example's descriptor: the unit mean of its patches (what a whole box is compared with).
    descriptors: Vec<Vec<f32>>,
    /// Descriptors of things nobody taught (the bundle's cut-outs and wallpapers), each with the
    /// names it answers to: every box is also compared with these, so that a box is named by a
    /// taught noun only if it looks more like that noun's examples than like things in general,
    /// however many nouns are taught.
    background: Vec<Example>,
}

/// The unit mean of some tokens, weighted.
fn descriptor<'a>(tokens: impl Iterator<Item = (&'a [f32], f32)>, dim: usize) -> Vec<f32> {
    let mut m = vec![0.0; dim];
    for (t, w) in tokens {
        m.iter_mut().zip(t).for_each(|(a, b)| *a += w * b);
    }
    unit(m)
}

/// A frame's patch tokens ready to compare: mean-removed, unit length.
pub struct FramePatches {
    /// Patches per side.
    pub grid: usize,
    /// Row-major tokens, `dim` values each.
    tokens: Vec<f32>,
    /// Values per token.
    dim: usize,
}

/// The patches of a frame lit up by one noun.
pub struct NounMap {
    /// Patches per side.
    pub grid: usize,
    /// Each patch's best cosine to the noun's examples.
    pub similarity: Vec<f32>,
    /// Each patch's best cosine to any other noun's examples (0 where the bank has no other).
    pub rival: Vec<f32>,
}

fn unit(mut v: Vec<f32>) -> Vec<f32> {
    let n = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
    v.iter_mut().for_each(|x| *x /= n);
    v
}

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// How much of each patch of a `grid`² square a box covers (0..1), the box in fractions of the frame.
pub fn coverage(grid: usize, b: [f32; 4]) -> Vec<f32> {
    let g = grid as f32;
    let span = |lo: f32, hi: f32, i: usize| ((hi * g).min(i as f32 + 1.0) - (lo * g).max(i as f32)).max(0.0);
    let xs: Vec<f32> = (0..grid).map(|i| span(b[0], b[2], i)).collect();
    let ys: Vec<f32> = (0..grid).map(|i| span(b[1], b[3], i)).collect();
    ys.iter().flat_map(|y| xs.iter().map(move |x| x * y)).collect()
}

impl Bank {
    /// Reads a bank file.
    pub fn load(path: &Path) -> Result<Self, PartError> {
        let bad = |problem: String| PartError::Format { path: path.display().to_string(), problem };
        let text = std::fs::read_to_string(path).map_err(|e| PartError::Read { path: path.display().to_string(), problem: e.to_string() })?;
        let f: BankFile = serde_json::from_str(&text).map_err(|e| bad(format!("not a bank file: {e}")))?;
        if f.format != FORMAT || f.format_version != FORMAT_VERSION {
            return Err(bad(format!("format {} {}; this server reads {FORMAT} {FORMAT_VERSION}", f.format, f.format_version)));
        }
        if f.mean_token.len() != f.dim || f.examples.iter().flat_map(|e| &e.patches).any(|p| p.len() != f.dim) {
            return Err(bad(format!("a token is not {} values long", f.dim)));
        }
        if f.background.iter().any(|e| e.patches.len() != 1) {
            return Err(bad("a background entry is not one descriptor".into()));
        }
        let mut bank = Self::new(f.mean_token, f.examples);
        bank.background = f
            .background
            .into_iter()
            .map(|mut e| {
                e.patches[0] = unit(std::mem::take(&mut e.patches[0]));
                e
            })
            .collect();
        Ok(bank)
    }

    /// Writes the bank through a temporary file and a rename, so a reader never sees half of it.
    pub fn save(&self, path: &Path) -> std::io::Result<()> {
        let f = BankFile {
            format: FORMAT.into(),
            format_version: FORMAT_VERSION,
            dim: self.mean.len(),
            mean_token: self.mean.clone(),
            examples: self.examples.clone(),
            background: self.background.clone(),
        };
        let tmp = path.with_extension("json.part");
        std::fs::write(&tmp, serde_json::to_vec(&f).map_err(std::io::Error::other)?)?;
        std::fs::File::open(&tmp)?.sync_all()?;
        std::fs::rename(&tmp, path)
    }

    fn new(mean: Vec<f32>, examples: Vec<Example>) -> Self {
        let dim = mean.len();
        let descriptors = examples.iter().map(|e| descriptor(e.patches.iter().map(|p| (p.as_slice(), 1.0)), dim)).collect();
        Self { mean, examples, descriptors, background: Vec::new() }
    }

    /// An empty bank comparing tokens after taking `mean` from them (the bundle's bank keeps
    /// the background every box is compared with).
    pub fn empty_like(&self) -> Self {
        Self::new(self.mean.clone(), Vec::new())
    }

    /// The examples, oldest first.
    pub fn examples(&self) -> &[Example] {
        &self.examples
    }

    /// Adds the examples of `other` whose source this bank lacks.
    pub fn merge(&mut self, other: &Bank) {
        for e in &other.examples {
            if !self.examples.iter().any(|x| x.source == e.source && x.noun == e.noun) {
                self.examples.push(e.clone());
                self.descriptors.push(descriptor(e.patches.iter().map(|p| (p.as_slice(), 1.0)), self.mean.len()));
            }
        }
    }

    /// Removes every example from `source`; says whether any was there.
    pub fn forget(&mut self, source: &str) -> bool {
        let before = self.examples.len();
        let keep: Vec<bool> = self.examples.iter().map(|e| e.source != source).collect();
        let mut k = keep.iter();
        self.examples.retain(|_| *k.next().unwrap_or(&true));
        let mut k = keep.iter();
        self.descriptors.retain(|_| *k.next().unwrap_or(&true));
        before != self.examples.len()
    }

    /// The longest ending of a noun ("hanging sign" → "sign") that names taught examples.
    pub fn knows(&self, noun: &[String]) -> Option<String> {
        (0..noun.len()).map(|i| noun[i..].join(" ")).find(|n| self.examples.iter().any(|e| e.is(n)))
    }

    /// A frame's tokens, mean-removed and of unit length.
    pub fn frame(&self, t: &PatchTokens) -> FramePatches {
        let tokens = t.tokens.chunks(t.dim).flat_map(|v| unit(v.iter().zip(&self.mean).map(|(a, m)| a - m).collect())).collect();
        FramePatches { grid: t.grid, tokens, dim: t.dim }
    }

    /// Teaches the object in box `b` (fractions of the frame) under `noun`.
    pub fn add(&mut self, frame: &FramePatches, b: [f32; 4], noun: &str, source: &str) {
        self.push(Self::example(frame, b, noun, source));
    }

    /// The example the object in box `b` (fractions of the frame) makes, under `noun`.
    pub fn example(frame: &FramePatches, b: [f32; 4], noun: &str, source: &str) -> Example {
        let (cx, cy, hw, hh) = ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0, (b[2] - b[0]) / 2.0 * EXAMPLE_SHRINK, (b[3] - b[1]) / 2.0 * EXAMPLE_SHRINK);
        let cover = coverage(frame.grid, [cx - hw, cy - hh, cx + hw, cy + hh]);
        let mut inside: Vec<usize> = (0..cover.len()).filter(|&i| cover[i] >= 0.5).collect();
        if inside.is_empty() {
            inside.push((0..cover.len()).max_by(|&a, &b| cover[a].total_cmp(&cover[b])).unwrap_or(0));
        }
        let step = inside.len().div_ceil(MAX_PATCHES);
        let patches = inside.iter().step_by(step).map(|&i| frame.tokens[i * frame.dim..][..frame.dim].to_vec()).collect();
        // A compound's head names it too: a taught "road sign" is a "sign".
        let also = noun.rsplit_once(' ').map(|(_, head)| vec![head.to_string()]).unwrap_or_default();
        Example { noun: noun.to_string(), source: source.to_string(), patches, also }
    }

    /// Adds an example made elsewhere (by another replica of the same bundle), unless the bank
    /// holds one from the same source under the same noun already.
    pub fn push(&mut self, e: Example) {
        if self.examples.iter().any(|x| x.source == e.source && x.noun == e.noun && x.patches == e.patches) {
            return;
        }
        self.descriptors.push(descriptor(e.patches.iter().map(|p| (p.as_slice(), 1.0)), self.mean.len()));
        self.examples.push(e);
    }

    /// How a box (fractions of the frame) is named by the examples: its descriptor's best cosine
    /// to an example answering to `noun` (-1 where there is none), and to one that does not —
    /// another taught noun's, or the background's.
    pub fn names(&self, frame: &FramePatches, b: [f32; 4], noun: &str) -> (f32, Option<f32>) {
        let cover = coverage(frame.grid, b);
        let d = descriptor(cover.iter().enumerate().filter(|(_, c)| **c > 0.0).map(|(i, c)| (&frame.tokens[i * frame.dim..][..frame.dim], *c)), frame.dim);
        let (mut own, mut other) = (-1.0f32, None::<f32>);
        for (e, x) in self.examples.iter().zip(&self.descriptors).chain(self.background.iter().map(|e| (e, &e.patches[0]))) {
            let s = dot(&d, x);
            if e.is(noun) {
                own = own.max(s);
            } else {
                other = Some(other.map_or(s, |o| o.max(s)));
            }
        }
        (own, other)
    }

    /// How the frame's patches light up for `noun`, and for its rivals.
    pub fn map(&self, frame: &FramePatches, noun: &str) -> NounMap {
        let n = frame.grid * frame.grid;
        let (mut similarity, mut rival) = (vec![-1.0f32; n], vec![0.0f32; n]);
        for e in &self.examples {
            let out = if e.is(noun) { &mut similarity } else { &mut rival };
            for (i, o) in out.iter_mut().enumerate() {
                let t = &frame.tokens[i * frame.dim..][..frame.dim];
                for p in &e.patches {
                    *o = o.max(dot(t, p));
                }
            }
        }
        NounMap { grid: frame.grid, similarity, rival }
    }
}

/// How a box fits a noun's map.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fit {
    /// Σ coverage × (similarity − FLOOR) over the box's patches.
    pub fit: f32,
    /// The mean similarity of the patches it covers.
    pub mean: f32,
    /// The mean margin over the rival nouns of the patches it covers.
    pub margin: f32,
}

impl NounMap {
    /// Takes in another bank's map of the same frame and noun: the best of both.
    pub fn join(&mut self, other: &NounMap) {
        self.similarity.iter_mut().zip(&other.similarity).for_each(|(a, b)| *a = a.max(*b));
        self.rival.iter_mut().zip(&other.rival).for_each(|(a, b)| *a = a.max(*b));
    }

    /// The fit of a box (fractions of the frame).
    pub fn fit(&self, b: [f32; 4]) -> Fit {
        let cover = coverage(self.grid, b);
        let total: f32 = cover.iter().sum::<f32>().max(1e-6);
        let fit = cover.iter().zip(&self.similarity).map(|(c, s)| c * (s - FLOOR)).sum();
        let mean = cover.iter().zip(&self.similarity).map(|(c, s)| c * s).sum::<f32>() / total;
        let margin = cover.iter().zip(self.similarity.iter().zip(&self.rival)).map(|(c, (s, r))| c * (s - r)).sum::<f32>() / total;
        Fit { fit, mean, margin }
    }

    /// Boxes (fractions of the frame) around each 4-connected region of patches at or above
    /// FLOOR: proposals for objects the detector has no box for.
    pub fn regions(&self) -> Vec<[f32; 4]> {
        let g = self.grid;
        let mut seen = vec![false; g * g];
        let mut out = Vec::new();
        for start in 0..g * g {
            if seen[start] || self.similarity[start] < FLOOR {
                continue;
            }
            let (mut stack, mut b) = (vec![start], [g, g, 0, 0]);
            seen[start] = true;
            while let Some(i) = stack.pop() {
                let (r, c) = (i / g, i % g);
                b = [b[0].min(c), b[1].min(r), b[2].max(c + 1), b[3].max(r + 1)];
                let mut near = Vec::with_capacity(4);
                if r > 0 {
                    near.push(i - g);
                }
                if r + 1 < g {
                    near.push(i + g);
                }
                if c > 0 {
                    near.push(i - 1);
                }
                if c + 1 < g {
                    near.push(i + 1);
                }
                for j in near {
                    if !seen[j] && self.similarity[j] >= FLOOR {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
            out.push(b.map(|v| v as f32 / g as f32));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 4×4 frame of 2-d tokens: "lemon" patches point one way, the rest another.
    fn frame(lemon: &[usize]) -> PatchTokens {
        let tokens = (0..16).flat_map(|i| if lemon.contains(&i) { [1.0, 0.0] } else { [0.0, 1.0] }).collect();
        PatchTokens { grid: 4, dim: 2, tokens }
    }

    fn bank() -> Bank {
        Bank::new(vec![0.0, 0.0], Vec::new())
    }

    #[test]
    fn a_taught_object_lights_up_where_the_same_kind_is_on_another_frame() {
        let mut b = bank();
        // Taught from the top-left 2×2 patches of one frame.
        b.add(&b.frame(&frame(&[0, 1, 4, 5])), [0.0, 0.0, 0.5, 0.5], "lemon", "cap-1");
        assert_eq!(b.knows(&["yellow".into(), "lemon".into()]), Some("lemon".into()));
        assert_eq!(b.knows(&["lime".into()]), None);
        // On another frame the lemon is bottom-right.
        let m = b.map(&b.frame(&frame(&[10, 11, 14, 15])), "lemon");
        assert_eq!(m.regions(), vec![[0.5, 0.5, 1.0, 1.0]]);
        let right = m.fit([0.5, 0.5, 1.0, 1.0]);
        // A box too large takes in patches that do not match; one too small leaves matches out.
        assert!(right.fit > m.fit([0.0, 0.0, 1.0, 1.0]).fit && right.fit > m.fit([0.75, 0.75, 1.0, 1.0]).fit);
        assert!((right.mean - 1.0).abs() < 1e-6);
    }

    #[test]
    fn a_patch_another_noun_matches_better_has_a_negative_margin() {
        let mut b = bank();
        let f = frame(&[0]);
        b.add(&b.frame(&f), [0.0, 0.0, 0.25, 0.25], "lemon", "cap-1");
        b.add(&b.frame(&f), [0.75, 0.75, 1.0, 1.0], "wall", "cap-2");
        let m = b.map(&b.frame(&f), "lemon");
        assert!(m.fit([0.0, 0.0, 0.25, 0.25]).margin > 0.9 && m.fit([0.5, 0.5, 1.0, 1.0]).margin < -0.9);
        // Forgetting a capture removes what it taught.
        assert!(b.forget("cap-1") && b.knows(&["lemon".into()]).is_none());
    }

    #[test]
    fn a_bank_survives_a_save_and_a_load() {
        let dir = tempfile::tempdir().unwrap();
        let mut b = bank();
        b.add(&b.frame(&frame(&[5])), [0.25, 0.25, 0.5, 0.5], "road sign", "cap-7");
        let path = dir.path().join("bank.json");
        b.save(&path).unwrap();
        let back = Bank::load(&path).unwrap();
        assert_eq!(back.examples(), b.examples());
        std::fs::write(&path, r#"{"format":"zsg-bank","format_version":1,"dim":3,"mean_token":[0,0],"examples":[]}"#).unwrap();
        assert!(Bank::load(&path).is_err());
    }

    #[test]
    fn with_one_noun_taught_a_box_is_named_against_the_background_too() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bank.json");
        // The background: a wall (the non-lemon patches' direction) and a lemon cut-out; lengths need not be 1.
        let file = r#"{"format":"zsg-bank","format_version":1,"dim":2,"mean_token":[0,0],"examples":[],
            "background":[{"noun":"","source":"wallpaper:w.jpg","patches":[[0,3]]},{"noun":"lemon","source":"cut-out","patches":[[2,0]]}]}"#;
        std::fs::write(&path, file).unwrap();
        let mut b = Bank::load(&path).unwrap();
        let f = b.frame(&frame(&[0, 1, 4, 5]));
        b.add(&f, [0.0, 0.0, 0.5, 0.5], "lemon", "cap-1");
        // The lemon's box: like the taught lemon, unlike the wall (the lemon cut-out is no rival of "lemon").
        let (own, other) = b.names(&f, [0.0, 0.0, 0.5, 0.5], "lemon");
        assert!((own - 1.0).abs() < 1e-5 && other.is_some_and(|o| o.abs() < 1e-5), "{own} {other:?}");
        // A box on the wall: as like the background as a box can be, though no other noun is taught.
        let (own, other) = b.names(&f, [0.5, 0.5, 1.0, 1.0], "lemon");
        assert!(own < 1e-5 && other.is_some_and(|o| (o - 1.0).abs() < 1e-5), "{own} {other:?}");
        // A taught bank keeps its background through a save and a load; one that is not one descriptor is refused.
        b.save(&path).unwrap();
        assert_eq!(Bank::load(&path).unwrap().names(&f, [0.5, 0.5, 1.0, 1.0], "lemon").1, other);
        std::fs::write(&path, file.replace("[[0,3]]", "[[0,3],[1,0]]")).unwrap();
        assert!(Bank::load(&path).is_err());
    }
}
