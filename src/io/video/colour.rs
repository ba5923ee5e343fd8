//! Transfer functions and colour matrices of HDR video: PQ, HLG, the BT.1886 SDR curve (the
//! sRGB curve is [`crate::output::tonemap::srgb_encode`] and its inverse), RGB↔XYZ matrices
//! derived from primaries, and Y′CbCr coefficients and quantisation. Pure functions, no I/O
//! and no FFmpeg.
//!
//! ## References
//! * SMPTE ST 2084:2014, *High Dynamic Range Electro-Optical Transfer Function of Mastering
//!   Reference Displays* (the PQ curve).
//! * ARIB STD-B67 (2015), *Essential Parameter Values for the Extended Image Dynamic Range
//!   Television System*, and ITU-R BT.2100-2 (2018), *Image parameter values for high dynamic
//!   range television*, Tables 4–6 (PQ and HLG, the HLG OOTF and its system gamma, Y′CbCr).
//! * ITU-R BT.2020-2 (primaries, non-constant-luminance Y′CbCr), ITU-R BT.709-6, ITU-R BT.1886
//!   (the SDR reference EOTF), SMPTE RP 177-1993 (deriving RGB→XYZ from chromaticities),
//!   ITU-R BT.2087 (the Rec. 709 → BT.2020 conversion this derivation reproduces).

use glam::{DMat3, DVec3, Mat3, Vec3};

/// PQ's absolute peak: code value 1.0 is 10 000 cd/m².
pub const PQ_PEAK_NITS: f32 = 10_000.0;

// SMPTE ST 2084 constants, exactly as the standard writes them.
const PQ_M1: f32 = 2610.0 / 16384.0;
const PQ_M2: f32 = 2523.0 / 4096.0 * 128.0;
const PQ_C1: f32 = 3424.0 / 4096.0;
const PQ_C2: f32 = 2413.0 / 4096.0 * 32.0;
const PQ_C3: f32 = 2392.0 / 4096.0 * 32.0;

/// The PQ EOTF: non-linear signal `E′ ∈ [0, 1]` (clamped) to display luminance in cd/m²,
/// `F = 10000 · (max(E′^(1/m2) − c1, 0) / (c2 − c3 · E′^(1/m2)))^(1/m1)`.
#[inline]
pub fn pq_eotf(e: f32) -> f32 {
    let p = e.clamp(0.0, 1.0).powf(1.0 / PQ_M2);
    PQ_PEAK_NITS * ((p - PQ_C1).max(0.0) / (PQ_C2 - PQ_C3 * p)).powf(1.0 / PQ_M1)
}

/// The inverse PQ EOTF: luminance in cd/m² (clamped to [0, 10 000]) to the signal,
/// `E′ = ((c1 + c2 · Y^m1) / (1 + c3 · Y^m1))^m2` with `Y = F / 10000`.
#[inline]
pub fn pq_inverse_eotf(nits: f32) -> f32 {
    let y = (nits / PQ_PEAK_NITS).clamp(0.0, 1.0);
    let p = y.powf(PQ_M1);
    ((PQ_C1 + PQ_C2 * p) / (1.0 + PQ_C3 * p)).powf(PQ_M2)
}

// ARIB STD-B67 / BT.2100 HLG constants: a, b = 1 − 4a, c = 0.5 − a·ln(4a).
const HLG_A: f32 = 0.178_832_77;
const HLG_B: f32 = 0.284_668_92;
const HLG_C: f32 = 0.559_910_7;

/// The HLG OETF: scene-linear `E ∈ [0, 1]` (clamped) to the signal,
/// `E′ = √(3E)` for `E ≤ 1/12`, else `a · ln(12E − b) + c`.
#[inline]
pub fn hlg_oetf(e: f32) -> f32 {
    let e = e.clamp(0.0, 1.0);
    if e <= 1.0 / 12.0 {
        (3.0 * e).sqrt()
    } else {
        HLG_A * (12.0 * e - HLG_B).ln() + HLG_C
    }
}

