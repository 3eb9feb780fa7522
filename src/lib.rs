//! zsg-serve: point at an object with words. A ZSGNet visual-grounding model behind a
//! real-time server, plus the synthetic RGB-D data it is trained and tested on.

pub mod dataset;
pub mod synth;
