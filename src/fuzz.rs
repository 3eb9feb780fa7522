//! Shared pieces of the random-input tests (`input::fuzz`, `api::ws::fuzz`, the manifest's):
//! how many cases a property sees, and random damage to a valid file. `PROPTEST_CASES` sets the
//! cases (a longer run: `PROPTEST_CASES=100000 cargo test --release fuzz`); a failing input is
//! written to `proptest-regressions/` and replayed first from then on, so a crasher found once
//! stays a test.

use proptest::prelude::*;

/// Cases per property: `PROPTEST_CASES` when set, else enough for a few seconds in CI.
pub(crate) fn config() -> ProptestConfig {
    let mut c = ProptestConfig::default();
    if std::env::var_os("PROPTEST_CASES").is_none() {
        c.cases = 4096;
    }
    c
}

/// Damage to a valid file: (position, byte, kind) with kind 0 overwrite, 1 cut, 2 insert.
pub(crate) fn damage() -> impl Strategy<Value = Vec<(usize, u8, u8)>> {
    prop::collection::vec((any::<usize>(), any::<u8>(), 0u8..3), 0..6)
}

/// `bytes` with `edits` applied in order.
pub(crate) fn damaged(mut bytes: Vec<u8>, edits: &[(usize, u8, u8)]) -> Vec<u8> {
    for &(at, byte, kind) in edits {
        if bytes.is_empty() {
            break;
        }
        let at = at % bytes.len();
        match kind {
            0 => bytes[at] = byte,
            1 => bytes.truncate(at),
            _ => bytes.insert(at, byte),
        }
    }
    bytes
}