/// The inverse HLG OETF: signal `E′ ∈ [0, 1]` (clamped) to scene-linear `E ∈ [0, 1]`,
/// `E = E′² / 3` for `E′ ≤ 1/2`, else `(exp((E′ − c) / a) + b) / 12`.
#[inline]
pub fn hlg_inverse_oetf(e: f32) -> f32 {
    let e = e.clamp(0.0, 1.0);
    if e <= 0.5 {
        e * e / 3.0
    } else {
        (((e - HLG_C) / HLG_A).exp() + HLG_B) / 12.0
    }
}

/// The HLG system gamma for a display of peak luminance `peak_nits` (BT.2100 Note 5f):
/// `γ = 1.2 + 0.42 · log10(L_W / 1000)`.
#[inline]
pub fn hlg_system_gamma(peak_nits: f32) -> f32 {
    1.2 + 0.42 * (peak_nits / 1000.0).log10()
}

/// The HLG OOTF with a zero black level: scene-linear RGB `E ∈ [0, 1]³` to display light
/// in cd/m², `F_D = L_W · Y_S^(γ−1) · E`, where `Y_S = luminance_weights · E` is the scene
/// luminance in the signal's own primaries.
#[inline]
pub fn hlg_ootf(scene: Vec3, luminance_weights: Vec3, peak_nits: f32) -> Vec3 {
    let ys = luminance_weights.dot(scene);
    if ys <= 0.0 {
        return Vec3::ZERO;
    }
    scene * (peak_nits * ys.powf(hlg_system_gamma(peak_nits) - 1.0))
}

/// The BT.1886 reference EOTF with a zero black level, relative: `L = V^2.4` for
/// `V ∈ [0, 1]` (clamped).
#[inline]
pub fn bt1886_eotf(v: f32) -> f32 {
    v.clamp(0.0, 1.0).powf(2.4)
}

/// A function on [0, 1] tabulated at `n + 1` evenly spaced points and evaluated by linear
/// interpolation (inputs are clamped to [0, 1]). With 4096 intervals the PQ EOTF is
/// within 3·10⁻⁴ relative error above 0.001 cd/m², and the inverse PQ EOTF, tabulated
/// over `s = Y^(1/4)`, within 3·10⁻⁵ of the `f32` curve (whose own rounding dominates):
/// a few hundredths of a 10-bit code (1/876).
#[derive(Clone, Debug, PartialEq)]
pub struct Lut1d {
    table: Vec<f32>,
}

/// The number of intervals of the transfer-function tables.
pub const LUT_INTERVALS: usize = 4096;

impl Lut1d {
    /// `f` tabulated at `x = k / n`, `k = 0..=n`.
    pub fn new(n: usize, f: impl Fn(f32) -> f32) -> Self {
        let n = n.max(1);
        Lut1d {
            table: (0..=n).map(|k| f(k as f32 / n as f32)).collect(),
        }
    }

    /// The interpolated value at `x` (clamped to [0, 1]; NaN reads as 0).
    #[inline]
    pub fn eval(&self, x: f32) -> f32 {
        let n = self.table.len() - 1;
        let t = if x.is_nan() {
            0.0
        } else {
            x.clamp(0.0, 1.0) * n as f32
        };
        let i = (t as usize).min(n - 1);
        let f = t - i as f32;
        self.table[i] + f * (self.table[i + 1] - self.table[i])
    }
}

/// The inverse PQ EOTF as a table over `s = (F / 10000)^(1/4)`, where the function is
/// smooth enough for linear interpolation; see [`Lut1d`].
#[derive(Clone, Debug, PartialEq)]
pub struct PqEncodeTable(Lut1d);

impl Default for PqEncodeTable {
    fn default() -> Self {
        PqEncodeTable(Lut1d::new(LUT_INTERVALS, |s| {
            pq_inverse_eotf(PQ_PEAK_NITS * (s * s) * (s * s))
        }))
    }
}

impl PqEncodeTable {
    /// [`pq_inverse_eotf`] of `nits` (clamped to [0, 10 000]).
    #[inline]
    pub fn encode(&self, nits: f32) -> f32 {
        self.0.eval((nits.max(0.0) / PQ_PEAK_NITS).sqrt().sqrt())
    }
}

