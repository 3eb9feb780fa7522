//! A small, well-mixed integer hash shared by the renderer's noise and the geometry's RANSAC
//! sampling: both want randomness that is a pure function of their inputs (deterministic,
//! parallel-safe) without a random-number generator's state.

/// A fast, well-mixed 32-bit hash (lowbias32).
pub fn hash32(mut x: u32) -> u32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^= x >> 16;
    x
}
