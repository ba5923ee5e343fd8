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
//! The conversion of decoded pictures lives with the other FFmpeg helpers in `crate::io::video`,
//! the colour mathematics, which does no I/O, in [`crate::io::video::colour`].

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use ffmpeg::format::Pixel;
use ffmpeg_next as ffmpeg;
use glam::Vec3;

use crate::error::{Error, Result};
use crate::frame::EnvFrame;
use crate::io::video::ffmpeg::{ColourTags, Conversion, ffmpeg_error, ffmpeg_file_url, pixel_name};
use crate::io::video::{LINEAR_SCALE_TAG, Transfer};

use super::EnvSource;
use super::pattern::FrameRange;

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
            let c = Conversion::new(
                tags,
                options.transfer,
                options.nits_per_unit,
                options.hlg_peak_nits,
                linear_scale,
            )
            .map_err(|reason| Error::NotSupported {
                path: path.clone(),
                frame: None,
                reason,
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
            let c = Conversion::new(
                tags,
                self.options.transfer,
                self.options.nits_per_unit,
                self.options.hlg_peak_nits,
                self.linear_scale,
            )
            .map_err(|reason| Error::NotSupported {
                path: self.path.clone(),
                frame: Some(index),
                reason,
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
                    if wanted.remove(&frame.number) {
                        return Ok(Some(frame));
                    }
                    // Frames past the last wanted one are never needed.
                    if wanted.last().is_some_and(|&last| frame.number > last) {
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
