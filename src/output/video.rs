//! Encoded video output through FFmpeg (`ffmpeg-next`): [`VideoSink`] turns rendered frames of
//! linear Rec. 709 radiance into
//!
//! * **H.264 SDR** (libx264, 8-bit `yuv420p`): exposure and tone curve of a
//!   [`DisplayTransform`], the sRGB curve, BT.709 Y′CbCr in limited range; tagged
//!   bt709 primaries, transfer and matrix;
//! * **HEVC Main10 HDR10** (libx265, `yuv420p10le`): radiance × [`VideoSinkOptions::nits_per_unit`]
//!   in cd/m², Rec. 709 → BT.2020 primaries, the PQ curve (SMPTE ST 2084), BT.2020
//!   non-constant-luminance Y′CbCr in limited range; tagged bt2020 / smpte2084 / bt2020nc, with
//!   mastering-display and content-light-level SEI messages (see below);
//! * **FFV1** lossless (`gbrp16le`): `round(clamp(v / linear_scale, 0, 1) · 65535)` per
//!   channel, tagged with the linear transfer and with the scale in the stream's
//!   [`LINEAR_SCALE_TAG`] metadata, so that [`crate::source::video::VideoSource`] reads back
//!   exactly the quantised radiance.
//!
//! Containers: `.mp4`/`.mov` (H.264, HEVC) and `.mkv` (all three). Frame `k` written has
//! `pts = k` in a time base of `1 / frame_rate`, and every packet lasts one frame, so a file of
//! `n` frames lasts exactly `n / frame_rate` (Matroska stores milliseconds, so there it is exact
//! to the millisecond).
//!
//! ## MaxCLL and MaxFALL in a stream
//! The content light level (CTA-861.3: MaxCLL, the largest `max(R, G, B)` of any pixel, and
//! MaxFALL, the largest frame average of `max(R, G, B)`, in cd/m²) is only known once the last
//! frame is rendered, but x265 writes it into the bitstream's SEI with the first frame. dynibl
//! neither buffers the stream nor encodes twice: the encoder is given a placeholder level whose
//! SEI payload bytes are distinctive, frames are encoded and muxed as they come, and
//! [`VideoSink::finish`] — after the trailer — overwrites every placeholder payload in the file
//! with the levels measured over all frames written. The real levels are rounded up to whole
//! cd/m² and, where their low byte would be zero, up by one more, so the four payload bytes
//! never need an emulation-prevention byte and the patch keeps every length in the file. In
//! Matroska the muxer's CRC-32 elements are turned off for HDR10 files, since they would cover
//! the patched bytes. The mastering display (primaries, white point and luminance range) is
//! fixed when the sink opens.
//!
//! ## References
//! SMPTE ST 2084:2014 (PQ); ITU-R BT.2100-2 and BT.2020-2 (primaries, Y′CbCr, quantisation);
//! ITU-R BT.709-6; SMPTE ST 2086:2018 (mastering display colour volume); CTA-861.3-A (MaxCLL,
//! MaxFALL); ITU-T H.265 (02/2018) §7.4.2 (emulation prevention) and D.2.35 (the
//! content-light-level SEI).

use std::io::{Read, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use ffmpeg::Rational;
use ffmpeg::color::{Range, Space};
use ffmpeg::format::Pixel;
use ffmpeg_next as ffmpeg;
use glam::{Mat3, Vec3};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::frame::RenderedFrame;
use crate::io::video::colour::{self, Chromaticities};
use crate::io::video::ffmpeg::{ffmpeg_error, ffmpeg_file_url, fill_plane, yuv420};
use crate::io::video::{LINEAR_SCALE_TAG, quantise_linear};
use crate::output::tonemap::{DisplayTransform, srgb_encode};

/// The encodings [`VideoSink`] writes.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum VideoCodec {
    /// H.264 8-bit 4:2:0, tonemapped SDR, BT.709.
    #[default]
    H264Sdr,
    /// HEVC Main10 4:2:0, HDR10: PQ, BT.2020, mastering display and content light level.
    Hevc10Hdr10,
    /// FFV1 lossless, 16-bit planar RGB of linear radiance.
    Ffv1,
}

impl std::str::FromStr for VideoCodec {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "h264" | "h.264" | "avc" | "sdr" => Ok(VideoCodec::H264Sdr),
            "hevc" | "h265" | "h.265" | "hdr10" => Ok(VideoCodec::Hevc10Hdr10),
            "ffv1" | "lossless" => Ok(VideoCodec::Ffv1),
            _ => Err(format!(
                "unknown video codec `{s}` (expected h264, hevc or ffv1)"
            )),
        }
    }
}

