//! zsg-serve: point at an object with words. A ZSGNet visual-grounding model behind a
//! real-time server, plus the synthetic RGB-D data it is trained and tested on.
//!
//! Data flows one way: `api` → `input` → `grounding` (`preprocess` → `batcher` → `model` →
//! `geometry`). `api` decodes a request's uploads with `input` and hands the frames to the
//! grounding core, which knows nothing of HTTP; `zsg ground` calls the same core.
//!
//! The rule, kept by `tests/integration/layering.rs`: a module uses only modules below it, never one beside
//! or above it. From the top: `server` (assembles and runs everything) → `listen` → `api` →
//! `fleet` (replicas sharing captures and bundles through PostgreSQL) → `finetune`, `evaluate` →
//! `models` (bundles in service, the hot swap) → `bundle` (loads a model directory) →
//! `grounding`, `synth` (the renderer, a tool beside the core), `capture` (the fine-tuning
//! samples) → `input`, `compose` (the composed route for photographs) → `preprocess` → `batcher` → `model` → `dataset`, `geometry` → the leaves
//! every layer may use: `camera`, `frame`, `hash`, `metrics`, `progress`, `shutdown`, `config`,
//! `connection`, `priority`, `allocator`. Beside them all, `remote` (`zsg finetune`) only speaks HTTP to a
//! running server.

pub mod allocator;
pub mod api;
pub mod batcher;
pub mod bundle;
pub mod camera;
pub mod capture;
pub mod compose;
pub mod config;
pub mod connection;
pub mod dataset;
pub mod evaluate;
pub mod finetune;
pub mod fleet;
pub mod frame;
#[cfg(test)]
mod fuzz;
pub mod geometry;
pub mod grounding;
pub mod hash;
pub mod input;
pub mod listen;
pub mod metrics;
pub mod model;
pub mod models;
pub mod preprocess;
pub(crate) mod priority;
pub mod progress;
pub mod remote;
pub mod server;
pub mod shutdown;
pub mod synth;
