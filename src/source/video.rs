//! Recorded video files as an environment stream: [`VideoSource`] decodes a lat-long video with
//! FFmpeg (through `ffmpeg-next`) and turns every decoded picture into an [`EnvFrame`] of linear
//! Rec. 709 radiance.
//!
//! What a file's samples mean is read from its colour tags:
//!
//! * 10/12-bit Y′CbCr (HEVC, AV1, …) with the PQ (SMPTE ST 2084) or HLG (ARIB STD-B67)
//!   transfer: the samples are converted from Y′CbCr (BT.2020 non-constant luminance, BT.709 or
//!   BT.601 coefficients; limited or full range) to R′G′B′, through the transfer's EOTF to
//!   display light in cd/m², from the stream's primaries to Rec. 709, and divided by
//!   [`VideoSourceOptions::nits_per_unit`] (default 100, the convention of FFmpeg's `zscale`:
//!   linear 1.0 is 100 cd/m², so PQ's 10 000 cd/m² peak becomes 100.0). Colours outside the
//!   Rec. 709 gamut come out with negative channels; the filter stage clamps them. HLG is
//!   shown as BT.2100 prescribes: the inverse OETF, then the OOTF on luminance with the system
//!   gamma of a [`VideoSourceOptions::hlg_peak_nits`] display (1.2 at 1000 cd/m²). For greys
//!   this is what `zscale` gives; `zscale` (zimg) applies the gamma per channel, so its
//!   saturated HLG colours differ.
//! * FFV1 and other RGB streams (`gbrpf32le`, `gbrp16le`, `rgb48le`, …) are taken as they are:
//!   floats unchanged, integers as `value / (2^bits − 1)`, with no transfer unless the stream is
//!   tagged with one. A stream written by dynibl's own FFV1 encoder carries a
//!   [`LINEAR_SCALE_TAG`] metadata entry by which integer samples are multiplied back.
//! * SDR Y′CbCr (BT.709 or sRGB transfer) decodes to display-relative light, 1.0 being the
//!   reference white.
//!
//! Frame numbers and times come from the stream's timestamps: `time = (pts − start) · time_base`
//! and `index = round(time · frame_rate)`. A file that ends before the length its container
//! declares (a truncated download, a recording cut short) yields every frame before the cut and
//! then an error naming the file.
//!
//! The colour mathematics, which does no I/O, is in [`colour`].

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use ffmpeg::color::{Primaries, Range, Space, TransferCharacteristic};
use ffmpeg::format::Pixel;
use ffmpeg_next as ffmpeg;
use glam::{Mat3, Vec3};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::frame::EnvFrame;

use self::colour::YcbcrCoefficients;
use super::EnvSource;
use super::pattern::FrameRange;

/// Transfer functions and colour matrices of HDR video: PQ, HLG, the BT.1886 and sRGB SDR
/// curves, RGB↔XYZ matrices derived from primaries, and Y′CbCr coefficients. Pure functions,
/// no I/O.
///
/// ## References
/// * SMPTE ST 2084:2014, *High Dynamic Range Electro-Optical Transfer Function of Mastering
///   Reference Displays* (the PQ curve).
/// * ARIB STD-B67 (2015), *Essential Parameter Values for the Extended Image Dynamic Range
///   Television System*, and ITU-R BT.2100-2 (2018), *Image parameter values for high dynamic
///   range television*, Tables 4–6 (PQ and HLG, the HLG OOTF and its system gamma, Y′CbCr).
/// * ITU-R BT.2020-2 (primaries, non-constant-luminance Y′CbCr), ITU-R BT.709-6, ITU-R BT.1886
///   (the SDR reference EOTF), SMPTE RP 177-1993 (deriving RGB→XYZ from chromaticities),
///   ITU-R BT.2087 (the Rec. 709 → BT.2020 conversion this derivation reproduces).
pub mod colour {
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
}

/// The name of the stream metadata entry by which dynibl's FFV1 encoder records the scale of
/// its 16-bit samples: linear radiance = `code / 65535 · scale`.
pub const LINEAR_SCALE_TAG: &str = "DYNIBL_LINEAR_SCALE";

/// The container extensions [`crate::source::open`] hands to [`VideoSource`].
pub const VIDEO_EXTENSIONS: [&str; 5] = ["mp4", "mkv", "mov", "webm", "nut"];