impl VideoCodec {
    /// FFmpeg's name of the encoder.
    fn encoder_name(self) -> &'static str {
        match self {
            VideoCodec::H264Sdr => "libx264",
            VideoCodec::Hevc10Hdr10 => "libx265",
            VideoCodec::Ffv1 => "ffv1",
        }
    }

    fn pixel_format(self) -> Pixel {
        match self {
            VideoCodec::H264Sdr => Pixel::YUV420P,
            VideoCodec::Hevc10Hdr10 => Pixel::YUV420P10LE,
            VideoCodec::Ffv1 => Pixel::GBRP16LE,
        }
    }

    /// The default constant rate factor of the codec (none for FFV1).
    fn default_crf(self) -> Option<f32> {
        match self {
            VideoCodec::H264Sdr => Some(18.0),
            VideoCodec::Hevc10Hdr10 => Some(20.0),
            VideoCodec::Ffv1 => None,
        }
    }
}

/// A frame rate as an exact fraction `num / den` frames per second.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FrameRate {
    /// Numerator.
    pub num: u32,
    /// Denominator.
    pub den: u32,
}

impl Default for FrameRate {
    fn default() -> Self {
        FrameRate { num: 30, den: 1 }
    }
}

impl FrameRate {
    /// `num / den` frames per second.
    ///
    /// # Errors
    /// [`Error::Config`] when either is zero or too large for FFmpeg's rationals.
    pub fn new(num: u32, den: u32) -> Result<Self> {
        if num == 0 || den == 0 || num > i32::MAX as u32 || den > i32::MAX as u32 {
            return Err(Error::config(
                "frame rate",
                format!("{num}/{den} must be a positive fraction"),
            ));
        }
        Ok(FrameRate { num, den })
    }

    /// The fraction for `fps` frames per second: whole numbers exactly, the NTSC rates
    /// (`n · 1000/1001`, e.g. 29.97) as `n·1000 / 1001`, anything else to a thousandth.
    ///
    /// # Errors
    /// [`Error::Config`] when `fps` is not a positive number of at most 10 000.
    pub fn from_fps(fps: f64) -> Result<Self> {
        if !(fps.is_finite() && fps > 0.0 && fps <= 10_000.0) {
            return Err(Error::config(
                "frame rate",
                format!("{fps} must be a positive number of at most 10000"),
            ));
        }
        let (num, den) = if (fps - fps.round()).abs() < 1e-9 * fps {
            (fps.round() as u32, 1)
        } else if (fps * 1.001 - (fps * 1.001).round()).abs() < 1e-4 {
            ((fps * 1.001).round() as u32 * 1000, 1001)
        } else {
            ((fps * 1000.0).round().max(1.0) as u32, 1000)
        };
        let g = gcd(num, den);
        FrameRate::new(num / g, den / g)
    }

    /// Frames per second as a float.
    pub fn as_f64(self) -> f64 {
        self.num as f64 / self.den as f64
    }

    fn rational(self) -> Rational {
        Rational::new(self.num as i32, self.den as i32)
    }

    /// The time base of one frame, `den / num` seconds.
    fn frame_period(self) -> Rational {
        Rational::new(self.den as i32, self.num as i32)
    }
}

fn gcd(a: u32, b: u32) -> u32 {
    if b == 0 { a.max(1) } else { gcd(b, a % b) }
}

/// The mastering display an HDR10 stream declares (SMPTE ST 2086).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MasteringDisplay {
    /// The display's primaries and white point (default Display P3 with D65, the usual HDR10
    /// mastering gamut; the rendered colours, being Rec. 709, all lie inside it).
    pub primaries: Chromaticities,
    /// Peak luminance in cd/m² (default 1000).
    pub max_nits: f32,
    /// Black level in cd/m² (default 0.0001).
    pub min_nits: f32,
}

impl Default for MasteringDisplay {
    fn default() -> Self {
        MasteringDisplay {
            primaries: colour::DISPLAY_P3,
            max_nits: 1000.0,
            min_nits: 0.0001,
        }
    }
}

impl MasteringDisplay {
    /// x265's `master-display` string: chromaticities in units of 0.00002, luminance in units
    /// of 0.0001 cd/m², `G(x,y)B(x,y)R(x,y)WP(x,y)L(max,min)`.
    fn x265_string(&self) -> String {
        let c = |xy: [f64; 2]| {
            format!(
                "({},{})",
                (xy[0] / 0.00002).round() as u32,
                (xy[1] / 0.00002).round() as u32
            )
        };
        let p = &self.primaries;
        format!(
            "G{}B{}R{}WP{}L({},{})",
            c(p.green),
            c(p.blue),
            c(p.red),
            c(p.white),
            (self.max_nits as f64 / 0.0001).round() as u64,
            (self.min_nits as f64 / 0.0001).round() as u64
        )
    }
}