/// CIE 1931 xy chromaticities of a set of RGB primaries and their white point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Chromaticities {
    /// The red primary's (x, y).
    pub red: [f64; 2],
    /// The green primary's (x, y).
    pub green: [f64; 2],
    /// The blue primary's (x, y).
    pub blue: [f64; 2],
    /// The white point's (x, y).
    pub white: [f64; 2],
}

/// D65, as BT.709 and BT.2020 round it.
const D65: [f64; 2] = [0.3127, 0.3290];

/// ITU-R BT.709 (and sRGB): the crate's own primaries.
pub const BT709: Chromaticities = Chromaticities {
    red: [0.640, 0.330],
    green: [0.300, 0.600],
    blue: [0.150, 0.060],
    white: D65,
};

/// ITU-R BT.2020 / BT.2100.
pub const BT2020: Chromaticities = Chromaticities {
    red: [0.708, 0.292],
    green: [0.170, 0.797],
    blue: [0.131, 0.046],
    white: D65,
};

/// Display P3 (SMPTE EG 432-1 primaries with a D65 white), the usual HDR10 mastering gamut.
pub const DISPLAY_P3: Chromaticities = Chromaticities {
    red: [0.680, 0.320],
    green: [0.265, 0.690],
    blue: [0.150, 0.060],
    white: D65,
};

/// SMPTE 170M (BT.601 525-line).
pub const SMPTE170M: Chromaticities = Chromaticities {
    red: [0.630, 0.340],
    green: [0.310, 0.595],
    blue: [0.155, 0.070],
    white: D65,
};

/// BT.470 B/G (BT.601 625-line).
pub const BT470BG: Chromaticities = Chromaticities {
    red: [0.640, 0.330],
    green: [0.290, 0.600],
    blue: [0.150, 0.060],
    white: D65,
};

impl Chromaticities {
    /// The matrix from linear RGB in these primaries to CIE XYZ, normalised so that RGB
    /// white (1, 1, 1) has `Y = 1` (SMPTE RP 177): the columns are the primaries' XYZ
    /// `(x/y, 1, (1−x−y)/y)`, each scaled by `S = P⁻¹ · W`.
    pub fn rgb_to_xyz(&self) -> DMat3 {
        let xyz = |c: [f64; 2]| DVec3::new(c[0] / c[1], 1.0, (1.0 - c[0] - c[1]) / c[1]);
        let p = DMat3::from_cols(xyz(self.red), xyz(self.green), xyz(self.blue));
        let s = p.inverse() * xyz(self.white);
        DMat3::from_cols(p.x_axis * s.x, p.y_axis * s.y, p.z_axis * s.z)
    }

    /// The matrix taking linear RGB in these primaries to linear RGB in `to`'s primaries
    /// (through XYZ; no chromatic adaptation, both whites being D65 here).
    pub fn conversion_to(&self, to: &Chromaticities) -> Mat3 {
        (to.rgb_to_xyz().inverse() * self.rgb_to_xyz()).as_mat3()
    }

    /// The luminance weights of these primaries: the Y row of [`Self::rgb_to_xyz`].
    pub fn luminance_weights(&self) -> Vec3 {
        self.rgb_to_xyz().row(1).as_vec3()
    }
}

/// The coefficients `K_R`, `K_B` of a non-constant-luminance Y′CbCr matrix.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct YcbcrCoefficients {
    /// The red weight of Y′.
    pub kr: f32,
    /// The blue weight of Y′.
    pub kb: f32,
}

/// BT.709 Y′CbCr.
pub const YCBCR_BT709: YcbcrCoefficients = YcbcrCoefficients {
    kr: 0.2126,
    kb: 0.0722,
};
/// BT.2020 / BT.2100 non-constant-luminance Y′CbCr.
pub const YCBCR_BT2020_NCL: YcbcrCoefficients = YcbcrCoefficients {
    kr: 0.2627,
    kb: 0.0593,
};
/// BT.601 Y′CbCr (SMPTE 170M, BT.470 B/G).
pub const YCBCR_BT601: YcbcrCoefficients = YcbcrCoefficients {
    kr: 0.299,
    kb: 0.114,
};