/// Whether `path` has one of the [`VIDEO_EXTENSIONS`] (any case).
pub fn has_video_extension(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| VIDEO_EXTENSIONS.iter().any(|v| e.eq_ignore_ascii_case(v)))
}

/// A transfer function (opto-electronic or electro-optical curve) of a video signal.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Transfer {
    /// Linear light: samples are radiance as they are.
    Linear,
    /// SMPTE ST 2084 (PQ), absolute: code 1.0 is 10 000 cd/m².
    Pq,
    /// ARIB STD-B67 (HLG), relative, shown through the BT.2100 OOTF on a display of
    /// [`VideoSourceOptions::hlg_peak_nits`].
    Hlg,
    /// SDR through the BT.1886 EOTF (`V^2.4`), 1.0 = reference white (BT.709, SMPTE 170M,
    /// BT.2020 SDR tags).
    Bt1886,
    /// SDR through the sRGB EOTF (IEC 61966-2-1), 1.0 = reference white.
    Srgb,
}

impl Transfer {
    /// The transfer an FFmpeg colour tag names; `None` for unspecified or unsupported tags.
    fn from_tag(tag: TransferCharacteristic) -> Option<Transfer> {
        use TransferCharacteristic as T;
        match tag {
            T::Linear => Some(Transfer::Linear),
            T::SMPTE2084 => Some(Transfer::Pq),
            T::ARIB_STD_B67 => Some(Transfer::Hlg),
            T::BT709 | T::SMPTE170M | T::BT2020_10 | T::BT2020_12 => Some(Transfer::Bt1886),
            T::IEC61966_2_1 => Some(Transfer::Srgb),
            _ => None,
        }
    }

    /// Whether the transfer's signal is absolute display light in cd/m² after the EOTF.
    fn is_absolute(self) -> bool {
        matches!(self, Transfer::Pq | Transfer::Hlg)
    }
}

/// How [`VideoSource`] interprets a file.
#[derive(Clone, Debug, PartialEq)]
pub struct VideoSourceOptions {
    /// Display luminance (cd/m²) that one linear unit stands for, for PQ and HLG streams
    /// (default 100, as FFmpeg's `zscale`: PQ 10 000 cd/m² → 100.0).
    pub nits_per_unit: f32,
    /// Peak luminance of the nominal HLG display, which sets the OOTF's gain and system gamma
    /// (default 1000 cd/m², BT.2100's reference, where γ = 1.2).
    pub hlg_peak_nits: f32,
    /// The transfer to assume instead of the stream's tag (needed for untagged Y′CbCr).
    pub transfer: Option<Transfer>,
    /// The frame numbers to yield (default: every frame). Other frames are decoded and
    /// skipped; decoding stops after the last one.
    pub frames: Option<FrameRange>,
}

impl Default for VideoSourceOptions {
    fn default() -> Self {
        VideoSourceOptions {
            nits_per_unit: 100.0,
            hlg_peak_nits: 1000.0,
            transfer: None,
            frames: None,
        }
    }
}

/// How the samples of a pixel format are laid out in memory.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Layout {
    /// Planar Y′, Cb, Cr; `bits` per sample (one byte up to 8, else 16-bit little-endian);
    /// chroma subsampled by `2^log2_w × 2^log2_h`; `full` for the JPEG-range formats.
    Yuv {
        bits: u32,
        log2_w: u32,
        log2_h: u32,
        full: bool,
    },
    /// Planar G, B, R (an alpha plane is ignored), integer samples as in `Yuv`.
    Gbr { bits: u32 },
    /// Planar G, B, R (alpha ignored), 32-bit little-endian floats.
    GbrF32,
    /// Packed R, G, B (alpha ignored), 16-bit little-endian, `components` per pixel.
    Rgb16 { components: usize },
}

