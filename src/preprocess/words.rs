//! Tokenizer and frozen word vectors, identical to `training/zsg_train/words.py`: tokens are the
//! maximal runs of alphanumeric characters of the lower-cased text; vectors are the bundle's
//! frequency-ordered GloVe subset (float16); unknown words embed to zeros and are reported.

use std::collections::HashMap;
use std::path::Path;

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
pub enum WordsError {
    /// A file is missing or unreadable.
    #[error("cannot read {path}: {source}")]
    Io { path: String, source: std::io::Error },
    /// Word list and vector file disagree.
    #[error("{vectors} holds {bytes} bytes, but {words} words × {dim} dims of float16 need {need}")]
    SizeMismatch { vectors: String, bytes: usize, words: usize, dim: usize, need: usize },
}

impl WordVectors {
    /// Loads `vocab` (one word per line) and `vectors` (little-endian f16, words × dim).
    pub fn load(vocab: &Path, vectors: &Path, dim: usize) -> Result<Self, WordsError> {
        let read = |p: &Path| std::fs::read(p).map_err(|source| WordsError::Io { path: p.display().to_string(), source });
        let text = String::from_utf8_lossy(&read(vocab)?).into_owned();
        let words: Vec<&str> = text.lines().collect();
        let raw = read(vectors)?;
        let need = words.len() * dim * 2;
        if raw.len() != need {
            return Err(WordsError::SizeMismatch { vectors: vectors.display().to_string(), bytes: raw.len(), words: words.len(), dim, need });
        }
        let vectors = raw.chunks_exact(2).map(|b| half::f16::from_le_bytes([b[0], b[1]]).to_f32()).collect();
        let mut index = HashMap::with_capacity(words.len());
        for (i, w) in words.iter().enumerate() {
            // First occurrence wins, in both implementations.
            index.entry((*w).to_string()).or_insert(i);
        }
        Ok(Self { index, vectors, dim })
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
