//! The FFmpeg (`ffmpeg-next`) helpers that the video decoder ([`crate::source::video`]) and
//! encoder ([`crate::output::video`]) share — file URLs and the mapping of FFmpeg's errors — and
//! the two picture conversions:
//!
//! * decoding, `Conversion`: a decoded picture's samples, as its pixel format and colour
//!   tags (transfer, primaries, matrix, range) define them, to linear Rec. 709 radiance;
//! * encoding, `yuv420` and `fill_plane`: radiance to Y′CbCr 4:2:0 codes, and codes into a
//!   picture's planes.
//!
//! The colour mathematics itself is in [`super::colour`].

use std::path::Path;

use ffmpeg::color::{Primaries, Range, Space, TransferCharacteristic};
use ffmpeg::format::Pixel;
use ffmpeg_next as ffmpeg;
use glam::{Mat3, Vec3};
use rayon::prelude::*;

use super::Transfer;
use super::colour::{self, YcbcrCoefficients};
use crate::error::{Error, Result};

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

/// FFmpeg's name of a pixel format (`yuv420p10le`).
pub(crate) fn pixel_name(format: Pixel) -> String {
    format
        .descriptor()
        .map(|d| d.name().to_owned())
        .unwrap_or_else(|| format!("{format:?}"))
}

/// The transfer an FFmpeg colour tag names; `None` for unspecified or unsupported tags.
pub(crate) fn transfer_from_tag(tag: TransferCharacteristic) -> Option<Transfer> {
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
pub(crate) struct ColourTags {
    pub(crate) format: Pixel,
    pub(crate) transfer: TransferCharacteristic,
    pub(crate) primaries: Primaries,
    pub(crate) space: Space,
    pub(crate) range: Range,
}

/// Everything needed to turn one picture's samples into linear Rec. 709 radiance.
#[derive(Clone, Debug)]
pub(crate) struct Conversion {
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
    /// The conversion for `tags`, or a description of what is not supported: with the
    /// `transfer` given instead of the tag's, PQ and HLG light divided by `nits_per_unit`, HLG
    /// shown on a display of `hlg_peak_nits`, linear integer samples multiplied by
    /// `linear_scale`.
    pub(crate) fn new(
        tags: ColourTags,
        transfer: Option<Transfer>,
        nits_per_unit: f32,
        hlg_peak_nits: f32,
        linear_scale: f32,
    ) -> std::result::Result<Self, String> {
        let layout = Layout::of(tags.format).ok_or_else(|| {
            format!(
                "pixel format {} (dynibl reads planar Y′CbCr of 8 to 16 bits, gbrp/gbrp16le/\
                 gbrpf32le and rgb48le/rgba64le)",
                pixel_name(tags.format)
            )
        })?;
        let transfer = match transfer {
            Some(t) => t,
            None => match transfer_from_tag(tags.transfer) {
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
            Transfer::Pq | Transfer::Hlg => 1.0 / nits_per_unit,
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
            hlg_peak_nits,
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
    pub(crate) fn convert(
        &self,
        picture: &ffmpeg::frame::Video,
        width: usize,
        texels: &mut [Vec3],
    ) {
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

/// One plane's samples, row-major, with its width and height.
pub(crate) type Plane = (Vec<u16>, usize, usize);

/// Converts pixels to Y′CbCr 4:2:0 codes at `bits` per sample, limited range. `pixel` maps a
/// radiance to (Y′, Cb, Cr) and a statistic (its `max(R, G, B)` in cd/m², for HDR10). Chroma is
/// sited as H.264/H.265 assume by default (left: horizontally on even luma columns, vertically
/// between rows): the filter is `[1 2 1]/4` across columns times `[1 1]/2` across the two rows.
/// Returns the Y, Cb, Cr planes and the statistic's maximum and sum.
pub(crate) fn yuv420(
    pixels: &[Vec3],
    w: usize,
    h: usize,
    bits: u32,
    pixel: impl Fn(Vec3) -> (Vec3, f32) + Sync,
) -> ([Plane; 3], (f32, f64)) {
    let (cw, ch) = (w / 2, h / 2);
    let mut y = vec![0u16; w * h];
    let mut cb = vec![0u16; cw * ch];
    let mut cr = vec![0u16; cw * ch];
    let stats = y
        .par_chunks_mut(2 * w)
        .zip(cb.par_chunks_mut(cw))
        .zip(cr.par_chunks_mut(cw))
        .enumerate()
        .map(|(pair, ((y_rows, cb_row), cr_row))| {
            let mut max = 0.0f32;
            let mut sum = 0.0f64;
            // The pair's two rows in Y′CbCr, and the vertical chroma average per column.
            let mut column_chroma = vec![glam::Vec2::ZERO; w];
            for dy in 0..2 {
                let src = &pixels[(2 * pair + dy) * w..(2 * pair + dy + 1) * w];
                for (i, &c) in src.iter().enumerate() {
                    let (ycc, stat) = pixel(c);
                    max = max.max(stat);
                    sum += stat as f64;
                    y_rows[dy * w + i] = colour::quantise(ycc.x, bits, false, false);
                    column_chroma[i] += 0.5 * glam::Vec2::new(ycc.y, ycc.z);
                }
            }
            for k in 0..cw {
                let centre = 2 * k;
                let left = centre.saturating_sub(1);
                let right = (centre + 1).min(w - 1);
                let c = 0.25 * column_chroma[left]
                    + 0.5 * column_chroma[centre]
                    + 0.25 * column_chroma[right];
                cb_row[k] = colour::quantise(c.x, bits, false, true);
                cr_row[k] = colour::quantise(c.y, bits, false, true);
            }
            (max, sum)
        })
        .reduce(|| (0.0, 0.0), |a, b| (a.0.max(b.0), a.1 + b.1));
    ([(y, w, h), (cb, cw, ch), (cr, cw, ch)], stats)
}

/// Copies `width × height` samples into plane `p` of `picture`, one byte each
/// (`bytes == 1`) or 16-bit little-endian.
pub(crate) fn fill_plane(
    picture: &mut ffmpeg::frame::Video,
    p: usize,
    data: &[u16],
    width: usize,
    height: usize,
    bytes: usize,
) {
    let stride = picture.stride(p);
    let dst = picture.data_mut(p);
    for (j, src) in data.chunks_exact(width).take(height).enumerate() {
        let row = &mut dst[j * stride..j * stride + width * bytes];
        if bytes == 1 {
            for (d, &s) in row.iter_mut().zip(src) {
                *d = s as u8;
            }
        } else {
            for (d, &s) in row.chunks_exact_mut(2).zip(src) {
                d.copy_from_slice(&s.to_le_bytes());
            }
        }
    }
}