impl Layout {
    fn of(format: Pixel) -> Option<Layout> {
        use Pixel as P;
        let yuv = |bits, log2_w, log2_h, full| Layout::Yuv {
            bits,
            log2_w,
            log2_h,
            full,
        };
        Some(match format {
            P::YUV420P => yuv(8, 1, 1, false),
            P::YUV422P => yuv(8, 1, 0, false),
            P::YUV444P => yuv(8, 0, 0, false),
            P::YUVJ420P => yuv(8, 1, 1, true),
            P::YUVJ422P => yuv(8, 1, 0, true),
            P::YUVJ444P => yuv(8, 0, 0, true),
            P::YUV420P10LE => yuv(10, 1, 1, false),
            P::YUV422P10LE => yuv(10, 1, 0, false),
            P::YUV444P10LE => yuv(10, 0, 0, false),
            P::YUV420P12LE => yuv(12, 1, 1, false),
            P::YUV422P12LE => yuv(12, 1, 0, false),
            P::YUV444P12LE => yuv(12, 0, 0, false),
            P::YUV420P16LE => yuv(16, 1, 1, false),
            P::YUV444P16LE => yuv(16, 0, 0, false),
            P::GBRP => Layout::Gbr { bits: 8 },
            P::GBRP10LE => Layout::Gbr { bits: 10 },
            P::GBRP12LE => Layout::Gbr { bits: 12 },
            P::GBRP16LE | P::GBRAP16LE => Layout::Gbr { bits: 16 },
            P::GBRPF32LE | P::GBRAPF32LE => Layout::GbrF32,
            P::RGB48LE => Layout::Rgb16 { components: 3 },
            P::RGBA64LE => Layout::Rgb16 { components: 4 },
            _ => return None,
        })
    }

    fn is_rgb(self) -> bool {
        !matches!(self, Layout::Yuv { .. })
    }
}

/// The colour tags of a decoded picture, which select its [`Conversion`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct ColourTags {
    format: Pixel,
    transfer: TransferCharacteristic,
    primaries: Primaries,
    space: Space,
    range: Range,
}

/// Everything needed to turn one picture's samples into linear Rec. 709 radiance.
#[derive(Clone, Debug)]
struct Conversion {
    layout: Layout,
    full_range: bool,
    ycbcr: YcbcrCoefficients,
    transfer: Transfer,
    to_rec709: Mat3,
    luminance_weights: Vec3,
    hlg_peak_nits: f32,
    /// The transfer's EOTF (PQ: to cd/m²; HLG: the inverse OETF, to scene light), tabulated;
    /// `None` for linear streams.
    eotf: Option<colour::Lut1d>,
    /// Applied last: `1 / nits_per_unit` for PQ/HLG, the linear-scale tag for linear streams.
    scale: f32,
}

impl Conversion {
    /// The conversion for `tags`, or a description of what is not supported.
    fn new(
        tags: ColourTags,
        opts: &VideoSourceOptions,
        linear_scale: f32,
    ) -> std::result::Result<Self, String> {
        let layout = Layout::of(tags.format).ok_or_else(|| {
            format!(
                "pixel format {} (dynibl reads planar Y′CbCr of 8 to 16 bits, gbrp/gbrp16le/\
                 gbrpf32le and rgb48le/rgba64le)",
                pixel_name(tags.format)
            )
        })?;
        let transfer = match opts.transfer {
            Some(t) => t,
            None => match Transfer::from_tag(tags.transfer) {
                Some(t) => t,
                None if tags.transfer == TransferCharacteristic::Unspecified && layout.is_rgb() => {
                    Transfer::Linear
                }
                None if tags.transfer == TransferCharacteristic::Unspecified => {
                    return Err("the Y′CbCr stream has no transfer tag; tag it (ffmpeg \
                                -color_trc smpte2084, arib-std-b67, …) or give the transfer"
                        .into());
                }
                None => return Err(format!("transfer characteristic {:?}", tags.transfer)),
            },
        };
        let primaries = match tags.primaries {
            Primaries::BT709 => colour::BT709,
            Primaries::BT2020 => colour::BT2020,
            Primaries::SMPTE432 => colour::DISPLAY_P3,
            Primaries::SMPTE170M | Primaries::SMPTE240M => colour::SMPTE170M,
            Primaries::BT470BG => colour::BT470BG,
            Primaries::Unspecified if transfer.is_absolute() => colour::BT2020,
            Primaries::Unspecified => colour::BT709,
            other => return Err(format!("colour primaries {other:?}")),
        };
        // RGB streams have no matrix; their tag (usually `gbr`) is not consulted.
        let ycbcr = match tags.space {
            _ if layout.is_rgb() => colour::YCBCR_BT709,
            Space::BT2020NCL => colour::YCBCR_BT2020_NCL,
            Space::BT709 => colour::YCBCR_BT709,
            Space::BT470BG | Space::SMPTE170M => colour::YCBCR_BT601,
            Space::Unspecified if primaries == colour::BT2020 => colour::YCBCR_BT2020_NCL,
            Space::Unspecified => colour::YCBCR_BT709,
            other => return Err(format!("colour matrix {other:?}")),
        };
        let full_range = match layout {
            Layout::Yuv { full, .. } => full || tags.range == Range::JPEG,
            _ => true,
        };
        let scale = match transfer {
            Transfer::Pq | Transfer::Hlg => 1.0 / opts.nits_per_unit,
            Transfer::Linear => linear_scale,
            Transfer::Bt1886 | Transfer::Srgb => 1.0,
        };
        let eotf = match transfer {
            Transfer::Linear => None,
            Transfer::Pq => Some(colour::Lut1d::new(colour::LUT_INTERVALS, colour::pq_eotf)),
            Transfer::Hlg => Some(colour::Lut1d::new(
                colour::LUT_INTERVALS,
                colour::hlg_inverse_oetf,
            )),
            Transfer::Bt1886 => Some(colour::Lut1d::new(
                colour::LUT_INTERVALS,
                colour::bt1886_eotf,
            )),
            Transfer::Srgb => Some(colour::Lut1d::new(
                colour::LUT_INTERVALS,
                crate::output::tonemap::srgb_decode,
            )),
        };
        Ok(Conversion {
            eotf,
            layout,
            full_range,
            ycbcr,
            transfer,
            // Exactly the identity for Rec. 709, so that linear samples pass bit for bit.
            to_rec709: if primaries == colour::BT709 {
                Mat3::IDENTITY
            } else {
                primaries.conversion_to(&colour::BT709)
            },
            luminance_weights: primaries.luminance_weights(),
            hlg_peak_nits: opts.hlg_peak_nits,
            scale,
        })
    }

