//! Sources of environment frames: the first stage of the pipeline.
//!
//! An [`EnvSource`] yields [`EnvFrame`]s one at a time, in stream order. dynibl has five:
//!
//! * [`exr_sequence::ExrSequence`]: numbered image files named by a [`pattern::SequencePattern`]
//!   (`env.%04d.exr`, `env.####.exr`), over a [`pattern::FrameRange`] or the frames on disk;
//! * [`animated::AnimatedImage`]: one HDR image (EXR or Radiance `.hdr`) rotated about +Y and
//!   given an exposure ramp over time;
//! * [`synthetic::SyntheticSource`]: an analytic sky with a moving sun, drifting clouds and
//!   switching area lights, the built-in stand-in for a live HDR camera;
//! * [`video::VideoSource`]: an HDR video file (PQ or HLG, decoded to linear light through
//!   FFmpeg);
//! * [`stream`]: frames on standard input (`--env -`), PFM images or raw float RGB, as a
//!   capture program or an `ffmpeg` pipe writes them.
//!
//! [`open`] picks one from a textual spec, as the command line gives it. The file formats the
//! sources read are decoded by [`crate::io`].

pub mod animated;
pub mod exr_sequence;
pub mod pattern;
pub mod stream;
pub mod synthetic;
pub mod video;

use crate::error::{Error, Result};
use crate::frame::EnvFrame;

use self::animated::{AnimatedImage, AnimationConfig};
use self::exr_sequence::ExrSequence;
use self::pattern::{FrameRange, SequencePattern};
use self::synthetic::{SyntheticConfig, SyntheticSource};

/// A stream of environment frames.
pub trait EnvSource: Send {
    /// The next frame, `Ok(None)` at the end of the stream. After an error the source moves on
    /// to the following frame, so a consumer may skip a bad frame and continue.
    ///
    /// # Errors
    /// Whatever reading or making the frame failed with, naming the file and frame.
    fn next_frame(&mut self) -> Result<Option<EnvFrame>>;

    /// Frames per second of the stream (frame `k` after the first is `k / frame_rate` seconds
    /// later).
    fn frame_rate(&self) -> f64;

    /// How many frames the source will still yield, if known.
    fn len_hint(&self) -> Option<usize>;

    /// A one-line human-readable description (kind, origin, size, frame count).
    fn describe(&self) -> String;

    /// The `(width, height)` of every frame, if known before the first frame is read.
    fn size(&self) -> Option<(u32, u32)>;

    /// The source as an iterator of frames (it ends at the end of the stream).
    fn into_frames(self) -> Frames<Self>
    where
        Self: Sized,
    {
        Frames { source: self }
    }
}

impl<S: EnvSource + ?Sized> EnvSource for Box<S> {
    fn next_frame(&mut self) -> Result<Option<EnvFrame>> {
        (**self).next_frame()
    }
    fn frame_rate(&self) -> f64 {
        (**self).frame_rate()
    }
    fn len_hint(&self) -> Option<usize> {
        (**self).len_hint()
    }
    fn describe(&self) -> String {
        (**self).describe()
    }
    fn size(&self) -> Option<(u32, u32)> {
        (**self).size()
    }
}

/// An [`EnvSource`] as an iterator; see [`EnvSource::into_frames`].
#[derive(Debug)]
pub struct Frames<S> {
    source: S,
}

impl<S: EnvSource> Iterator for Frames<S> {
    type Item = Result<EnvFrame>;

    fn next(&mut self) -> Option<Self::Item> {
        self.source.next_frame().transpose()
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        match self.source.len_hint() {
            Some(n) => (n, Some(n)),
            None => (0, None),
        }
    }
}

/// How [`open`] builds a source. The fields apply to every kind of source where they make
/// sense; `synthetic` holds the remaining parameters of the synthetic sky (its size, frame
/// rate, frame count and seed are taken from the fields here).
#[derive(Clone, Debug, PartialEq)]
pub struct SourceOptions {
    /// Which frames to yield. For a sequence: the frame numbers of the files (default: the
    /// files found on disk). For an animated image or the synthetic sky: the frame numbers to
    /// generate (default: `0..frame_count`).
    pub frames: Option<FrameRange>,
    /// Frames per second (default 30).
    pub frame_rate: f64,
    /// Frames generated when `frames` is not given (default 120).
    pub frame_count: usize,
    /// `(width, height)` of synthetic frames (default 1024×512).
    pub size: (u32, u32),
    /// Seed of the synthetic sky's clouds and lights (default 0).
    pub seed: u32,
    /// Rotation of an animated image about +Y, degrees per second (default 0).
    pub rotation_deg_per_s: f64,
    /// Exposure ramp of an animated image: EV at the first and at the last frame; radiance is
    /// scaled by `2^EV` (default `(0, 0)`).
    pub exposure_ev: (f32, f32),
    /// The synthetic sky's other parameters.
    pub synthetic: SyntheticConfig,
}