/// How [`open_sink`] encodes.
#[derive(Clone, Debug, PartialEq)]
pub struct VideoSinkOptions {
    /// The encoding.
    pub codec: VideoCodec,
    /// Frames per second.
    pub frame_rate: FrameRate,
    /// x264/x265 constant rate factor, 0–51, lower is better (default 18 for H.264, 20 for
    /// HEVC); FFV1 ignores it.
    pub crf: Option<f32>,
    /// x264/x265 speed preset (`ultrafast` … `veryslow`, default `medium`); FFV1 ignores it.
    pub preset: String,
    /// Exposure and tone curve of the SDR encoding.
    pub display: DisplayTransform,
    /// cd/m² per unit of radiance in the HDR10 encoding (default 100, the convention of
    /// FFmpeg's `zscale`, so 1.0 is 100 cd/m² and PQ's ceiling of 10 000 cd/m² is 100.0).
    pub nits_per_unit: f32,
    /// The mastering display of the HDR10 encoding.
    pub mastering: MasteringDisplay,
    /// The radiance that FFV1's largest code, 65535, stands for (default 16: four stops of
    /// headroom above 1.0 with a step of 16/65535 ≈ 2.4·10⁻⁴); larger values are clipped.
    pub linear_scale: f32,
}

impl Default for VideoSinkOptions {
    fn default() -> Self {
        VideoSinkOptions {
            codec: VideoCodec::default(),
            frame_rate: FrameRate::default(),
            crf: None,
            preset: "medium".to_owned(),
            display: DisplayTransform::default(),
            nits_per_unit: 100.0,
            mastering: MasteringDisplay::default(),
            linear_scale: 16.0,
        }
    }
}

/// An HDR10 stream's content light level (CTA-861.3), in cd/m².
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ContentLightLevel {
    /// MaxCLL: the largest `max(R, G, B)` of any pixel of any frame.
    pub max_cll: u16,
    /// MaxFALL: the largest average over a frame's pixels of `max(R, G, B)`.
    pub max_fall: u16,
}

/// The placeholder content light level given to x265; its SEI payload is
/// `A5 A5 5A A5`, a pattern that [`VideoSink::finish`] finds and overwrites.
const PLACEHOLDER_LEVEL: ContentLightLevel = ContentLightLevel {
    max_cll: 0xA5A5,
    max_fall: 0x5AA5,
};

/// payload_type 144 (content light level information) and payload_size 4, then the payload.
fn sei_message(level: ContentLightLevel) -> [u8; 6] {
    let [a, b] = level.max_cll.to_be_bytes();
    let [c, d] = level.max_fall.to_be_bytes();
    [144, 4, a, b, c, d]
}

/// A measured level in cd/m² as it goes into the SEI: rounded up to a whole cd/m² (the
/// values are upper bounds), at least 1, and one more where the low byte would be zero, so
/// the payload never contains two zero bytes in a row and needs no emulation prevention.
fn sei_level(nits: f64) -> u16 {
    let v = nits.ceil().clamp(1.0, colour::PQ_PEAK_NITS as f64) as u16;
    if v & 0xFF == 0 { v + 1 } else { v }
}

/// The running MaxCLL/MaxFALL of the frames written so far, in cd/m².
#[derive(Clone, Copy, Debug, Default)]
struct LightStatistics {
    max_cll: f32,
    max_fall: f64,
}

impl LightStatistics {
    fn level(&self) -> ContentLightLevel {
        ContentLightLevel {
            max_cll: sei_level(self.max_cll as f64),
            max_fall: sei_level(self.max_fall),
        }
    }
}

/// The open encoder and muxer.
struct Encoding {
    output: ffmpeg::format::context::Output,
    encoder: ffmpeg::encoder::Video,
    encoder_time_base: Rational,
    stream_time_base: Rational,
    /// The decoding timestamp of the last packet written, in the encoder's time base.
    last_dts: Option<i64>,
}

/// A video file being written frame by frame; see the [module docs](self).
pub struct VideoSink {
    path: PathBuf,
    width: u32,
    height: u32,
    options: VideoSinkOptions,
    to_bt2020: Mat3,
    pq: colour::PqEncodeTable,
    encoding: Option<Encoding>,
    frames: i64,
    light: LightStatistics,
    /// Set by `finish` for HDR10: the level written into the file.
    written_level: Option<ContentLightLevel>,
}