    /// Non-linear R′G′B′ (or linear RGB for a linear stream) to Rec. 709 radiance: the EOTF,
    /// the primaries matrix, the scale.
    #[inline]
    fn radiance(&self, signal: Vec3) -> Vec3 {
        let light = match (&self.eotf, self.transfer) {
            (None, _) | (_, Transfer::Linear) => signal,
            (Some(eotf), Transfer::Hlg) => colour::hlg_ootf(
                signal.map(|v| eotf.eval(v)),
                self.luminance_weights,
                self.hlg_peak_nits,
            ),
            (Some(eotf), _) => signal.map(|v| eotf.eval(v)),
        };
        (self.to_rec709 * light) * self.scale
    }

    /// Converts a whole picture into `texels` (row-major, `width × height`), rows in parallel.
    fn convert(&self, picture: &ffmpeg::frame::Video, width: usize, texels: &mut [Vec3]) {
        let planes: Vec<(&[u8], usize)> = (0..picture.planes().min(3))
            .map(|p| (picture.data(p), picture.stride(p)))
            .collect();
        let row = |p: usize, j: usize| -> &[u8] {
            let (data, stride) = planes[p];
            &data[j * stride..]
        };
        texels
            .par_chunks_mut(width)
            .enumerate()
            .for_each(|(j, out)| match self.layout {
                Layout::Yuv {
                    bits,
                    log2_w,
                    log2_h,
                    ..
                } => {
                    let (ry, rcb, rcr) = (row(0, j), row(1, j >> log2_h), row(2, j >> log2_h));
                    for (i, t) in out.iter_mut().enumerate() {
                        let c = i >> log2_w;
                        let ycc = Vec3::new(
                            colour::dequantise(
                                int_sample(ry, i, bits),
                                bits,
                                self.full_range,
                                false,
                            ),
                            colour::dequantise(
                                int_sample(rcb, c, bits),
                                bits,
                                self.full_range,
                                true,
                            ),
                            colour::dequantise(
                                int_sample(rcr, c, bits),
                                bits,
                                self.full_range,
                                true,
                            ),
                        );
                        let mut rgb = self.ycbcr.to_rgb(ycc);
                        if self.transfer != Transfer::Linear {
                            rgb = rgb.clamp(Vec3::ZERO, Vec3::ONE);
                        }
                        *t = self.radiance(rgb);
                    }
                }
                Layout::Gbr { bits } => {
                    let max = ((1u32 << bits) - 1) as f32;
                    let (rg, rb, rr) = (row(0, j), row(1, j), row(2, j));
                    for (i, t) in out.iter_mut().enumerate() {
                        let rgb = Vec3::new(
                            int_sample(rr, i, bits),
                            int_sample(rg, i, bits),
                            int_sample(rb, i, bits),
                        ) / max;
                        *t = self.radiance(rgb);
                    }
                }
                Layout::GbrF32 => {
                    let (rg, rb, rr) = (row(0, j), row(1, j), row(2, j));
                    for (i, t) in out.iter_mut().enumerate() {
                        let f = |r: &[u8]| {
                            f32::from_le_bytes([r[4 * i], r[4 * i + 1], r[4 * i + 2], r[4 * i + 3]])
                        };
                        *t = self.radiance(Vec3::new(f(rr), f(rg), f(rb)));
                    }
                }
                Layout::Rgb16 { components } => {
                    let r = row(0, j);
                    for (i, t) in out.iter_mut().enumerate() {
                        let k = i * components;
                        let rgb = Vec3::new(
                            int_sample(r, k, 16),
                            int_sample(r, k + 1, 16),
                            int_sample(r, k + 2, 16),
                        ) / 65535.0;
                        *t = self.radiance(rgb);
                    }
                }
            });
    }
}

