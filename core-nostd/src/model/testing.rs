//! Test helpers of the crate's unit tests (compiled for tests only): reproducible parameter values.

/// `n` values in [−scale/2, scale/2) from a xorshift32 sequence started at `seed` (non-zero).
pub(crate) fn xorshift_values(n: usize, seed: u32, scale: f32) -> std::vec::Vec<f32> {
    let mut s = seed;
    (0..n)
        .map(|_| {
            s ^= s << 13;
            s ^= s >> 17;
            s ^= s << 5;
            scale * ((s >> 8) as f32 / (1u32 << 24) as f32 - 0.5)
        })
        .collect()
}

/// [`xorshift_values`] as little-endian bytes (an image's layout), after `offset` zero bytes.
pub(crate) fn xorshift_bytes(n: usize, seed: u32, scale: f32, offset: usize) -> std::vec::Vec<u8> {
    let mut out = std::vec![0u8; offset];
    for v in xorshift_values(n, seed, scale) {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}