impl YcbcrCoefficients {
    /// R′G′B′ to (Y′, Cb, Cr): `Y′ = K_R R′ + K_G G′ + K_B B′`,
    /// `Cb = (B′ − Y′) / (2(1 − K_B))`, `Cr = (R′ − Y′) / (2(1 − K_R))`.
    #[inline]
    pub fn to_ycbcr(self, rgb: Vec3) -> Vec3 {
        let kg = 1.0 - self.kr - self.kb;
        let y = self.kr * rgb.x + kg * rgb.y + self.kb * rgb.z;
        Vec3::new(
            y,
            (rgb.z - y) / (2.0 * (1.0 - self.kb)),
            (rgb.x - y) / (2.0 * (1.0 - self.kr)),
        )
    }

    /// (Y′, Cb, Cr) to R′G′B′, the inverse of [`Self::to_ycbcr`].
    #[inline]
    pub fn to_rgb(self, ycc: Vec3) -> Vec3 {
        let kg = 1.0 - self.kr - self.kb;
        let r = ycc.x + 2.0 * (1.0 - self.kr) * ycc.z;
        let b = ycc.x + 2.0 * (1.0 - self.kb) * ycc.y;
        let g = (ycc.x - self.kr * r - self.kb * b) / kg;
        Vec3::new(r, g, b)
    }
}

/// Integer code of a normalised Y′ (`chroma = false`, [0, 1]) or Cb/Cr (`chroma = true`,
/// [−½, ½]) at `bits` per sample (BT.2100 Table 9): limited ("narrow") range
/// `round((219·E′ + 16) · 2^(n−8))`, `round((224·C + 128) · 2^(n−8))`; full range
/// `round((2^n − 1) · E′)`, `round((2^n − 1) · C + 2^(n−1))`. Clamped to `[0, 2^n − 1]`.
#[inline]
pub fn quantise(value: f32, bits: u32, full_range: bool, chroma: bool) -> u16 {
    let max = ((1u32 << bits) - 1) as f32;
    let scale = (1u32 << (bits - 8)) as f32;
    let code = match (full_range, chroma) {
        (false, false) => (219.0 * value + 16.0) * scale,
        (false, true) => (224.0 * value + 128.0) * scale,
        (true, false) => max * value,
        (true, true) => max * value + (1u32 << (bits - 1)) as f32,
    };
    (code.round()).clamp(0.0, max) as u16
}

