//! Counter-based random numbers.
//!
//! Every random number in dynibl is a pure function of `(seed, frame, pixel, particle,
//! dimension)`, so results do not depend on thread scheduling or tile order. The hash is plain
//! 32-bit integer arithmetic, and `shaders/rng.wgsl` is the same function in WGSL: the GPU
//! backend draws the same numbers bit for bit (`tests/gpu.rs` compares the two on the adapter,
//! and both against fixed known answers). The generator is the `pcg4d` hash of
//! Jarzynski & Olano, "Hash Functions for GPU Rendering", JCGT 9(3), 2020, applied twice: once to
//! the key to decorrelate neighbouring keys, once to the key's hash plus the dimension counter.

use glam::{UVec4, Vec2};

/// The `pcg4d` hash (Jarzynski & Olano 2020): four 32-bit lanes in, four well-mixed lanes out.
#[inline]
pub fn pcg4d(v: UVec4) -> UVec4 {
    let mut v = v * 1_664_525u32 + UVec4::splat(1_013_904_223u32);
    v.x = v.x.wrapping_add(v.y.wrapping_mul(v.w));
    v.y = v.y.wrapping_add(v.z.wrapping_mul(v.x));
    v.z = v.z.wrapping_add(v.x.wrapping_mul(v.y));
    v.w = v.w.wrapping_add(v.y.wrapping_mul(v.z));
    v ^= v >> 16;
    v.x = v.x.wrapping_add(v.y.wrapping_mul(v.w));
    v.y = v.y.wrapping_add(v.z.wrapping_mul(v.x));
    v.z = v.z.wrapping_add(v.x.wrapping_mul(v.y));
    v.w = v.w.wrapping_add(v.y.wrapping_mul(v.z));
    v
}

/// Maps 32 random bits to a float in `[0, 1)` with 24 bits of precision.
#[inline]
pub fn u32_to_unit_f32(x: u32) -> f32 {
    (x >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// A stream of uniform random numbers for one `(seed, frame, pixel, particle)` key. Each call
/// draws the next dimension; four 32-bit values come out of each hash, so consecutive
/// dimensions share one hash evaluation.
#[derive(Clone, Debug)]
pub struct SampleRng {
    key: UVec4,
    dimension: u32,
}

impl SampleRng {
    /// The stream for one key. `pixel` is the linear index of the shading point and `particle`
    /// the index of the sample or particle at it.
    #[inline]
    pub fn new(seed: u32, frame: u32, pixel: u32, particle: u32) -> Self {
        SampleRng {
            key: pcg4d(UVec4::new(seed, frame, pixel, particle)),
            dimension: 0,
        }
    }

    /// The stream positioned at `dimension` (same values as calling [`Self::next_u32`] that
    /// many times on a fresh stream, up to the grouping in fours).
    #[inline]
    pub fn at_dimension(mut self, dimension: u32) -> Self {
        self.dimension = dimension;
        self
    }

    /// The dimension the next draw will use.
    pub fn dimension(&self) -> u32 {
        self.dimension
    }

    /// The next 32 random bits.
    #[inline]
    pub fn next_u32(&mut self) -> u32 {
        let block = self.dimension >> 2;
        let lane = (self.dimension & 3) as usize;
        self.dimension = self.dimension.wrapping_add(1);
        let h = pcg4d(self.key + UVec4::new(block, 0, 0, 0));
        h.to_array()[lane]
    }

    /// The next uniform float in `[0, 1)`.
    #[inline]
    pub fn next_f32(&mut self) -> f32 {
        u32_to_unit_f32(self.next_u32())
    }

    /// The next two uniform floats, as a point in the unit square.
    #[inline]
    pub fn next_vec2(&mut self) -> Vec2 {
        Vec2::new(self.next_f32(), self.next_f32())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deterministic_and_key_sensitive() {
        let a: Vec<u32> = {
            let mut s = SampleRng::new(1, 2, 3, 4);
            (0..8).map(|_| s.next_u32()).collect()
        };
        let mut s = SampleRng::new(1, 2, 3, 4);
        let b: Vec<u32> = (0..8).map(|_| s.next_u32()).collect();
        assert_eq!(a, b);
        for key in [(2, 2, 3, 4), (1, 3, 3, 4), (1, 2, 4, 4), (1, 2, 3, 5)] {
            let mut t = SampleRng::new(key.0, key.1, key.2, key.3);
            let c: Vec<u32> = (0..8).map(|_| t.next_u32()).collect();
            assert_ne!(a, c, "{key:?}");
        }
        let mut skip = SampleRng::new(1, 2, 3, 4).at_dimension(5);
        assert_eq!(skip.next_u32(), a[5]);
    }

    #[test]
    fn uniform_moments_and_buckets() {
        // Mean 1/2, variance 1/12, and a chi-square over 64 buckets across many keys.
        let n = 1 << 18;
        let mut buckets = [0u32; 64];
        let (mut sum, mut sum2) = (0.0f64, 0.0f64);
        for i in 0..n {
            let mut s = SampleRng::new(7, 0, i / 4, 0).at_dimension((i % 4) * 3);
            let x = s.next_f32();
            assert!((0.0..1.0).contains(&x));
            sum += x as f64;
            sum2 += (x as f64) * (x as f64);
            buckets[(x * 64.0) as usize] += 1;
        }
        let mean = sum / n as f64;
        let var = sum2 / n as f64 - mean * mean;
        assert!((mean - 0.5).abs() < 0.003, "{mean}");
        assert!((var - 1.0 / 12.0).abs() < 0.002, "{var}");
        let expected = n as f64 / 64.0;
        let chi2: f64 = buckets
            .iter()
            .map(|&c| (c as f64 - expected).powi(2) / expected)
            .sum();
        // 63 degrees of freedom: the 99.9 % quantile is about 103.4.
        assert!(chi2 < 103.4, "chi2 = {chi2}");
    }
}
