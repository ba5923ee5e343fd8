//! ꟻLIP (Andersson et al., "FLIP: A Difference Evaluator for Alternating Images", HPG 2020):
//! the difference a viewer sees when flipping between a render and its reference, per pixel in
//! [0, 1], through NVIDIA's C++ reference implementation (the `nv-flip` bindings).
//!
//! * **LDR-FLIP** compares two 8-bit sRGB images, here the frames as `--png` writes them
//!   ([`crate::output::tonemap::DisplayTransform::to_srgb8_image`]).
//! * **HDR-FLIP** (Andersson et al., "Visualizing Errors in Rendered High Dynamic Range
//!   Images", Eurographics 2021) compares linear images: both are exposed at the exposures
//!   from `c_start = log2(x_max / Y_max)` to `c_stop = log2(x_max / Y_median)` of the
//!   *reference*'s luminance, `max(2, ceil(c_stop − c_start))` of them evenly spaced, with
//!   `x_max` where the tone curve reaches 0.85; each exposure is tonemapped with the
//!   reference implementation's ACES fit ([`hdr_flip_tonemap`]), clamped to [0, 1] and compared
//!   with LDR-FLIP; a pixel's error is its largest over the exposures. LDR-FLIP itself is the
//!   maintained implementation's: only the exposure sweep, which the reference implementation
//!   states in a few lines, is composed here. The bindings take 8-bit sRGB, so each exposure is
//!   quantised to 8 bits before the comparison (the reference implementation compares floats):
//!   the means agree with it to about 1e-3 (`tests/metrics.rs`).
//!
//! Pixels per degree: FLIP's default, [`PIXELS_PER_DEGREE`] (a 0.7 m wide 4K display seen from
//! 0.7 m).

use crate::output::tonemap::srgb_encode;
use glam::Vec3;
use rayon::prelude::*;

/// Pixels per degree of visual angle of every comparison: FLIP's default, 67.
pub const PIXELS_PER_DEGREE: f32 = nv_flip::DEFAULT_PIXELS_PER_DEGREE;

/// The tone curve at which HDR-FLIP's exposure range ends: the brightest reference pixel at
/// the first exposure and the median at the last reach this display value.
const EXPOSURE_TARGET: f32 = 0.85;

/// The rational ACES fit of HDR-FLIP's reference implementation,
/// `(k0 x² + k1 x + k2) / (k3 x² + k4 x + k5)` per channel (Narkowicz's fit with its 0.6
/// pre-exposure folded in).
const ACES: [f32; 6] = [
    0.6 * 0.6 * 2.51,
    0.6 * 0.03,
    0.0,
    0.6 * 0.6 * 2.43,
    0.6 * 0.59,
    0.14,
];

/// HDR-FLIP's tone curve of one exposed linear value, clamped to [0, 1].
#[inline]
pub fn hdr_flip_tonemap(c: Vec3) -> Vec3 {
    let [k0, k1, k2, k3, k4, k5] = ACES;
    let c = c.max(Vec3::ZERO);
    let v = (c * c * k0 + c * k1 + k2) / (c * c * k3 + c * k4 + k5);
    v.clamp(Vec3::ZERO, Vec3::ONE)
}

/// The exposures HDR-FLIP sweeps for `reference` (linear RGB): `(c_start, c_stop, count)`
/// (module documentation). An all-black reference gives `(0, 0, 2)`; a median of 0 (more
/// than half the pixels black) is replaced by the least non-zero luminance, where the
/// reference implementation would give an infinite stop.
pub fn hdr_flip_exposures(reference: &[Vec3]) -> (f32, f32, u32) {
    // x_max: the positive root of (k0 − t k3) x² + (k1 − t k4) x + (k2 − t k5) = 0.
    let [k0, k1, k2, k3, k4, k5] = ACES;
    let t = EXPOSURE_TARGET;
    let (a, b, c) = (k0 - t * k3, k1 - t * k4, k2 - t * k5);
    let x_max = if a == 0.0 {
        -c / b
    } else {
        let d1 = -0.5 * (b / a);
        d1 + (d1 * d1 - c / a).sqrt()
    };
    let mut lum: Vec<f32> = reference
        .iter()
        .map(|p| 0.2126 * p.x + 0.7152 * p.y + 0.0722 * p.z)
        .collect();
    let y_max = lum.iter().copied().fold(f32::MIN, f32::max);
    if lum.is_empty() || y_max <= 0.0 {
        return (0.0, 0.0, 2);
    }
    let y_min = lum
        .iter()
        .copied()
        .filter(|&y| y > 0.0)
        .fold(f32::MAX, f32::min);
    let mid = lum.len() / 2;
    let (_, median, _) = lum.select_nth_unstable_by(mid, f32::total_cmp);
    let median = if *median > 0.0 { *median } else { y_min };
    let start = (x_max / y_max).log2();
    let stop = (x_max / median).log2();
    let count = (stop - start).ceil().max(2.0) as u32;
    (start, stop, count)
}

