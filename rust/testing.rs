//! Helpers shared by the unit tests.

/// A deterministic xorshift64 stream: test inputs without a dependency.
pub fn xorshift(seed: u64, len: usize) -> Vec<u64> {
    let mut x = seed;
    (0..len)
        .map(|_| {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            x
        })
        .collect()
}