/// The inverse of [`quantise`], without rounding: an integer code back to Y′ or Cb/Cr.
#[inline]
pub fn dequantise(code: f32, bits: u32, full_range: bool, chroma: bool) -> f32 {
    let max = ((1u32 << bits) - 1) as f32;
    let scale = (1u32 << (bits - 8)) as f32;
    match (full_range, chroma) {
        (false, false) => (code / scale - 16.0) / 219.0,
        (false, true) => (code / scale - 128.0) / 224.0,
        (true, false) => code / max,
        (true, true) => (code - (1u32 << (bits - 1)) as f32) / max,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    #[test]
    fn pq_anchors_and_round_trip() {
        assert_eq!(pq_eotf(0.0), 0.0);
        assert!((pq_eotf(1.0) - 10_000.0).abs() < 0.5);
        // 100 cd/m² sits at about 0.5081 in PQ, 1000 cd/m² at about 0.7518 (BT.2408 Table 1).
        assert!((pq_inverse_eotf(100.0) - 0.508_08).abs() < 1e-4);
        assert!((pq_inverse_eotf(1000.0) - 0.751_83).abs() < 1e-4);
        for i in 1..=100 {
            let e = i as f32 / 100.0;
            assert!((pq_inverse_eotf(pq_eotf(e)) - e).abs() < 2e-5, "{e}");
        }
    }

    #[test]
    fn tables_match_the_exact_curves() {
        let pq = Lut1d::new(LUT_INTERVALS, pq_eotf);
        let inv = PqEncodeTable::default();
        for k in 0..=20_000 {
            let e = k as f32 / 20_000.0;
            let exact = pq_eotf(e);
            if exact > 1e-3 {
                let rel = (pq.eval(e) - exact).abs() / exact;
                assert!(rel < 5e-4, "PQ at {e}: {rel}");
            }
            let nits = 10_000.0 * e.powi(4);
            let d = (inv.encode(nits) - pq_inverse_eotf(nits)).abs();
            assert!(d < 3e-5, "{nits}: {d}");
        }
        let hlg = Lut1d::new(LUT_INTERVALS, hlg_inverse_oetf);
        for k in 0..=1000 {
            let e = k as f32 / 1000.0;
            assert!(
                (hlg.eval(e) - hlg_inverse_oetf(e)).abs() < 1e-6,
                "HLG at {e}"
            );
        }
        assert_eq!(pq.eval(f32::NAN), 0.0);
        assert_eq!(pq.eval(2.0), pq_eotf(1.0));
    }

    #[test]
    fn hlg_anchors_and_round_trip() {
        // E′ = 1/2 is E = 1/12 on both branches; E′ = 1 is E = 1.
        assert!((hlg_inverse_oetf(0.5) - 1.0 / 12.0).abs() < 1e-7);
        assert!((hlg_inverse_oetf(1.0) - 1.0).abs() < 1e-5);
        for i in 0..=100 {
            let e = i as f32 / 100.0;
            assert!((hlg_oetf(hlg_inverse_oetf(e)) - e).abs() < 1e-5, "{e}");
        }
        // At the 1000 cd/m² reference the system gamma is 1.2 and white is 1000 cd/m².
        let w = BT2020.luminance_weights();
        assert!((hlg_system_gamma(1000.0) - 1.2).abs() < 1e-6);
        assert!(
            (hlg_ootf(Vec3::ONE, w, 1000.0) - Vec3::splat(1000.0))
                .abs()
                .max_element()
                < 0.1
        );
    }

    #[test]
    fn derived_matrices_match_the_standards() {
        // BT.2087: Rec. 709 → BT.2020.
        let m = BT709.conversion_to(&BT2020);
        let expected = [
            [0.6274, 0.3293, 0.0433],
            [0.0691, 0.9195, 0.0114],
            [0.0164, 0.0880, 0.8956],
        ];
        for (r, row) in expected.iter().enumerate() {
            for (c, &v) in row.iter().enumerate() {
                assert!((m.row(r)[c] - v).abs() < 1e-3, "({r}, {c})");
            }
        }
        // The luminance rows are the Y′CbCr weights.
        let w = BT2020.luminance_weights();
        assert!((w.x - 0.2627).abs() < 1e-4 && (w.z - 0.0593).abs() < 1e-4);
        let w = BT709.luminance_weights();
        assert!((w.x - 0.2126).abs() < 1e-4 && (w.z - 0.0722).abs() < 1e-4);
        // Round trip.
        let back = BT2020.conversion_to(&BT709) * m;
        assert!((back - glam::Mat3::IDENTITY).abs_diff_eq(glam::Mat3::ZERO, 1e-5));
    }

    #[test]
    fn ycbcr_and_quantisation_round_trip() {
        for k in [YCBCR_BT709, YCBCR_BT2020_NCL, YCBCR_BT601] {
            let rgb = Vec3::new(0.9, 0.2, 0.45);
            assert!((k.to_rgb(k.to_ycbcr(rgb)) - rgb).abs().max_element() < 1e-6);
            // White has no chroma.
            let white = k.to_ycbcr(Vec3::ONE);
            assert!(white.y.abs() < 1e-6 && white.z.abs() < 1e-6);
        }
        // 10-bit narrow range: black 64, white 940, chroma 64..960.
        assert_eq!(quantise(0.0, 10, false, false), 64);
        assert_eq!(quantise(1.0, 10, false, false), 940);
        assert_eq!(quantise(-0.5, 10, false, true), 64);
        assert_eq!(quantise(0.5, 10, false, true), 960);
        assert_eq!(quantise(0.0, 8, false, true), 128);
        for full in [false, true] {
            for code in [70u16, 500, 900] {
                let v = dequantise(code as f32, 10, full, false);
                assert_eq!(quantise(v, 10, full, false), code);
                let c = dequantise(code as f32, 10, full, true);
                assert_eq!(quantise(c, 10, full, true), code);
            }
        }
    }
}
