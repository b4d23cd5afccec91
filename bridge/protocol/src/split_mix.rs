//! SplitMix64: the one small, seeded, reproducible generator of the house (modelled bit errors,
//! injected faults, drawn latencies), so a seed means the same thing everywhere.

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1) with 53 bits.
    pub fn next_unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Two independent standard normal draws: Box–Muller on two uniforms (1 − u keeps the
    /// logarithm's argument in (0, 1]).
    pub fn next_gaussian_pair(&mut self) -> (f64, f64) {
        let (u, v) = (1.0 - self.next_unit(), self.next_unit());
        let (r, a) = ((-2.0 * u.ln()).sqrt(), std::f64::consts::TAU * v);
        (r * a.cos(), r * a.sin())
    }

    /// True with probability `p` (never when `p` is 0).
    pub fn chance(&mut self, p: f64) -> bool {
        p > 0.0 && self.next_unit() <= p
    }
}