/// Sample `i` of a row of integer samples: one byte up to 8 bits, else 16-bit little-endian.
#[inline]
fn int_sample(row: &[u8], i: usize, bits: u32) -> f32 {
    if bits <= 8 {
        row[i] as f32
    } else {
        u16::from_le_bytes([row[2 * i], row[2 * i + 1]]) as f32
    }
}

fn pixel_name(format: Pixel) -> String {
    format
        .descriptor()
        .map(|d| d.name().to_owned())
        .unwrap_or_else(|| format!("{format:?}"))
}

/// Where the decoder stands.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum State {
    /// Packets are still being read from the file.
    Reading,
    /// The end of the file (or a read error) was reached; the decoder is being drained.
    Draining,
    /// Nothing more will come.
    Done,
}

/// A video file decoded frame by frame into lat-long [`EnvFrame`]s of linear Rec. 709
/// radiance; see the [module docs](self) for how samples are interpreted.
pub struct VideoSource {
    path: PathBuf,
    input: ffmpeg::format::context::Input,
    decoder: ffmpeg::decoder::Video,
    stream_index: usize,
    /// Seconds per timestamp tick.
    time_base: f64,
    /// The timestamp of time 0 (the stream's start time, else the first frame's).
    origin: Option<i64>,
    frame_rate: f64,
    size: (u32, u32),
    /// Frames the container declares, if it does.
    declared_frames: Option<usize>,
    /// Frames decoded so far (yielded or skipped).
    decoded: usize,
    /// Frame numbers still wanted, when a range was given.
    wanted: Option<BTreeSet<i64>>,
    last_index: Option<i64>,
    state: State,
    /// A read error to report once the decoder is drained.
    pending: Option<Error>,
    /// A packet the decoder refused until its pictures are taken.
    held_packet: Option<ffmpeg::Packet>,
    consecutive_errors: usize,
    linear_scale: f32,
    options: VideoSourceOptions,
    conversion: Option<(ColourTags, Conversion)>,
    codec_name: String,
    transfer_name: String,
}

impl std::fmt::Debug for VideoSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VideoSource")
            .field("path", &self.path)
            .field("size", &self.size)
            .field("frame_rate", &self.frame_rate)
            .field("decoded", &self.decoded)
            .finish_non_exhaustive()
    }
}

/// Frames with more consecutive decode errors than this end the stream.
const MAX_CONSECUTIVE_ERRORS: usize = 32;

/// A path as FFmpeg's C API takes it, always through the `file:` protocol (so that a name with
/// a colon is not taken for a URL).
pub(crate) fn ffmpeg_file_url(path: &Path) -> Result<String> {
    let s = path
        .to_str()
        .filter(|s| !s.contains('\0'))
        .ok_or_else(|| Error::invalid(path, "FFmpeg needs a UTF-8 path without NUL bytes"))?;
    Ok(format!("file:{s}"))
}

