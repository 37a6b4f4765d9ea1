//! Seeds: the base seed of a campaign, the seed of each run, and generator states from them.
//! A run's seed depends only on (base, rpm, run), never on which worker computes it or in which
//! order, so that a campaign is reproducible on any cluster.

/// SplitMix64's finaliser: spreads every input bit over the output (seeds that differ in one
/// bit must give unrelated streams; the MCG generator ignores its state's lowest bit).
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A generator state from a seed (128 bits, all seed bits mixed in).
pub fn rng_from_seed(seed: u64) -> rand_pcg::Pcg64Mcg {
    let hi = mix64(seed) as u128;
    let lo = mix64(seed ^ 0x5851_F42D_4C95_7F2D) as u128;
    rand_pcg::Pcg64Mcg::new(hi << 64 | lo)
}

/// The seed of run `run` at `rpm`, from the campaign's base seed: independent of which worker
/// or in which order runs are computed (SplitMix64 finaliser over the three inputs).
pub fn run_seed(base: u64, rpm: f64, run: u32) -> u64 {
    mix64(mix64(mix64(base) ^ rpm.to_bits()) ^ run as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_seeds_differ() {
        let a = run_seed(1, 6.0, 0);
        assert_ne!(a, run_seed(1, 6.0, 1));
        assert_ne!(a, run_seed(1, 2.0, 0));
        assert_ne!(a, run_seed(2, 6.0, 0));
        assert_eq!(a, run_seed(1, 6.0, 0));
    }
}
