//! Image-quality metrics for comparing renders with references, as defined in the design notes:
//! RMSE, relMSE = mean((a − b)² / (b² + ε²)) with ε = 0.01 (pbrt's imgtool MRSE), PSNR, and the
//! flicker metric tRMSE over a sequence,
//! `tRMSE = sqrt(mean over t ≥ 1, pixels, channels of ((I_t − I_{t−1}) − (R_t − R_{t−1}))²)`,
//! which measures temporal noise that the reference does not have.
//!
//! All means run over pixels *and* colour channels. Accumulation is in f64.

use glam::Vec3;

/// The ε of relMSE, guarding dark reference pixels.
pub const REL_MSE_EPSILON: f64 = 0.01;

/// Error statistics of one image against its reference.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ErrorMetrics {
    /// Mean squared error over pixels and channels.
    pub mse: f64,
    /// Mean relative squared error, `(a − b)² / (b² + ε²)`.
    pub rel_mse: f64,
    /// Largest absolute reference value, the peak for PSNR.
    pub peak: f64,
    /// Mean signed error `a − b` (bias when averaged over seeds).
    pub mean_signed: f64,
}

impl ErrorMetrics {
    /// Root mean squared error.
    pub fn rmse(&self) -> f64 {
        self.mse.sqrt()
    }

    /// Peak signal-to-noise ratio in dB against the reference's peak value (∞ for identical
    /// images).
    pub fn psnr(&self) -> f64 {
        if self.mse == 0.0 {
            f64::INFINITY
        } else {
            10.0 * (self.peak * self.peak / self.mse).log10()
        }
    }
}

fn channels(v: Vec3) -> [f64; 3] {
    [v.x as f64, v.y as f64, v.z as f64]
}

/// Compares `image` with `reference` (same length, row-major RGB).
///
/// # Panics
/// If the slices differ in length; callers check sizes first and report them as input errors.
pub fn image_error(image: &[Vec3], reference: &[Vec3]) -> ErrorMetrics {
    assert_eq!(
        image.len(),
        reference.len(),
        "images must have the same size"
    );
    let n = (image.len() * 3).max(1) as f64;
    let mut e = ErrorMetrics::default();
    for (a, b) in image.iter().zip(reference) {
        for (a, b) in channels(*a).into_iter().zip(channels(*b)) {
            let d = a - b;
            e.mse += d * d;
            e.rel_mse += d * d / (b * b + REL_MSE_EPSILON * REL_MSE_EPSILON);
            e.mean_signed += d;
            e.peak = e.peak.max(b.abs());
        }
    }
    e.mse /= n;
    e.rel_mse /= n;
    e.mean_signed /= n;
    e
}

/// Accumulates tRMSE over a sequence, one frame pair at a time, so sequences need not be held
/// in memory.
#[derive(Clone, Debug, Default)]
pub struct FlickerAccumulator {
    previous: Option<(Vec<Vec3>, Vec<Vec3>)>,
    sum_sq: f64,
    count: u64,
}

impl FlickerAccumulator {
    /// Adds the next frame of the render and of the reference.
    ///
    /// # Panics
    /// If the frame sizes differ from each other or from earlier frames.
    pub fn push(&mut self, image: &[Vec3], reference: &[Vec3]) {
        assert_eq!(
            image.len(),
            reference.len(),
            "images must have the same size"
        );
        if let Some((pi, pr)) = &self.previous {
            assert_eq!(
                pi.len(),
                image.len(),
                "frames of a sequence must have one size"
            );
            for k in 0..image.len() {
                let di = channels(image[k] - pi[k]);
                let dr = channels(reference[k] - pr[k]);
                for c in 0..3 {
                    let d = di[c] - dr[c];
                    self.sum_sq += d * d;
                }
            }
            self.count += image.len() as u64 * 3;
        }
        self.previous = Some((image.to_vec(), reference.to_vec()));
    }

    /// tRMSE over the frames pushed so far; `None` before two frames.
    pub fn trmse(&self) -> Option<f64> {
        (self.count > 0).then(|| (self.sum_sq / self.count as f64).sqrt())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn known_values() {
        let r = vec![Vec3::splat(1.0), Vec3::splat(0.0)];
        let a = vec![Vec3::splat(1.5), Vec3::splat(0.0)];
        let e = image_error(&a, &r);
        // Three of six channel values are off by 0.5.
        assert!((e.mse - 0.125).abs() < 1e-12);
        assert!((e.rel_mse - 0.5 * 0.25 / (1.0 + 1e-4)).abs() < 1e-12);
        assert!((e.mean_signed - 0.25).abs() < 1e-12);
        assert!((e.psnr() - 10.0 * (1.0f64 / 0.125).log10()).abs() < 1e-9);
        assert_eq!(image_error(&r, &r).psnr(), f64::INFINITY);
    }

    #[test]
    fn flicker_ignores_reference_motion_and_sees_noise() {
        let mut f = FlickerAccumulator::default();
        // The render follows the reference exactly, up to a constant offset: no flicker.
        for t in 0..5 {
            let r = vec![Vec3::splat(t as f32); 4];
            let i = vec![Vec3::splat(t as f32 + 0.3); 4];
            f.push(&i, &r);
        }
        assert!(f.trmse().unwrap() < 1e-6);
        // Alternating ±0.1 noise on a static reference: every difference is 0.2 in size.
        let mut f = FlickerAccumulator::default();
        assert!(f.trmse().is_none());
        for t in 0..6 {
            let s = if t % 2 == 0 { 0.1 } else { -0.1 };
            f.push(&[Vec3::splat(1.0 + s)], &[Vec3::ONE]);
        }
        assert!((f.trmse().unwrap() - 0.2).abs() < 1e-6);
    }
}
