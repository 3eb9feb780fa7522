//! zsg-serve: point at an object with words. A ZSGNet visual-grounding model behind a
//! real-time server, plus the synthetic RGB-D data it is trained and tested on.
//!
//! Data flows one way: `api` → `input` → `preprocess` → `batcher` → `model` (→ `geometry`).

pub mod api;
pub mod batcher;
pub mod bundle;
pub mod camera;
pub mod config;
pub mod dataset;
pub mod frame;
pub mod geometry;
pub mod grounding;
pub mod hash;
pub mod input;
pub mod metrics;
pub mod model;
pub mod preprocess;
pub mod progress;
pub mod server;
pub mod shutdown;
pub mod synth;