impl std::fmt::Debug for VideoSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("VideoSink")
            .field("path", &self.path)
            .field("size", &(self.width, self.height))
            .field("codec", &self.options.codec)
            .field("frames", &self.frames)
            .field("finished", &self.encoding.is_none())
            .finish_non_exhaustive()
    }
}

/// The container an output path names.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Container {
    Mp4,
    Matroska,
}

fn container_of(path: &Path) -> Result<Container> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        Some("mp4" | "mov" | "m4v") => Ok(Container::Mp4),
        Some("mkv") => Ok(Container::Matroska),
        _ => Err(Error::config(
            "video output",
            format!(
                "{}: name the file .mp4, .mov or .m4v (H.264, HEVC) or .mkv (H.264, HEVC, \
                 FFV1)",
                path.display()
            ),
        )),
    }
}

/// Opens a `width × height` video at `path` (overwriting it) for [`VideoSink::write`].
///
/// # Errors
/// [`Error::Config`] for an extension other than `.mp4`/`.mov`/`.m4v`/`.mkv`, FFV1 in MP4, an
/// odd size for a 4:2:0 codec, a CRF outside 0–51 or non-positive scales; [`Error::NotSupported`]
/// when FFmpeg lacks the encoder; [`Error::Io`] when the file cannot be created;
/// [`Error::InvalidFile`] when FFmpeg refuses the encoder settings or the header.
pub fn open_sink(
    path: impl AsRef<Path>,
    width: u32,
    height: u32,
    options: &VideoSinkOptions,
) -> Result<VideoSink> {
    let path = path.as_ref().to_path_buf();
    let codec = options.codec;
    let container = container_of(&path)?;
    if codec == VideoCodec::Ffv1 && container == Container::Mp4 {
        return Err(Error::config(
            "video output",
            format!("{}: FFV1 is written to .mkv only", path.display()),
        ));
    }
    if width == 0 || height == 0 || width > 16384 || height > 16384 {
        return Err(Error::config(
            "video size",
            format!("{width}x{height} must be between 1x1 and 16384x16384"),
        ));
    }
    if codec != VideoCodec::Ffv1 && (!width.is_multiple_of(2) || !height.is_multiple_of(2)) {
        return Err(Error::config(
            "video size",
            format!("{width}x{height}: 4:2:0 video needs an even width and height"),
        ));
    }
    if codec == VideoCodec::Hevc10Hdr10 && (width < 16 || height < 16) {
        return Err(Error::config(
            "video size",
            format!("{width}x{height}: x265 needs at least 16x16"),
        ));
    }
    let crf = options.crf.or(codec.default_crf());
    if let Some(c) = crf.filter(|c| !(0.0..=51.0).contains(c)) {
        return Err(Error::config("crf", format!("{c} must be within 0–51")));
    }
    for (name, v) in [
        ("nits per unit", options.nits_per_unit),
        ("FFV1 linear scale", options.linear_scale),
        ("mastering display peak", options.mastering.max_nits),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(Error::config(
                name,
                format!("{v} must be a positive number"),
            ));
        }
    }
    let rate = FrameRate::new(options.frame_rate.num, options.frame_rate.den)?;
    ffmpeg::init().map_err(|e| ffmpeg_error(&path, "initialising FFmpeg", e))?;
    let ff_codec =
        ffmpeg::encoder::find_by_name(codec.encoder_name()).ok_or_else(|| Error::NotSupported {
            path: path.clone(),
            frame: None,
            reason: format!("this FFmpeg has no {} encoder", codec.encoder_name()),
        })?;
    let url = ffmpeg_file_url(&path)?;

    // The encoder is opened before the file is created, so that settings FFmpeg refuses
    // leave an existing file alone.
    let mut encoder = ffmpeg::codec::context::Context::new_with_codec(ff_codec)
        .encoder()
        .video()
        .map_err(|e| ffmpeg_error(&path, "setting up the encoder", e))?;
    let time_base = rate.frame_period();
    encoder.set_width(width);
    encoder.set_height(height);
    encoder.set_format(codec.pixel_format());
    encoder.set_time_base(time_base);
    encoder.set_frame_rate(Some(rate.rational()));
    // MP4 and Matroska both keep the codec's headers out of band (AVFMT_GLOBALHEADER).
    encoder.set_flags(ffmpeg::codec::Flags::GLOBAL_HEADER);
    let mut settings = ffmpeg::Dictionary::new();
    settings.set("threads", "auto");
    let (primaries, transfer, space, range) = match codec {
        VideoCodec::H264Sdr => ("bt709", "bt709", Space::BT709, Range::MPEG),
        VideoCodec::Hevc10Hdr10 => ("bt2020", "smpte2084", Space::BT2020NCL, Range::MPEG),
        VideoCodec::Ffv1 => ("bt709", "linear", Space::RGB, Range::JPEG),
    };
    // The generic AVCodecContext options; the encoders copy them into the bitstream's VUI and
    // the muxers into the container's colour fields.
    settings.set("color_primaries", primaries);
    settings.set("color_trc", transfer);
    encoder.set_colorspace(space);
    encoder.set_color_range(range);
    match codec {
        VideoCodec::H264Sdr | VideoCodec::Hevc10Hdr10 => {
            settings.set("preset", &options.preset);
            if let Some(c) = crf {
                settings.set("crf", &format!("{c}"));
            }
        }
        VideoCodec::Ffv1 => {
            // Version 3: slices coded in parallel, each with a CRC; every frame a keyframe.
            settings.set("level", "3");
            settings.set("slicecrc", "1");
            // The range coder with the default state table: FFV1 needs it above 8 bits.
            settings.set("coder", "range_def");
            encoder.set_gop(1);
        }
    }
    if codec == VideoCodec::Hevc10Hdr10 {
        let ContentLightLevel { max_cll, max_fall } = PLACEHOLDER_LEVEL;
        settings.set(
            "x265-params",
            &format!(
                "hdr10=1:repeat-headers=1:master-display={}:max-cll={max_cll},{max_fall}:\
                 log-level=error",
                options.mastering.x265_string()
            ),
        );
    }
    let encoder = encoder
        .open_with(settings)
        .map_err(|e| ffmpeg_error(&path, &format!("opening {}", codec.encoder_name()), e))?;

    let mut output = ffmpeg::format::output(&url)
        .map_err(|e| ffmpeg_error(&path, "creating the video file", e))?;
    debug_assert!(
        output
            .format()
            .flags()
            .contains(ffmpeg::format::Flags::GLOBAL_HEADER)
    );
    let mut stream = output
        .add_stream(ff_codec)
        .map_err(|e| ffmpeg_error(&path, "adding the video stream", e))?;
    stream.set_parameters(&encoder);
    stream.set_time_base(time_base);
    stream.set_avg_frame_rate(rate.rational());
    stream.set_rate(rate.rational());
    if codec == VideoCodec::Ffv1 {
        let mut tags = ffmpeg::Dictionary::new();
        tags.set(LINEAR_SCALE_TAG, &format!("{}", options.linear_scale));
        stream.set_metadata(tags);
    }
    let mut muxer_options = ffmpeg::Dictionary::new();
    if container == Container::Mp4 {
        // Track and movie in one time scale that is a multiple of the frame rate's numerator
        // (and at least 10 000), so that both durations are exactly `frames · den / num`
        // seconds; the movie's default of 1000 would round them to milliseconds.
        let timescale = rate.num * 10_000u32.div_ceil(rate.num).max(1);
        muxer_options.set("video_track_timescale", &timescale.to_string());
        muxer_options.set("movie_timescale", &timescale.to_string());
    }
    if codec == VideoCodec::Hevc10Hdr10 && container == Container::Matroska {
        // CRC-32 elements would cover the content-light-level bytes patched at the end.
        muxer_options.set("write_crc32", "0");
    }
    output
        .write_header_with(muxer_options)
        .map_err(|e| ffmpeg_error(&path, "writing the video header", e))?;
    let stream_time_base = output.stream(0).map(|s| s.time_base()).unwrap_or(time_base);
    Ok(VideoSink {
        path,
        width,
        height,
        to_bt2020: colour::BT709.conversion_to(&colour::BT2020),
        pq: colour::PqEncodeTable::default(),
        options: options.clone(),
        encoding: Some(Encoding {
            output,
            encoder,
            encoder_time_base: time_base,
            stream_time_base,
            last_dts: None,
        }),
        frames: 0,
        light: LightStatistics::default(),
        written_level: None,
    })
}