impl Default for SourceOptions {
    fn default() -> Self {
        let synthetic = SyntheticConfig::default();
        SourceOptions {
            frames: None,
            frame_rate: synthetic.frame_rate,
            frame_count: synthetic.frames,
            size: (synthetic.width, synthetic.height),
            seed: synthetic.seed,
            rotation_deg_per_s: 0.0,
            exposure_ev: (0.0, 0.0),
            synthetic,
        }
    }
}

impl SourceOptions {
    /// The frame numbers of a generated source: `frames`, else `0..frame_count`.
    fn generated_frames(&self) -> Result<FrameRange> {
        match &self.frames {
            Some(r) => Ok(r.clone()),
            None => FrameRange::first_n(0, self.frame_count).map_err(|_| {
                Error::config(
                    "frame count",
                    format!("{} must be at least 1", self.frame_count),
                )
            }),
        }
    }
}

/// The spec that [`open`] understands as the built-in synthetic sky.
pub const SYNTHETIC_SPEC: &str = "synthetic";

/// Opens the source named by `spec`:
///
/// * `synthetic` (any case): the built-in [`SyntheticSource`];
/// * a sequence pattern (`env.%04d.exr`, `env.%d.hdr`, `env.####.exr`): an [`ExrSequence`];
///   any spec containing `#`, `%d` or `%0Nd` is taken for a pattern;
/// * a file named `.mp4`, `.mkv`, `.mov`, `.webm` or `.nut`: a recorded video decoded by
///   [`video::VideoSource`] (HDR transfers converted to linear light, 100 cd/m² per unit);
/// * any other path: a single EXR or Radiance `.hdr` image, animated by [`AnimatedImage`];
/// * `-`: PFM frames on standard input, rows in ffmpeg's order ([`stream::open_stdin`]), at
///   `frame_rate`.
///
/// # Errors
/// [`Error::Config`] for invalid options; whatever the chosen source's constructor reports
/// (a bad pattern, a missing frame, an unreadable image, …).
pub fn open(spec: &str, opts: &SourceOptions) -> Result<Box<dyn EnvSource>> {
    if !(opts.frame_rate.is_finite() && opts.frame_rate > 0.0) {
        return Err(Error::config(
            "frame rate",
            format!("{} must be a positive number", opts.frame_rate),
        ));
    }
    let trimmed = spec.trim();
    if trimmed == "-" {
        return stream::open_stdin(stream::StreamLayout::default(), opts.frame_rate);
    }
    if trimmed.eq_ignore_ascii_case(SYNTHETIC_SPEC) {
        let cfg = SyntheticConfig {
            width: opts.size.0,
            height: opts.size.1,
            frame_rate: opts.frame_rate,
            frames: opts.frame_count,
            seed: opts.seed,
            ..opts.synthetic.clone()
        };
        let source = match &opts.frames {
            Some(range) => SyntheticSource::with_frames(cfg, range.clone())?,
            None => SyntheticSource::new(cfg)?,
        };
        return Ok(Box::new(source));
    }
    if trimmed.is_empty() {
        return Err(Error::config(
            "source",
            "empty; give `synthetic`, a sequence pattern or an image file",
        ));
    }
    if SequencePattern::looks_like_pattern(spec) {
        let pattern = SequencePattern::parse(spec)?;
        return Ok(Box::new(ExrSequence::new(
            pattern,
            opts.frames.clone(),
            opts.frame_rate,
        )?));
    }
    if crate::io::video::has_video_extension(std::path::Path::new(trimmed)) {
        let video_opts = video::VideoSourceOptions {
            frames: opts.frames.clone(),
            ..Default::default()
        };
        return Ok(Box::new(video::VideoSource::open(trimmed, video_opts)?));
    }
    let cfg = AnimationConfig {
        rotation_deg_per_s: opts.rotation_deg_per_s,
        exposure_ev: opts.exposure_ev,
        frames: opts.generated_frames()?,
        frame_rate: opts.frame_rate,
    };
    Ok(Box::new(AnimatedImage::open(spec, cfg)?))
}