/// The LDR-FLIP error map of `test` against `reference`, both packed 8-bit sRGB of a
/// `width`×`height` image: one value in [0, 1] per pixel.
///
/// # Panics
/// If a buffer is not `width × height × 3` bytes.
pub fn ldr_flip(reference: &[u8], test: &[u8], width: u32, height: u32) -> Vec<f32> {
    let n = width as usize * height as usize * 3;
    assert!(
        reference.len() == n && test.len() == n,
        "images must be {width}x{height} RGB8"
    );
    let reference = nv_flip::FlipImageRgb8::with_data(width, height, reference);
    let test = nv_flip::FlipImageRgb8::with_data(width, height, test);
    nv_flip::flip(reference, test, PIXELS_PER_DEGREE).to_vec()
}

/// The HDR-FLIP error map of `test` against `reference`, both linear RGB of a
/// `width`×`height` image (module documentation).
///
/// # Panics
/// If a buffer is not `width × height` pixels.
pub fn hdr_flip(reference: &[Vec3], test: &[Vec3], width: u32, height: u32) -> Vec<f32> {
    let n = width as usize * height as usize;
    assert!(
        reference.len() == n && test.len() == n,
        "images must be {width}x{height}"
    );
    let (start, stop, count) = hdr_flip_exposures(reference);
    let step = (stop - start) / (count - 1) as f32;
    let ldr = |pixels: &[Vec3], scale: f32| -> Vec<u8> {
        let q = |x: f32| (srgb_encode(x) * 255.0 + 0.5) as u8;
        pixels
            .iter()
            .flat_map(|&c| {
                let c = if c.is_finite() { c } else { Vec3::ZERO };
                let d = hdr_flip_tonemap(c * scale);
                [q(d.x), q(d.y), q(d.z)]
            })
            .collect()
    };
    // The exposures in parallel (each comparison runs on one thread), the maxima merged.
    (0..count)
        .into_par_iter()
        .map(|i| {
            let scale = (start + i as f32 * step).exp2();
            ldr_flip(&ldr(reference, scale), &ldr(test, scale), width, height)
        })
        .reduce(
            || vec![0.0f32; n],
            |mut worst, map| {
                for (w, e) in worst.iter_mut().zip(map) {
                    *w = w.max(e);
                }
                worst
            },
        )
}

/// The mean of an error map (0 for an empty one).
pub fn mean(map: &[f32]) -> f64 {
    map.iter().map(|&e| e as f64).sum::<f64>() / map.len().max(1) as f64
}

/// An error map coloured with FLIP's magma map, packed 8-bit sRGB.
///
/// # Panics
/// If `map` is not `width × height` values.
pub fn magma(map: &[f32], width: u32, height: u32) -> Vec<u8> {
    assert_eq!(map.len(), width as usize * height as usize, "map size");
    nv_flip::FlipImageFloat::with_data(width, height, map)
        .apply_color_lut(&nv_flip::magma_lut())
        .to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identical_images_have_no_error() {
        let img: Vec<u8> = (0..16 * 8 * 3).map(|i| (i * 7 % 256) as u8).collect();
        assert!(ldr_flip(&img, &img, 16, 8).iter().all(|&e| e == 0.0));
        let hdr: Vec<Vec3> = (0..16 * 8).map(|i| Vec3::splat(i as f32 * 0.1)).collect();
        assert!(mean(&hdr_flip(&hdr, &hdr, 16, 8)) == 0.0);
    }

    #[test]
    fn exposures_follow_the_reference_luminance() {
        // Five pixels at 1, three at 64: the sweep spans 6 stops, ending where the tone curve
        // reaches 0.85 at the median (1: element n/2 of the sorted values, as in the
        // reference implementation).
        let img: Vec<Vec3> = (0..8)
            .map(|i| Vec3::splat(if i < 5 { 1.0 } else { 64.0 }))
            .collect();
        let (start, stop, count) = hdr_flip_exposures(&img);
        assert!((stop - start - 6.0).abs() < 1e-5, "{start} {stop}");
        assert_eq!(count, 6);
        let x = stop.exp2();
        assert!((hdr_flip_tonemap(Vec3::splat(x)).x - 0.85).abs() < 1e-5);
    }
}
