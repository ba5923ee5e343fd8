//! Display transforms from scene-referred linear radiance to 8-bit sRGB: an exposure in EV, a
//! tone curve, and the sRGB transfer function (IEC 61966-2-1).

use glam::{Mat3, Vec3};

/// The tone curve applied after exposure.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ToneCurve {
    /// Clip at 1: values are shown as they are.
    Clamp,
    /// Reinhard et al. 2002, per channel: `x / (1 + x)`.
    Reinhard,
    /// The ACES RRT + sRGB ODT as fitted by Stephen Hill (the "ACES fitted" curve): a matrix
    /// into the ACES working space, a rational fit of the RRT and ODT, and a matrix back.
    #[default]
    AcesFitted,
}

impl std::str::FromStr for ToneCurve {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "clamp" | "none" | "linear" => Ok(ToneCurve::Clamp),
            "reinhard" => Ok(ToneCurve::Reinhard),
            "aces" | "aces-fitted" => Ok(ToneCurve::AcesFitted),
            _ => Err(format!(
                "unknown tone curve `{s}` (expected clamp, reinhard or aces)"
            )),
        }
    }
}

/// sRGB input (Rec. 709 primaries) into the ACES fit's working space, column-major.
const ACES_INPUT: Mat3 = Mat3::from_cols_array(&[
    0.59719, 0.07600, 0.02840, //
    0.35458, 0.90834, 0.13383, //
    0.04823, 0.01566, 0.83777,
]);

/// The ACES fit's working space back to linear sRGB, column-major.
const ACES_OUTPUT: Mat3 = Mat3::from_cols_array(&[
    1.60475, -0.10208, -0.00327, //
    -0.53108, 1.10813, -0.07276, //
    -0.07367, -0.00605, 1.07602,
]);

/// The rational fit of the RRT and ODT, applied per channel.
#[inline]
fn rrt_odt_fit(v: Vec3) -> Vec3 {
    let a = v * (v + 0.024_578_6) - 0.000_090_537;
    let b = v * (0.983_729 * v + 0.432_951) + 0.238_081;
    a / b
}

impl ToneCurve {
    /// Maps exposed linear radiance to display-linear values in [0, 1].
    #[inline]
    pub fn apply(self, c: Vec3) -> Vec3 {
        let c = c.max(Vec3::ZERO);
        let out = match self {
            ToneCurve::Clamp => c,
            ToneCurve::Reinhard => c / (Vec3::ONE + c),
            ToneCurve::AcesFitted => ACES_OUTPUT * rrt_odt_fit(ACES_INPUT * c),
        };
        out.clamp(Vec3::ZERO, Vec3::ONE)
    }
}

/// The sRGB opto-electronic transfer function for a display-linear value in [0, 1].
#[inline]
pub fn srgb_encode(x: f32) -> f32 {
    if x <= 0.003_130_8 {
        12.92 * x
    } else {
        1.055 * x.powf(1.0 / 2.4) - 0.055
    }
}

/// The inverse of [`srgb_encode`].
#[inline]
pub fn srgb_decode(x: f32) -> f32 {
    if x <= 0.040_45 {
        x / 12.92
    } else {
        ((x + 0.055) / 1.055).powf(2.4)
    }
}

/// Exposure, tone curve and sRGB encoding, together.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DisplayTransform {
    /// Exposure in stops: radiance is scaled by `2^exposure` before the tone curve.
    pub exposure: f32,
    /// The tone curve.
    pub curve: ToneCurve,
}

impl Default for DisplayTransform {
    fn default() -> Self {
        DisplayTransform {
            exposure: 0.0,
            curve: ToneCurve::AcesFitted,
        }
    }
}

impl DisplayTransform {
    /// 8-bit sRGB of one linear RGB value (non-finite values show as black).
    #[inline]
    pub fn to_srgb8(&self, c: Vec3) -> [u8; 3] {
        let c = if c.is_finite() { c } else { Vec3::ZERO };
        let d = self.curve.apply(c * self.exposure.exp2());
        let q = |x: f32| (srgb_encode(x) * 255.0 + 0.5) as u8;
        [q(d.x), q(d.y), q(d.z)]
    }

    /// 8-bit sRGB of a whole image, packed RGB.
    pub fn to_srgb8_image(&self, pixels: &[Vec3]) -> Vec<u8> {
        pixels.iter().flat_map(|&c| self.to_srgb8(c)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn srgb_round_trip_and_anchors() {
        assert_eq!(srgb_encode(0.0), 0.0);
        assert!((srgb_encode(1.0) - 1.0).abs() < 1e-6);
        // 18 % grey encodes to about 117.6/255.
        assert!((srgb_encode(0.18) * 255.0 - 117.63).abs() < 0.05);
        for i in 0..=100 {
            let x = i as f32 / 100.0;
            assert!((srgb_decode(srgb_encode(x)) - x).abs() < 1e-5);
        }
    }

    #[test]
    fn curves_are_monotone_and_bounded() {
        for curve in [ToneCurve::Clamp, ToneCurve::Reinhard, ToneCurve::AcesFitted] {
            let mut last = -1.0;
            for i in 0..200 {
                let x = 10f32.powf(i as f32 / 40.0 - 3.0);
                let y = curve.apply(Vec3::splat(x)).y;
                assert!((0.0..=1.0).contains(&y) && y >= last, "{curve:?} at {x}");
                last = y;
            }
        }
        assert!((ToneCurve::Reinhard.apply(Vec3::ONE).x - 0.5).abs() < 1e-6);
        // ACES fitted maps black to (nearly) black and saturates bright values.
        assert!(ToneCurve::AcesFitted.apply(Vec3::ZERO).x < 1e-3);
        assert!(ToneCurve::AcesFitted.apply(Vec3::splat(100.0)).x > 0.99);
    }

    #[test]
    fn exposure_doubles_per_stop() {
        let t = DisplayTransform {
            exposure: 1.0,
            curve: ToneCurve::Clamp,
        };
        assert_eq!(
            t.to_srgb8(Vec3::splat(0.25)),
            DisplayTransform { exposure: 0.0, ..t }.to_srgb8(Vec3::splat(0.5))
        );
        assert_eq!(t.to_srgb8(Vec3::splat(f32::NAN)), [0, 0, 0]);
    }
}
