//! The one small deterministic random number generator of rhands: SplitMix64 (Steele, Lea and
//! Flood 2014), a 64-bit state advanced by a Weyl sequence and mixed. Reproducible for a seed on
//! any machine and thread count; its whole state is one `u64`, so checkpoints can save it.

/// SplitMix64.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    /// A generator whose state is `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    /// An independent stream `stream` of `seed` (e.g. one per pixel).
    pub fn stream(seed: u64, stream: u64) -> Self {
        let mut r = SplitMix64(seed ^ stream.wrapping_mul(0xD1B5_4A32_D192_ED03));
        r.next_u64();
        r
    }

    /// The state (restore with [`SplitMix64::new`]).
    pub fn state(&self) -> u64 {
        self.0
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

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.next_f32()
    }

    /// Uniform integer in [0, n) (n ≥ 1), unbiased by rejection.
    pub fn below(&mut self, n: u64) -> u64 {
        let n = n.max(1);
        let zone = u64::MAX - u64::MAX % n;
        loop {
            let x = self.next_u64();
            if x < zone {
                return x % n;
            }
        }
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f32 {
        let u1 = self.next_f32().max(1e-7);
        let u2 = self.next_f32();
        (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_reproducible_uniform_and_distinct() {
        let draw = |mut r: SplitMix64| -> Vec<f32> { (0..2000).map(|_| r.next_f32()).collect() };
        let a = draw(SplitMix64::stream(7, 3));
        assert_eq!(a, draw(SplitMix64::stream(7, 3)));
        assert_ne!(a, draw(SplitMix64::stream(7, 4)));
        let mean = a.iter().sum::<f32>() / a.len() as f32;
        assert!((mean - 0.5).abs() < 0.03 && a.iter().all(|v| (0.0..1.0).contains(v)), "{mean}");
        let mut r = SplitMix64::new(11);
        let n: Vec<f32> = (0..4000).map(|_| r.normal()).collect();
        let m = n.iter().sum::<f32>() / 4000.0;
        let var = n.iter().map(|x| (x - m) * (x - m)).sum::<f32>() / 4000.0;
        assert!(m.abs() < 0.06 && (var - 1.0).abs() < 0.08, "{m} {var}");
        let mut r = SplitMix64::new(5);
        let s = r.state();
        let x = r.next_u64();
        assert_eq!(SplitMix64::new(s).next_u64(), x);
    }
}