impl VideoSink {
    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// How many frames have been written.
    pub fn frames_written(&self) -> u64 {
        self.frames as u64
    }

    /// The HDR10 content light level of the frames written so far, as it will be (or, after
    /// [`Self::finish`], was) written into the file; `None` for the other codecs.
    pub fn content_light_level(&self) -> Option<ContentLightLevel> {
        match self.options.codec {
            VideoCodec::Hevc10Hdr10 => Some(self.written_level.unwrap_or(self.light.level())),
            _ => None,
        }
    }

    /// Encodes `frame` as the next frame of the video (its timestamp is the count of frames
    /// written before it; `frame.index` only names it in errors).
    ///
    /// # Errors
    /// [`Error::SizeMismatch`] when the frame's size is not the sink's; [`Error::InvalidFile`]
    /// naming the frame when called after [`Self::finish`] or when the encoder fails;
    /// [`Error::Io`] when the file cannot be written.
    pub fn write(&mut self, frame: &RenderedFrame) -> Result<()> {
        if (frame.width, frame.height) != (self.width, self.height) {
            return Err(Error::SizeMismatch {
                path: self.path.clone(),
                frame: frame.number,
                expected: (self.width, self.height),
                actual: (frame.width, frame.height),
            });
        }
        if frame.pixels.len() != self.width as usize * self.height as usize {
            return Err(self.frame_error(frame.number, "pixel count is not width × height".into()));
        }
        if self.encoding.is_none() {
            return Err(self.frame_error(frame.number, "the video is already finished".into()));
        }
        let mut picture = self.picture(frame);
        picture.set_pts(Some(self.frames));
        let index = frame.number;
        let encoding = self.encoding.as_mut().expect("checked above");
        encoding
            .encoder
            .send_frame(&picture)
            .map_err(|e| frame_error(&self.path, index, format!("encoding failed: {e}")))?;
        self.frames += 1;
        drain(encoding, &self.path, index)
    }