/// An FFmpeg error that came from the operating system (a missing file, a permission) as
/// [`Error::Io`], anything else as [`Error::InvalidFile`] with `context`.
pub(crate) fn ffmpeg_error(path: &Path, context: &str, e: ffmpeg::Error) -> Error {
    use ffmpeg::error::{EACCES, EISDIR, ENOENT, ENOSPC, EPERM};
    match e {
        ffmpeg::Error::Other { errno }
            if [ENOENT, EACCES, EPERM, EISDIR, ENOSPC].contains(&errno) =>
        {
            Error::io(path, std::io::Error::from_raw_os_error(errno))
        }
        e => Error::invalid(path, format!("{context}: {e}")),
    }
}

impl VideoSource {
    /// Opens the video file at `path` and its best video stream.
    ///
    /// # Errors
    /// [`Error::Io`] when the file cannot be read; [`Error::InvalidFile`] when FFmpeg does not
    /// recognise it as media or it has no video stream; [`Error::NotSupported`] for a codec
    /// without a decoder, a pixel format, transfer, primaries or matrix that dynibl cannot
    /// convert; [`Error::Config`] for non-positive luminance options.
    pub fn open(path: impl AsRef<Path>, options: VideoSourceOptions) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        for (name, v) in [
            ("nits per unit", options.nits_per_unit),
            ("HLG peak luminance", options.hlg_peak_nits),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::config(
                    name,
                    format!("{v} must be a positive number"),
                ));
            }
        }
        ffmpeg::init().map_err(|e| ffmpeg_error(&path, "initialising FFmpeg", e))?;
        // FFmpeg would report a missing file as a generic error on some builds; ask the OS.
        std::fs::metadata(&path).map_err(|e| Error::io(&path, e))?;
        let url = ffmpeg_file_url(&path)?;
        let input = ffmpeg::format::input(&url)
            .map_err(|e| ffmpeg_error(&path, "not a video file FFmpeg can read", e))?;
        let stream = input
            .streams()
            .best(ffmpeg::media::Type::Video)
            .ok_or_else(|| Error::invalid(&path, "the file has no video stream"))?;
        let stream_index = stream.index();
        let time_base = f64::from(stream.time_base());
        let rate = [stream.avg_frame_rate(), stream.rate()]
            .into_iter()
            .map(f64::from)
            .find(|r| r.is_finite() && *r > 0.0);
        let frame_rate = rate.unwrap_or(30.0);
        let origin =
            (stream.start_time() != ffmpeg::ffi::AV_NOPTS_VALUE).then(|| stream.start_time());
        let declared_frames = if stream.frames() > 0 {
            Some(stream.frames() as usize)
        } else if stream.duration() > 0 && time_base > 0.0 {
            Some((stream.duration() as f64 * time_base * frame_rate).round() as usize)
        } else if input.duration() > 0 {
            Some((input.duration() as f64 / 1e6 * frame_rate).round() as usize)
        } else {
            None
        };
        let linear_scale = stream
            .metadata()
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(LINEAR_SCALE_TAG))
            .and_then(|(_, v)| v.trim().parse::<f32>().ok())
            .filter(|s| s.is_finite() && *s > 0.0)
            .unwrap_or(1.0);
        let parameters = stream.parameters();
        let codec_id = parameters.id();
        let mut context = ffmpeg::codec::context::Context::from_parameters(parameters)
            .map_err(|e| ffmpeg_error(&path, "reading the stream's codec parameters", e))?;
        context.set_threading(ffmpeg::threading::Config::kind(
            ffmpeg::threading::Type::Frame,
        ));
        let decoder = context.decoder().video().map_err(|e| Error::NotSupported {
            path: path.clone(),
            frame: None,
            reason: format!("no decoder for codec {codec_id:?}: {e}"),
        })?;
        let (width, height) = (decoder.width(), decoder.height());
        if width == 0 || height == 0 {
            return Err(Error::invalid(&path, "the video stream has no frame size"));
        }
        let tags = ColourTags {
            format: decoder.format(),
            transfer: decoder.color_transfer_characteristic(),
            primaries: decoder.color_primaries(),
            space: decoder.color_space(),
            range: decoder.color_range(),
        };
        // Check the stream's declared format now, so that an unusable file fails at open.
        let conversion = if tags.format == Pixel::None {
            None
        } else {
            let c = Conversion::new(tags, &options, linear_scale).map_err(|reason| {
                Error::NotSupported {
                    path: path.clone(),
                    frame: None,
                    reason,
                }
            })?;
            Some((tags, c))
        };
        let wanted = options.frames.as_ref().map(|r| r.iter().collect());
        Ok(VideoSource {
            codec_name: decoder
                .codec()
                .map(|c| c.name().to_owned())
                .unwrap_or_else(|| format!("{codec_id:?}")),
            transfer_name: format!("{:?}", tags.transfer),
            path,
            input,
            decoder,
            stream_index,
            time_base,
            origin,
            frame_rate,
            size: (width, height),
            declared_frames,
            decoded: 0,
            wanted,
            last_index: None,
            state: State::Reading,
            pending: None,
            held_packet: None,
            consecutive_errors: 0,
            linear_scale,
            options,
            conversion,
        })
    }

    /// The file being decoded.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The number of frames the container declares, if it declares one.
    pub fn declared_frames(&self) -> Option<usize> {
        self.declared_frames
    }

    /// The scale integer samples of a linear stream are multiplied by (from the
    /// [`LINEAR_SCALE_TAG`] metadata; 1 without it).
    pub fn linear_scale(&self) -> f32 {
        self.linear_scale
    }

    fn frame_error(&self, frame: i64, reason: String) -> Error {
        Error::InvalidFile {
            path: self.path.clone(),
            frame: Some(frame),
            reason,
        }
    }

    /// The number the next frame would get if it has no timestamp.
    fn next_index(&self) -> i64 {
        self.last_index.map_or(0, |i| i + 1)
    }

    /// Converts a decoded picture into an [`EnvFrame`].
    fn convert_picture(&mut self, picture: &ffmpeg::frame::Video) -> Result<EnvFrame> {
        let (index, time) = match picture.timestamp().or(picture.pts()) {
            Some(ts) => {
                let origin = *self.origin.get_or_insert(ts);
                let time = (ts - origin) as f64 * self.time_base;
                ((time * self.frame_rate).round() as i64, time)
            }
            None => {
                let i = self.next_index();
                (i, i as f64 / self.frame_rate)
            }
        };
        self.last_index = Some(index);
        if picture.is_corrupt() {
            return Err(self.frame_error(
                index,
                "the decoder reports the frame as damaged (concealed errors)".into(),
            ));
        }
        let (w, h) = (picture.width(), picture.height());
        if (w, h) != self.size {
            return Err(Error::SizeMismatch {
                path: self.path.clone(),
                frame: index,
                expected: self.size,
                actual: (w, h),
            });
        }
        let tags = ColourTags {
            format: picture.format(),
            transfer: picture.color_transfer_characteristic(),
            primaries: picture.color_primaries(),
            space: picture.color_space(),
            range: picture.color_range(),
        };
        if self.conversion.as_ref().is_none_or(|(t, _)| *t != tags) {
            let c = Conversion::new(tags, &self.options, self.linear_scale).map_err(|reason| {
                Error::NotSupported {
                    path: self.path.clone(),
                    frame: Some(index),
                    reason,
                }
            })?;
            self.conversion = Some((tags, c));
        }
        let (_, conversion) = self.conversion.as_ref().expect("set just above");
        let mut texels = vec![Vec3::ZERO; w as usize * h as usize];
        conversion.convert(picture, w as usize, &mut texels);
        Ok(EnvFrame::new(index, time, w, h, texels))
    }

    /// The next decoded picture, `Ok(None)` at the end of the stream.
    fn next_picture(&mut self) -> Result<Option<ffmpeg::frame::Video>> {
        let mut picture = ffmpeg::frame::Video::empty();
        loop {
            if self.state == State::Done {
                return Ok(None);
            }
            match self.decoder.receive_frame(&mut picture) {
                Ok(()) => {
                    self.consecutive_errors = 0;
                    self.decoded += 1;
                    return Ok(Some(picture));
                }
                Err(ffmpeg::Error::Other { errno }) if errno == ffmpeg::error::EAGAIN => {
                    if self.state == State::Draining {
                        // A drained decoder asks for no more input; treat it as the end.
                        return self.end_of_stream();
                    }
                }
                Err(ffmpeg::Error::Eof) => return self.end_of_stream(),
                Err(e) => return Err(self.decode_error(e)),
            }
            // The decoder needs input: feed it the next packet of our stream (or the one it
            // refused while it still had pictures to give).
            let (packet, read) = match self.held_packet.take() {
                Some(p) => (p, Ok(())),
                None => {
                    let mut p = ffmpeg::Packet::empty();
                    let r = p.read(&mut self.input);
                    (p, r)
                }
            };
            match read {
                Ok(()) if packet.stream() == self.stream_index => {
                    match self.decoder.send_packet(&packet) {
                        Ok(()) => {}
                        Err(ffmpeg::Error::Other { errno }) if errno == ffmpeg::error::EAGAIN => {
                            self.held_packet = Some(packet);
                        }
                        Err(e) => return Err(self.decode_error(e)),
                    }
                }
                Ok(()) => {}
                Err(e) => {
                    if e != ffmpeg::Error::Eof {
                        let frame = self.next_index();
                        self.pending = Some(self.frame_error(
                            frame,
                            format!("reading failed after {} frames: {e}", self.decoded),
                        ));
                    }
                    self.state = State::Draining;
                    // An error here only means the decoder had already been told.
                    let _ = self.decoder.send_eof();
                }
            }
        }
    }

    /// A decode failure, naming the frame; the stream ends after too many in a row.
    fn decode_error(&mut self, e: ffmpeg::Error) -> Error {
        self.consecutive_errors += 1;
        if self.consecutive_errors > MAX_CONSECUTIVE_ERRORS {
            self.state = State::Done;
        }
        let frame = self.next_index();
        self.frame_error(frame, format!("decoding failed: {e}"))
    }

    /// The decoder is drained: report a pending read error or a truncation, then end.
    fn end_of_stream(&mut self) -> Result<Option<ffmpeg::frame::Video>> {
        self.state = State::Done;
        if let Some(e) = self.pending.take() {
            return Err(e);
        }
        if let Some(wanted) = &mut self.wanted {
            // Frames asked for that the stream never reached.
            return match wanted.pop_first() {
                Some(frame) => {
                    wanted.clear();
                    Err(Error::MissingFrame {
                        path: self.path.clone(),
                        frame,
                    })
                }
                None => Ok(None),
            };
        }
        match self.declared_frames {
            Some(n) if self.decoded < n => Err(self.frame_error(
                self.next_index(),
                format!(
                    "the stream ends after {} frames but the container declares {n}: \
                     the file is truncated or damaged",
                    self.decoded
                ),
            )),
            _ => Ok(None),
        }
    }
}

