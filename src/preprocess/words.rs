//! Tokenizer and frozen word vectors, identical to `training/zsg_train/words.py`: tokens are the
//! maximal runs of alphanumeric characters of the lower-cased text; vectors are the bundle's
//! frequency-ordered GloVe subset, stored as float16 or as 8-bit integers with a float16 scale
//! per word; unknown words embed to zeros and are reported.

use std::collections::HashMap;
use std::path::Path;

pub use crate::model::manifest::VectorStorage;

/// Splits a phrase into tokens.
pub fn tokenize(text: &str) -> Vec<String> {
    text.to_lowercase().split(|c: char| !c.is_alphanumeric()).filter(|t| !t.is_empty()).map(str::to_string).collect()
}

/// The bundle's word list with one vector per word.
pub struct WordVectors {
    /// Word → row.
    index: HashMap<String, usize>,
    /// Row-major vectors, `dim` floats per word.
    vectors: Vec<f32>,
    /// Vector dimension.
    pub dim: usize,
}

/// Why word vectors could not be loaded.
#[derive(Debug, thiserror::Error)]
#[allow(missing_docs)] // each variant's message names its fields
pub enum WordsError {
    /// A file is missing or unreadable.
    #[error("cannot read {path}: {source}")]
    Io { path: String, source: std::io::Error },
    /// Word list and vector file disagree.
    #[error("{vectors} holds {bytes} bytes, but {words} words × {dim} dims stored as {dtype} need {need}: are vocab and vectors from the same bundle?")]
    SizeMismatch { vectors: String, bytes: usize, words: usize, dim: usize, dtype: &'static str, need: usize },
    /// The manifest's word count disagrees with the files.
    #[error("the manifest says {manifest} words but {file} holds {found}")]
    CountMismatch { manifest: usize, found: usize, file: String },
}

/// Storage layout of the word vectors, as the manifest's `words.dtype` names it.
trait Layout {
    fn bytes_per_word(self, dim: usize) -> usize;
    fn decode(self, raw: &[u8], dim: usize) -> Vec<f32>;
}

impl Layout for VectorStorage {
    fn bytes_per_word(self, dim: usize) -> usize {
        match self {
            Self::F16 => 2 * dim,
            Self::I8 => 2 + dim,
        }
    }

    /// The float32 values, computed as the training side computes them.
    fn decode(self, raw: &[u8], dim: usize) -> Vec<f32> {
        let f16 = |b: &[u8]| half::f16::from_le_bytes([b[0], b[1]]).to_f32();
        match self {
            Self::F16 => raw.chunks_exact(2).map(f16).collect(),
            Self::I8 => raw
                .chunks_exact(2 + dim)
                .flat_map(|row| {
                    let scale = f16(&row[..2]);
                    row[2..].iter().map(move |&b| b as i8 as f32 * scale)
                })
                .collect(),
        }
    }
}

impl WordVectors {
    /// Loads `vocab` (one word per line) and `vectors` (words × dim, stored as `storage` says).
    pub fn load(vocab: &Path, vectors: &Path, dim: usize, storage: VectorStorage) -> Result<Self, WordsError> {
        let read = |p: &Path| std::fs::read(p).map_err(|source| WordsError::Io { path: p.display().to_string(), source });
        let text = String::from_utf8_lossy(&read(vocab)?).into_owned();
        let words: Vec<&str> = text.lines().collect();
        let raw = read(vectors)?;
        let need = words.len() * storage.bytes_per_word(dim);
        if raw.len() != need {
            return Err(WordsError::SizeMismatch { vectors: vectors.display().to_string(), bytes: raw.len(), words: words.len(), dim, dtype: storage.name(), need });
        }
        let vectors = storage.decode(&raw, dim);
        let mut index = HashMap::with_capacity(words.len());
        for (i, w) in words.iter().enumerate() {
            // First occurrence wins, in both implementations.
            index.entry((*w).to_string()).or_insert(i);
        }
        Ok(Self { index, vectors, dim })
    }

    /// A word list made in memory (tests of the stages that read word vectors).
    #[cfg(test)]
    pub(crate) fn from_words(words: &[(&str, Vec<f32>)]) -> Self {
        let dim = words.first().map_or(1, |w| w.1.len());
        Self { index: words.iter().enumerate().map(|(i, w)| (w.0.to_string(), i)).collect(), vectors: words.iter().flat_map(|w| w.1.clone()).collect(), dim }
    }

    /// Number of words.
    pub fn len(&self) -> usize {
        self.vectors.len() / self.dim.max(1)
    }

    /// Whether the list is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Row of a word, if known.
    pub fn lookup(&self, word: &str) -> Option<usize> {
        self.index.get(word).copied()
    }

    /// A word's vector, if known.
    pub fn vector(&self, word: &str) -> Option<&[f32]> {
        self.lookup(word).map(|i| &self.vectors[i * self.dim..][..self.dim])
    }

    /// Vectors of `tokens` (`tokens.len()`×dim, zeros for unknown words) and the unknown words.
    pub fn embed(&self, tokens: &[String]) -> (Vec<f32>, Vec<String>) {
        let mut out = vec![0f32; tokens.len() * self.dim];
        let mut unknown = Vec::new();
        for (t, tok) in tokens.iter().enumerate() {
            match self.lookup(tok) {
                Some(i) => out[t * self.dim..][..self.dim].copy_from_slice(&self.vectors[i * self.dim..][..self.dim]),
                None => unknown.push(tok.clone()),
            }
        }
        (out, unknown)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn eight_bit_vectors_are_each_byte_times_its_words_scale() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("vocab.txt"), "mug\nbowl\n").unwrap();
        let mut raw = Vec::new();
        for (scale, bytes) in [(0.5f32, [2i8, -4, 127]), (0.25, [-127, 0, 1])] {
            raw.extend(half::f16::from_f32(scale).to_le_bytes());
            raw.extend(bytes.map(|b| b as u8));
        }
        std::fs::write(dir.path().join("vectors.i8"), &raw).unwrap();
        let w = WordVectors::load(&dir.path().join("vocab.txt"), &dir.path().join("vectors.i8"), 3, VectorStorage::I8).unwrap();
        let (v, unknown) = w.embed(&["bowl".into(), "mug".into(), "cup".into()]);
        assert_eq!(v, vec![-31.75, 0.0, 0.25, 1.0, -2.0, 63.5, 0.0, 0.0, 0.0]);
        assert_eq!(unknown, vec!["cup".to_string()]);
        // The same bytes read as float16 are the wrong size, and the error says what was expected.
        let err = WordVectors::load(&dir.path().join("vocab.txt"), &dir.path().join("vectors.i8"), 3, VectorStorage::F16).err().unwrap();
        assert!(err.to_string().contains("stored as f16 need 12"), "{err}");
    }

    #[test]
    fn shared_tokenizer_cases_match() {
        let cases: Vec<serde_json::Value> = serde_json::from_str(include_str!("../../tests/data/tokenizer_cases.json")).unwrap();
        assert!(cases.len() >= 10);
        for c in cases {
            let text = c["text"].as_str().unwrap();
            let want: Vec<String> = c["tokens"].as_array().unwrap().iter().map(|t| t.as_str().unwrap().to_string()).collect();
            assert_eq!(tokenize(text), want, "{text:?}");
        }
    }
}