    /// Flushes the encoder, writes the trailer and closes the file; for HDR10 then writes the
    /// measured content light level into it (see the [module docs](self)). Idempotent; also
    /// run, ignoring errors, when the sink is dropped unfinished.
    ///
    /// # Errors
    /// [`Error::InvalidFile`] when the encoder fails to flush or the placeholder level cannot
    /// be found; [`Error::Io`] when the file cannot be written.
    pub fn finish(&mut self) -> Result<()> {
        let Some(mut encoding) = self.encoding.take() else {
            return Ok(());
        };
        let last = self.frames - 1;
        let flushed = encoding
            .encoder
            .send_eof()
            .map_err(|e| frame_error(&self.path, last, format!("flushing the encoder: {e}")))
            .and_then(|()| drain(&mut encoding, &self.path, last));
        let trailer = encoding
            .output
            .write_trailer()
            .map_err(|e| ffmpeg_error(&self.path, "writing the video trailer", e));
        drop(encoding); // closes the file
        trailer?;
        let patched = match self.options.codec {
            VideoCodec::Hevc10Hdr10 => self.write_light_level(),
            _ => Ok(()),
        };
        // A failed flush explains a missing SEI better than the patch would.
        flushed.and(patched)
    }

    /// Overwrites the placeholder content light level in the finished file with the measured
    /// one.
    fn write_light_level(&mut self) -> Result<()> {
        let level = self.light.level();
        let patched = replace_in_file(
            &self.path,
            &sei_message(PLACEHOLDER_LEVEL),
            &sei_message(level),
        )?;
        if patched == 0 && self.frames > 0 {
            return Err(Error::invalid(
                &self.path,
                "x265 wrote no content-light-level SEI to put MaxCLL/MaxFALL into",
            ));
        }
        self.written_level = Some(level);
        Ok(())
    }

    fn frame_error(&self, frame: i64, reason: String) -> Error {
        frame_error(&self.path, frame, reason)
    }

