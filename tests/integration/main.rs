//! Every integration test in one binary: the suites below are modules of one crate, so the
//! test command links the library into one test executable instead of one per suite (each link
//! of the whole release build costs seconds of a two-core machine's time). Each module says what
//! it tests; `common` starts servers and makes frames for them.
#![allow(clippy::unwrap_used)] // a failed unwrap in a test is a failure, as it should be

mod capture;
mod clahe_opencv;
mod cli;
mod common;
mod depth;
mod finetune;
mod geometry;
mod http;
mod layering;
mod orientation;
mod reload;
mod routes;
mod synth;
