//! The tests' one source of pseudo-random numbers: the engine has no random generator (a run's
//! randomness is the packing's, in drumrheo-run), and a test scene must not depend on one.

/// Uniform numbers in [0, 1) from Knuth's 64-bit LCG (top 53 bits), reproducible from `seed`.
pub(crate) fn uniform(seed: u64) -> impl FnMut() -> f64 {
    let mut state = seed;
    move || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (state >> 11) as f64 / (1u64 << 53) as f64
    }
}
