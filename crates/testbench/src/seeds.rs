//! Random streams of a run, derived from the scenario seed and the run index alone, so run k
//! draws the same plant and the same sensor noise whatever the number of runs or threads.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The independent streams of one run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stream {
    /// The plant spread.
    Spread = 1,
    /// Position sensor noise.
    Position = 2,
    /// Upper coil current sensor noise.
    CurrentUpper = 3,
    /// Lower coil current sensor noise.
    CurrentLower = 4,
}

/// SplitMix64's finaliser: a bijective mix, so distinct inputs give distinct, unrelated seeds.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The seed of `stream` of run `run` under scenario seed `seed`.
pub fn seed(seed: u64, run: u64, stream: Stream) -> u64 {
    mix(mix(mix(seed) ^ run) ^ stream as u64)
}

/// A generator for `stream` of run `run`.
pub fn rng(scenario_seed: u64, run: u64, stream: Stream) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed(scenario_seed, run, stream))
}
