//! The one seeded random number generator of Lunar Lab.
//!
//! Everything random (terrain, initial push, engine dispersion, random actions, agents' exploration
//! and minibatch order) draws from this type, so a seed fixes a whole run. It uses only integer
//! arithmetic plus IEEE-exact float operations (and `libm` for the transcendental functions), so the
//! same seed gives the same numbers natively and in wasm32.
//!
//! The generator is xoshiro256++ (Blackman & Vigna); its 256-bit state is filled from the 64-bit
//! seed with SplitMix64, as its authors recommend, so nearby seeds give unrelated streams.

use serde::{Deserialize, Serialize};

/// A small, fast, seedable, platform-independent pseudo-random generator (xoshiro256++).
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Rng {
    state: [u64; 4],
}

/// One SplitMix64 step: used to expand seeds, never as the main stream.
fn splitmix64(x: &mut u64) -> u64 {
    *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl Rng {
    /// A generator whose whole stream is determined by `seed`.
    pub fn new(seed: u64) -> Self {
        let mut x = seed;
        let state = [
            splitmix64(&mut x),
            splitmix64(&mut x),
            splitmix64(&mut x),
            splitmix64(&mut x),
        ];
        // SplitMix64 is a bijection of its counter, so four consecutive outputs are never all
        // zero (the one state xoshiro cannot leave).
        Self { state }
    }

    /// The next 64 uniformly distributed bits.
    pub fn next_u64(&mut self) -> u64 {
        let s = &mut self.state;
        let result = s[0].wrapping_add(s[3]).rotate_left(23).wrapping_add(s[0]);
        let t = s[1] << 17;
        s[2] ^= s[0];
        s[3] ^= s[1];
        s[1] ^= s[2];
        s[0] ^= s[3];
        s[2] ^= t;
        s[3] = s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1) with 53 random bits (every value is exactly representable).
    pub fn unit_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [0, 1) with 24 random bits.
    pub fn unit_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 * (1.0 / (1u32 << 24) as f32)
    }

    /// Uniform in [lo, hi), like numpy's `Generator.uniform(lo, hi)`.
    pub fn uniform_f64(&mut self, lo: f64, hi: f64) -> f64 {
        let x = lo + (hi - lo) * self.unit_f64();
        // Rounding can land exactly on `hi`; keep the interval half-open as documented.
        if x >= hi && hi > lo { hi.next_down() } else { x }
    }

    /// Uniform in [lo, hi) in single precision.
    pub fn uniform_f32(&mut self, lo: f32, hi: f32) -> f32 {
        let x = lo + (hi - lo) * self.unit_f32();
        if x >= hi && hi > lo { hi.next_down() } else { x }
    }

    /// Uniform integer in [0, n), without modulo bias (Lemire's multiply-and-reject method).
    /// `n = 0` returns 0 rather than panicking, so callers with an empty range get a harmless value.
    pub fn below(&mut self, n: u64) -> u64 {
        if n == 0 {
            return 0;
        }
        let threshold = n.wrapping_neg() % n;
        loop {
            let wide = (self.next_u64() as u128) * (n as u128);
            if (wide as u64) >= threshold {
                return (wide >> 64) as u64;
            }
        }
    }

    /// Uniform integer in [lo, hi) (numpy's `integers(lo, hi)`); returns `lo` for an empty range.
    pub fn range_i64(&mut self, lo: i64, hi: i64) -> i64 {
        if hi <= lo {
            return lo;
        }
        let span = hi.wrapping_sub(lo) as u64;
        lo.wrapping_add(self.below(span) as i64)
    }

    /// A standard normal sample (Box–Muller; `libm` keeps it identical across platforms).
    pub fn normal_f32(&mut self) -> f32 {
        // 1 - u lies in (0, 1], so the logarithm is finite.
        let u1 = 1.0 - self.unit_f64();
        let u2 = self.unit_f64();
        let radius = libm::sqrt(-2.0 * libm::log(u1));
        (radius * libm::cos(core::f64::consts::TAU * u2)) as f32
    }

    /// A new generator with a stream independent of this one's continuation; advances `self`.
    pub fn split(&mut self) -> Rng {
        // Re-expanding a drawn word through SplitMix64 decorrelates the child from the parent.
        Rng::new(self.next_u64() ^ 0x6A09_E667_F3BC_C908)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_different_seeds_differ() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        let mut c = Rng::new(8);
        let xs: Vec<u64> = (0..8).map(|_| a.next_u64()).collect();
        let ys: Vec<u64> = (0..8).map(|_| b.next_u64()).collect();
        let zs: Vec<u64> = (0..8).map(|_| c.next_u64()).collect();
        assert_eq!(xs, ys);
        assert_ne!(xs, zs);
    }

    #[test]
    fn ranges_are_respected() {
        let mut rng = Rng::new(1);
        for _ in 0..10_000 {
            let u = rng.uniform_f64(-1.0, 1.0);
            assert!((-1.0..1.0).contains(&u));
            let f = rng.uniform_f32(2.0, 3.0);
            assert!((2.0..3.0).contains(&f));
            assert!(rng.below(5) < 5);
            let k = rng.range_i64(-9999, 9999);
            assert!((-9999..9999).contains(&k));
            assert!(rng.normal_f32().is_finite());
        }
    }
}
