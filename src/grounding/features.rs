//! The features of recent frames: the detector's maps, the trunk's tokens and the classifier's
//! names of the strongest boxes, by the frame's
//! pixels. A second phrase on the same frame (several queries in one request, a stream whose
//! phrase changes while its camera shows the same image, or a client that asks again) reuses
//! them instead of running the detector and the trunk again. Bounded to a few frames: the
//! features of one are a few megabytes.

use std::collections::VecDeque;
use std::hash::Hasher;
use std::sync::{Arc, Mutex};

use crate::frame::RgbFrame;
use crate::model::classifier::ClassifiedBoxes;
use crate::model::detector::DetectorMaps;
use crate::model::trunk::PatchTokens;

/// Frames whose features are kept.
const FRAMES: usize = 4;

/// Which frame, for which model.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct FrameKey {
    /// The model that computed the features (a swapped bundle computes its own).
    model: String,
    /// The frame's size.
    size: (u32, u32),
    /// A 64-bit hash of its pixels.
    hash: u64,
}

impl FrameKey {
    /// The key of `frame` for `model` (hashing its pixels: run it off the async runtime).
    pub(crate) fn of(model: &str, frame: &RgbFrame) -> Self {
        let mut h = std::collections::hash_map::DefaultHasher::new();
        h.write(&frame.pixels);
        Self { model: model.to_string(), size: (frame.width, frame.height), hash: h.finish() }
    }
}

/// What is known of a frame.
#[derive(Clone, Default)]
pub(crate) struct Features {
    /// The detector's maps, once run.
    pub maps: Option<Arc<DetectorMaps>>,
    /// The trunk's tokens, once run.
    pub tokens: Option<Arc<PatchTokens>>,
    /// The strongest boxes as the classifier named them, once run.
    pub classes: Option<Arc<ClassifiedBoxes>>,
}

/// The features of the last few frames, newest last.
#[derive(Default)]
pub(crate) struct FeatureCache {
    /// (frame, features), oldest first.
    frames: Mutex<VecDeque<(FrameKey, Features)>>,
}

impl FeatureCache {
    /// What is known of the frame.
    pub(crate) fn get(&self, key: &FrameKey) -> Features {
        let frames = self.frames.lock().unwrap_or_else(|e| e.into_inner());
        frames.iter().find(|(k, _)| k == key).map(|(_, f)| f.clone()).unwrap_or_default()
    }

    /// Adds what was learned of the frame to what is known, making it the newest.
    pub(crate) fn put(&self, key: FrameKey, new: Features) {
        let mut frames = self.frames.lock().unwrap_or_else(|e| e.into_inner());
        let old = frames.iter().position(|(k, _)| *k == key).and_then(|i| frames.remove(i)).map(|(_, f)| f).unwrap_or_default();
        frames.push_back((key, Features { maps: new.maps.or(old.maps), tokens: new.tokens.or(old.tokens), classes: new.classes.or(old.classes) }));
        while frames.len() > FRAMES {
            frames.pop_front();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame(v: u8) -> RgbFrame {
        RgbFrame { pixels: vec![v; 3 * 4 * 2], width: 4, height: 2, orientation: 1, transparent: false }
    }

    fn tokens() -> Arc<PatchTokens> {
        Arc::new(PatchTokens { grid: 1, dim: 1, tokens: vec![1.0] })
    }

    #[test]
    fn the_same_pixels_find_their_features_and_other_pixels_or_another_model_do_not() {
        let cache = FeatureCache::default();
        cache.put(FrameKey::of("m", &frame(1)), Features { maps: None, tokens: Some(tokens()), classes: None });
        assert!(cache.get(&FrameKey::of("m", &frame(1))).tokens.is_some());
        assert!(cache.get(&FrameKey::of("m", &frame(2))).tokens.is_none());
        assert!(cache.get(&FrameKey::of("other", &frame(1))).tokens.is_none());
    }

    #[test]
    fn only_the_newest_frames_are_kept() {
        let cache = FeatureCache::default();
        for v in 0..=FRAMES as u8 {
            cache.put(FrameKey::of("m", &frame(v)), Features { maps: None, tokens: Some(tokens()), classes: None });
        }
        assert!(cache.get(&FrameKey::of("m", &frame(0))).tokens.is_none());
        assert!(cache.get(&FrameKey::of("m", &frame(FRAMES as u8))).tokens.is_some());
    }
}