    /// The frame in the codec's pixel format; updates the light statistics for HDR10.
    fn picture(&mut self, frame: &RenderedFrame) -> ffmpeg::frame::Video {
        let (w, h) = (self.width as usize, self.height as usize);
        let format = self.options.codec.pixel_format();
        let mut picture = ffmpeg::frame::Video::new(format, self.width, self.height);
        match self.options.codec {
            VideoCodec::H264Sdr => {
                let display = self.options.display;
                let gain = display.exposure.exp2();
                let (planes, _) = yuv420(&frame.pixels, w, h, 8, |c| {
                    let c = if c.is_finite() { c } else { Vec3::ZERO };
                    let d = display.curve.apply(c * gain).map(srgb_encode);
                    (colour::YCBCR_BT709.to_ycbcr(d), 0.0)
                });
                for (p, (data, pw, ph)) in planes.iter().enumerate() {
                    fill_plane(&mut picture, p, data, *pw, *ph, 1);
                }
            }
            VideoCodec::Hevc10Hdr10 => {
                let (to_bt2020, nits_per_unit, pq) =
                    (self.to_bt2020, self.options.nits_per_unit, &self.pq);
                let (planes, (max_rgb, sum_max_rgb)) = yuv420(&frame.pixels, w, h, 10, |c| {
                    let c = if c.is_finite() { c } else { Vec3::ZERO };
                    // Display light in cd/m², BT.2020 primaries, within PQ's range.
                    let nits = (to_bt2020 * (c * nits_per_unit))
                        .clamp(Vec3::ZERO, Vec3::splat(colour::PQ_PEAK_NITS));
                    let signal = nits.map(|v| pq.encode(v));
                    (
                        colour::YCBCR_BT2020_NCL.to_ycbcr(signal),
                        nits.max_element(),
                    )
                });
                self.light.max_cll = self.light.max_cll.max(max_rgb);
                self.light.max_fall = self.light.max_fall.max(sum_max_rgb / (w * h) as f64);
                for (p, (data, pw, ph)) in planes.iter().enumerate() {
                    fill_plane(&mut picture, p, data, *pw, *ph, 2);
                }
            }
            VideoCodec::Ffv1 => {
                let scale = self.options.linear_scale;
                // FFmpeg's planar RGB order is G, B, R.
                let planes: Vec<Vec<u16>> = [1usize, 2, 0]
                    .par_iter()
                    .map(|&channel| {
                        frame
                            .pixels
                            .iter()
                            .map(|c| quantise_linear(c[channel], scale))
                            .collect()
                    })
                    .collect();
                for (p, data) in planes.iter().enumerate() {
                    fill_plane(&mut picture, p, data, w, h, 2);
                }
            }
        }
        picture
    }
}

fn frame_error(path: &Path, frame: i64, reason: String) -> Error {
    Error::InvalidFile {
        path: path.to_path_buf(),
        frame: Some(frame),
        reason,
    }
}

/// Moves every packet the encoder has ready into the file.
fn drain(encoding: &mut Encoding, path: &Path, frame: i64) -> Result<()> {
    let mut packet = ffmpeg::Packet::empty();
    loop {
        match encoding.encoder.receive_packet(&mut packet) {
            Ok(()) => {
                packet.set_stream(0);
                let dts = plausible_dts(packet.pts(), packet.dts(), encoding.last_dts);
                packet.set_dts(dts);
                encoding.last_dts = dts;
                if packet.duration() <= 0 {
                    packet.set_duration(1);
                }
                packet.rescale_ts(encoding.encoder_time_base, encoding.stream_time_base);
                packet
                    .write_interleaved(&mut encoding.output)
                    .map_err(|e| ffmpeg_error(path, "writing a video packet", e).in_frame(frame))?;
            }
            Err(ffmpeg::Error::Other { errno }) if errno == ffmpeg::error::EAGAIN => return Ok(()),
            Err(ffmpeg::Error::Eof) => return Ok(()),
            Err(e) => return Err(frame_error(path, frame, format!("encoding failed: {e}"))),
        }
    }
}

/// The largest B-frame reordering delay, in frames, that a decoding timestamp may trail its
/// presentation timestamp by (x265 allows at most 16 B-frames).
const MAX_REORDER_FRAMES: i64 = 64;

/// A packet's decoding timestamp as the muxer needs it: at most its `pts`, after the previous
/// packet's and within [`MAX_REORDER_FRAMES`] of its `pts`. libx265 in FFmpeg 5.1 returns an
/// uninitialised `dts` when a stream has a single frame; such a value is replaced by the
/// smallest one that keeps the order.
fn plausible_dts(pts: Option<i64>, dts: Option<i64>, last: Option<i64>) -> Option<i64> {
    let Some(pts) = pts else { return dts };
    let after_last = |d: i64| last.is_none_or(|l| d > l);
    match dts {
        Some(d) if d <= pts && d >= pts - MAX_REORDER_FRAMES && after_last(d) => Some(d),
        _ => Some(last.map_or(pts, |l| (l + 1).min(pts))),
    }
}

