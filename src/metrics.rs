//! Image-quality metrics for comparing renders with references, as defined in the design notes:
//! RMSE, relMSE = mean((a − b)² / (b² + ε²)) with ε = 0.01 (pbrt's imgtool MRSE), PSNR, and the
//! flicker metric tRMSE over a sequence,
//! `tRMSE = sqrt(mean over t ≥ 1, pixels, channels of ((I_t − I_{t−1}) − (R_t − R_{t−1}))²)`,
//! which measures temporal noise that the reference does not have.
//!
//! All means run over pixels *and* colour channels. Accumulation is in f64.
//!
//! What a viewer sees, beyond the mean squares: the share of *outlier* pixels (luminance below
//! half or above twice the reference's) and the 99th percentile of the relative luminance
//! error ([`outliers`]), the signed error binned by how shadowed each pixel is
//! ([`ShadowBin`], [`bin_sums`]), and ꟻLIP ([`flip`]).
//!
//! A reference is itself a Monte Carlo estimate. Rendered as two independent halves `A` and
//! `B` (the reference is their mean), its own noise per pixel and channel is
//! `E[(A − B)²] / 4` ([`reference_noise`]): the part of a render's MSE against the reference
//! that is the reference's, which a caller subtracts.

pub mod flip;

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

/// Luminance of a linear Rec.709 value (the design notes' weights), in f64.
#[inline]
pub fn luminance(v: Vec3) -> f64 {
    0.2126 * v.x as f64 + 0.7152 * v.y as f64 + 0.0722 * v.z as f64
}

/// The noise of a reference that is the mean of two independent halves `a` and `b`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ReferenceNoise {
    /// Its variance per pixel and channel, `mean((a − b)²) / 4`: what it adds to a render's
    /// expected MSE against it.
    pub mse: f64,
}

/// The noise of the reference `(a + b) / 2` from its halves (module documentation).
///
/// # Panics
/// If the slices differ in length.
pub fn reference_noise(a: &[Vec3], b: &[Vec3]) -> ReferenceNoise {
    assert_eq!(a.len(), b.len(), "images must have the same size");
    let n = (a.len() * 3).max(1) as f64;
    let mut mse = 0.0;
    for (a, b) in a.iter().zip(b) {
        for (a, b) in channels(*a).into_iter().zip(channels(*b)) {
            mse += 0.25 * (a - b) * (a - b);
        }
    }
    ReferenceNoise { mse: mse / n }
}

/// Below this fraction of the mean reference luminance over the pixels considered, a pixel's
/// reference counts as black: relative errors and luminance ratios are not taken there.
pub const BLACK_FRACTION: f64 = 1e-4;

/// Outlier statistics of one image against its reference, over the pixels of a mask.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Outliers {
    /// Share of the pixels whose luminance is below half, or above twice, the reference's.
    pub share: f64,
    /// The 99th percentile of the relative luminance error `|Y(a) − Y(r)| / Y(r)`.
    pub p99_rel_error: f64,
    /// The pixels counted: those of the mask whose reference is not black
    /// ([`BLACK_FRACTION`]).
    pub pixels: usize,
}

/// The outliers of `image` against `reference` over the pixels where `mask` is true, leaving
/// out those whose reference luminance is below [`BLACK_FRACTION`] of the mask's mean; `None`
/// when no pixel is left. The percentile is the sorted value at rank `⌈0.99 n⌉` (nearest
/// rank).
///
/// # Panics
/// If the slices differ in length.
pub fn outliers(image: &[Vec3], reference: &[Vec3], mask: &[bool]) -> Option<Outliers> {
    assert!(
        image.len() == reference.len() && mask.len() == reference.len(),
        "images and mask must have the same size"
    );
    let (sum, count) = reference
        .iter()
        .zip(mask)
        .filter(|(_, m)| **m)
        .fold((0.0, 0usize), |(s, c), (r, _)| (s + luminance(*r), c + 1));
    if count == 0 {
        return None;
    }
    let floor = BLACK_FRACTION * sum / count as f64;
    let mut out = 0usize;
    let mut rel: Vec<f64> = Vec::with_capacity(count);
    for ((a, r), m) in image.iter().zip(reference).zip(mask) {
        let yr = luminance(*r);
        if !*m || yr <= floor || yr <= 0.0 {
            continue;
        }
        let ya = luminance(*a);
        if ya < 0.5 * yr || ya > 2.0 * yr {
            out += 1;
        }
        rel.push((ya - yr).abs() / yr);
    }
    if rel.is_empty() {
        return None;
    }
    let n = rel.len();
    let rank = ((0.99 * n as f64).ceil() as usize).clamp(1, n) - 1;
    let (_, p99, _) = rel.select_nth_unstable_by(rank, f64::total_cmp);
    Some(Outliers {
        share: out as f64 / n as f64,
        p99_rel_error: *p99,
        pixels: n,
    })
}

/// How shadowed a surface pixel is, by its visibility fraction `v`: the luminance of the
/// (shadowed) reference over that of the unshadowed one (the same integral with visibility
/// ignored).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum ShadowBin {
    /// `v < 0.1`.
    Umbra,
    /// `0.1 ≤ v < 0.9`.
    Penumbra,
    /// `v ≥ 0.9`.
    Open,
}

impl ShadowBin {
    /// Every bin, in order.
    pub const ALL: [ShadowBin; 3] = [ShadowBin::Umbra, ShadowBin::Penumbra, ShadowBin::Open];

