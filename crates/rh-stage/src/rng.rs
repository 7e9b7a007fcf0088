//! A tiny deterministic random number generator (SplitMix64) for pixel jitter, so renders are
//! reproducible for a seed on any machine and any thread count.

/// SplitMix64 (Steele et al. 2014): a 64-bit state advanced by a Weyl sequence and mixed.
#[derive(Clone, Debug)]
pub struct Rng(u64);

impl Rng {
    /// A generator for stream `stream` of `seed` (e.g. one per pixel).
    pub fn new(seed: u64, stream: u64) -> Rng {
        let mut r = Rng(seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03));
        r.next_u64();
        r
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_uniform_and_distinct() {
        let a: Vec<f32> = (0..1000).scan(Rng::new(7, 3), |r, _| Some(r.next_f32())).collect();
        let b: Vec<f32> = (0..1000).scan(Rng::new(7, 3), |r, _| Some(r.next_f32())).collect();
        let c: Vec<f32> = (0..1000).scan(Rng::new(7, 4), |r, _| Some(r.next_f32())).collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
        let mean = a.iter().sum::<f32>() / 1000.0;
        assert!((mean - 0.5).abs() < 0.03 && a.iter().all(|v| (0.0..1.0).contains(v)), "{mean}");
    }
}