/// Overwrites every occurrence of `from` in the file at `path` with `to` (of the same
/// length), returning how many there were.
fn replace_in_file(path: &Path, from: &[u8], to: &[u8]) -> Result<usize> {
    debug_assert_eq!(from.len(), to.len());
    let io = |e| Error::io(path, e);
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
        .map_err(io)?;
    let mut offsets = Vec::new();
    let mut chunk = vec![0u8; 1 << 20];
    // The tail of the previous chunk, so that a match across a boundary is found.
    let mut carry: Vec<u8> = Vec::new();
    let mut carry_start = 0u64;
    loop {
        let n = file.read(&mut chunk).map_err(io)?;
        if n == 0 {
            break;
        }
        carry.extend_from_slice(&chunk[..n]);
        for (k, window) in carry.windows(from.len()).enumerate() {
            if window == from {
                offsets.push(carry_start + k as u64);
            }
        }
        let keep = (from.len() - 1).min(carry.len());
        carry_start += (carry.len() - keep) as u64;
        carry.drain(..carry.len() - keep);
    }
    for &offset in &offsets {
        file.seek(SeekFrom::Start(offset)).map_err(io)?;
        file.write_all(to).map_err(io)?;
    }
    file.sync_all().map_err(io)?;
    Ok(offsets.len())
}

impl super::FrameSink for VideoSink {
    fn write(&mut self, frame: &RenderedFrame) -> Result<()> {
        VideoSink::write(self, frame)
    }

    fn finish(&mut self) -> Result<()> {
        VideoSink::finish(self)
    }
}

impl Drop for VideoSink {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sei_levels_never_need_emulation_prevention() {
        for nits in [
            0.0, 0.3, 1.0, 255.2, 256.0, 511.9, 512.0, 1000.0, 9999.5, 1e9,
        ] {
            let v = sei_level(nits);
            assert!(v as f64 >= nits.min(10_000.0) && v as f64 <= nits.max(1.0).ceil() + 1.0);
            assert_ne!(v & 0xFF, 0, "{nits}");
        }
        // No two consecutive zero bytes anywhere in the message.
        let m = sei_message(ContentLightLevel {
            max_cll: sei_level(256.0),
            max_fall: sei_level(3.0),
        });
        assert!(m.windows(2).all(|w| w != [0, 0]), "{m:?}");
        assert!(sei_message(PLACEHOLDER_LEVEL).iter().all(|&b| b != 0));
    }

    #[test]
    fn implausible_decoding_timestamps_are_replaced() {
        // Valid ones (B-frame reordering: dts trails pts) are kept.
        assert_eq!(plausible_dts(Some(3), Some(-2), None), Some(-2));
        assert_eq!(plausible_dts(Some(1), Some(0), Some(-1)), Some(0));
        // libx265's uninitialised dts of a one-frame stream.
        assert_eq!(
            plausible_dts(Some(0), Some(-140_702_122_727_936), None),
            Some(0)
        );
        // After dts, at most pts; missing dts made up.
        assert_eq!(plausible_dts(Some(5), Some(9), Some(2)), Some(3));
        assert_eq!(plausible_dts(Some(5), None, Some(4)), Some(5));
        assert_eq!(plausible_dts(None, Some(7), None), Some(7));
    }

    #[test]
    fn frame_rates_are_exact_fractions() {
        assert_eq!(
            FrameRate::from_fps(30.0).unwrap(),
            FrameRate { num: 30, den: 1 }
        );
        assert_eq!(
            FrameRate::from_fps(30000.0 / 1001.0).unwrap(),
            FrameRate {
                num: 30000,
                den: 1001
            }
        );
        assert_eq!(
            FrameRate::from_fps(12.5).unwrap(),
            FrameRate { num: 25, den: 2 }
        );
        assert!(FrameRate::from_fps(0.0).is_err() && FrameRate::from_fps(f64::NAN).is_err());
    }

    #[test]
    fn replacing_finds_matches_across_chunks() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("x.bin");
        let mut data = vec![7u8; (1 << 20) + 10];
        let at = [0usize, (1 << 20) - 3, (1 << 20) + 4];
        for &a in &at {
            data[a..a + 6].copy_from_slice(&sei_message(PLACEHOLDER_LEVEL));
        }
        std::fs::write(&p, &data).unwrap();
        let to = [1u8, 2, 3, 4, 5, 6];
        assert_eq!(
            replace_in_file(&p, &sei_message(PLACEHOLDER_LEVEL), &to).unwrap(),
            3
        );
        let back = std::fs::read(&p).unwrap();
        for &a in &at {
            assert_eq!(&back[a..a + 6], &to);
        }
        assert_eq!(back.len(), data.len());
    }

    #[test]
    fn mastering_display_string() {
        assert_eq!(
            MasteringDisplay::default().x265_string(),
            "G(13250,34500)B(7500,3000)R(34000,16000)WP(15635,16450)L(10000000,1)"
        );
    }
}