    /// The bin of visibility fraction `v`.
    pub fn of(v: f64) -> Self {
        if v < 0.1 {
            ShadowBin::Umbra
        } else if v < 0.9 {
            ShadowBin::Penumbra
        } else {
            ShadowBin::Open
        }
    }

    /// The bin's name: `umbra`, `penumbra`, `open`.
    pub fn name(self) -> &'static str {
        match self {
            ShadowBin::Umbra => "umbra",
            ShadowBin::Penumbra => "penumbra",
            ShadowBin::Open => "open",
        }
    }

    /// The bin's index in [`Self::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }
}

/// The bin of each pixel where `mask` is true, from the shadowed and unshadowed estimates of
/// its light; `None` off the mask and where the unshadowed luminance is below
/// [`BLACK_FRACTION`] of its mean over the mask (no light reaches the pixel, shadowed or not).
///
/// # Panics
/// If the slices differ in length.
pub fn shadow_bins(
    shadowed: &[Vec3],
    unshadowed: &[Vec3],
    mask: &[bool],
) -> Vec<Option<ShadowBin>> {
    assert!(
        shadowed.len() == unshadowed.len() && mask.len() == unshadowed.len(),
        "images and mask must have the same size"
    );
    let (sum, count) = unshadowed
        .iter()
        .zip(mask)
        .filter(|(_, m)| **m)
        .fold((0.0, 0usize), |(s, c), (u, _)| (s + luminance(*u), c + 1));
    let floor = BLACK_FRACTION * sum / count.max(1) as f64;
    shadowed
        .iter()
        .zip(unshadowed)
        .zip(mask)
        .map(|((s, u), m)| {
            let yu = luminance(*u);
            (*m && yu > floor && yu > 0.0).then(|| ShadowBin::of(luminance(*s) / yu))
        })
        .collect()
}

/// Per bin, `(Σ (Y(image) − Y(reference)), Σ Y(reference))` over the bin's pixels: the
/// signed error of the light in luminance and the light itself, whose ratio is the bin's
/// relative bias.
///
/// # Panics
/// If the slices differ in length.
pub fn bin_sums(image: &[Vec3], reference: &[Vec3], bins: &[Option<ShadowBin>]) -> [(f64, f64); 3] {
    assert!(
        image.len() == reference.len() && bins.len() == reference.len(),
        "images and bins must have the same size"
    );
    let mut sums = [(0.0, 0.0); 3];
    for ((a, r), bin) in image.iter().zip(reference).zip(bins) {
        if let Some(bin) = bin {
            let yr = luminance(*r);
            let s = &mut sums[bin.index()];
            s.0 += luminance(*a) - yr;
            s.1 += yr;
        }
    }
    sums
}

/// Per bin, the variance of `Σ Y(b)` over the bin's pixels for a reference half `b` with an
/// independent twin `a` of the same budget: `Σ (Y(a) − Y(b))² / 2` (each pixel's variance is
/// half the expected squared difference of the twins, and pixels are independent). It is the
/// part of a bin's bias measured against `b` that is `b`'s own noise.
///
/// # Panics
/// If the slices differ in length.
pub fn bin_noise(a: &[Vec3], b: &[Vec3], bins: &[Option<ShadowBin>]) -> [f64; 3] {
    assert!(
        a.len() == b.len() && bins.len() == b.len(),
        "images and bins must have the same size"
    );
    let mut var = [0.0; 3];
    for ((a, b), bin) in a.iter().zip(b).zip(bins) {
        if let Some(bin) = bin {
            let d = luminance(*a) - luminance(*b);
            var[bin.index()] += 0.5 * d * d;
        }
    }
    var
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

    #[test]
    fn reference_noise_is_a_quarter_of_the_halves_squared_difference() {
        let a = vec![Vec3::new(1.0, 2.0, 3.0)];
        let b = vec![Vec3::new(3.0, 2.0, 1.0)];
        let n = reference_noise(&a, &b);
        // (4 + 0 + 4) / 4 / 3 channels.
        assert!((n.mse - 2.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn outliers_count_pixels_off_by_a_factor_of_two() {
        let r = vec![Vec3::ONE; 10];
        let mut a = r.clone();
        a[0] = Vec3::splat(0.4);
        a[1] = Vec3::splat(2.5);
        a[2] = Vec3::splat(1.9); // within a factor of two
        let mask = vec![true; 10];
        let o = outliers(&a, &r, &mask).unwrap();
        assert!((o.share - 0.2).abs() < 1e-12);
        assert!((o.p99_rel_error - 1.5).abs() < 1e-6);
        // Off the mask and under a black reference nothing counts.
        let mut dark = r.clone();
        dark[0] = Vec3::ZERO;
        let mut m = mask.clone();
        m[1] = false;
        let o = outliers(&a, &dark, &m).unwrap();
        assert_eq!(o.pixels, 8);
        assert_eq!(o.share, 0.0);
        assert!(outliers(&a, &r, &[false; 10]).is_none());
    }

    #[test]
    fn bins_follow_the_visibility_fraction() {
        let u = vec![Vec3::ONE; 4];
        let s = vec![
            Vec3::splat(0.05),
            Vec3::splat(0.5),
            Vec3::splat(0.95),
            Vec3::ONE,
        ];
        let bins = shadow_bins(&s, &u, &[true, true, true, false]);
        assert_eq!(
            bins,
            vec![
                Some(ShadowBin::Umbra),
                Some(ShadowBin::Penumbra),
                Some(ShadowBin::Open),
                None
            ]
        );
        let sums = bin_sums(&u, &s, &bins);
        assert!((sums[0].0 - 0.95).abs() < 1e-6 && (sums[0].1 - 0.05).abs() < 1e-6);
    }
}