impl EnvSource for VideoSource {
    fn next_frame(&mut self) -> Result<Option<EnvFrame>> {
        loop {
            if self.wanted.as_ref().is_some_and(|w| w.is_empty()) {
                self.state = State::Done;
                return Ok(None);
            }
            let Some(picture) = self.next_picture()? else {
                return Ok(None);
            };
            let frame = self.convert_picture(&picture)?;
            match &mut self.wanted {
                Some(wanted) => {
                    if wanted.remove(&frame.index) {
                        return Ok(Some(frame));
                    }
                    // Frames past the last wanted one are never needed.
                    if wanted.last().is_some_and(|&last| frame.index > last) {
                        wanted.clear();
                    }
                }
                None => return Ok(Some(frame)),
            }
        }
    }

    fn frame_rate(&self) -> f64 {
        self.frame_rate
    }

    fn len_hint(&self) -> Option<usize> {
        match &self.wanted {
            Some(w) => Some(w.len()),
            None => self.declared_frames.map(|n| n.saturating_sub(self.decoded)),
        }
    }

    fn describe(&self) -> String {
        let frames = self
            .declared_frames
            .map_or_else(|| "unknown length".to_owned(), |n| format!("{n} frames"));
        let format = self
            .conversion
            .as_ref()
            .map_or_else(String::new, |(t, _)| format!(" {}", pixel_name(t.format)));
        format!(
            "video {}: {}{} {}x{}, transfer {}, {frames} at {:.3} fps",
            self.path.display(),
            self.codec_name,
            format,
            self.size.0,
            self.size.1,
            self.transfer_name,
            self.frame_rate
        )
    }

    fn size(&self) -> Option<(u32, u32)> {
        Some(self.size)
    }
}

#[cfg(test)]
mod tests {
    use super::colour::*;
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
