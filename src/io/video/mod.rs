//! HDR video: what dynibl's video files hold and how their samples become light.
//!
//! * [`colour`]: the colour mathematics — PQ, HLG and BT.1886 curves, primaries and the
//!   matrices between them, Y′CbCr coefficients and quantisation. Pure functions, no FFmpeg.
//! * `ffmpeg` (crate-internal): the FFmpeg (`ffmpeg-next`) helpers that decoding and encoding
//!   share — file URLs and errors — with the conversion of a decoded picture to linear Rec. 709
//!   radiance and the Y′CbCr 4:2:0 planes of an encoded one.
//! * here: the [`Transfer`] functions a stream may carry, the container extensions read as
//!   video, and the linear 16-bit encoding of dynibl's FFV1 files ([`quantise_linear`],
//!   [`LINEAR_SCALE_TAG`]).
//!
//! The decoder and encoder that drive FFmpeg's codecs frame by frame are the stream adapters
//! [`crate::source::video::VideoSource`] and [`crate::output::video::VideoSink`].

pub mod colour;
pub(crate) mod ffmpeg;

use std::path::Path;

/// The name of the stream metadata entry by which dynibl's FFV1 encoder records the scale of
/// its 16-bit samples: linear radiance = `code / 65535 · scale`.
pub const LINEAR_SCALE_TAG: &str = "DYNIBL_LINEAR_SCALE";

/// FFV1's code of one linear channel: `round(clamp(v / scale, 0, 1) · 65535)`, non-finite
/// values as 0.
#[inline]
pub fn quantise_linear(v: f32, scale: f32) -> u16 {
    if v.is_finite() {
        ((v / scale).clamp(0.0, 1.0) * 65535.0).round() as u16
    } else {
        0
    }
}

/// The container extensions [`crate::source::open`] hands to
/// [`VideoSource`](crate::source::video::VideoSource).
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
    /// [`VideoSourceOptions::hlg_peak_nits`](crate::source::video::VideoSourceOptions::hlg_peak_nits).
    Hlg,
    /// SDR through the BT.1886 EOTF (`V^2.4`), 1.0 = reference white (BT.709, SMPTE 170M,
    /// BT.2020 SDR tags).
    Bt1886,
    /// SDR through the sRGB EOTF (IEC 61966-2-1), 1.0 = reference white.
    Srgb,
}

impl Transfer {
    /// Whether the transfer's signal is absolute display light in cd/m² after the EOTF.
    fn is_absolute(self) -> bool {
        matches!(self, Transfer::Pq | Transfer::Hlg)
    }
}
