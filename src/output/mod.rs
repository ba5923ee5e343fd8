//! Writing rendered frames: the [`FrameSink`] trait through which the pipeline's encode stage
//! hands every frame to its outputs, and its implementations —
//!
//! * [`ExrSequenceSink`] and [`PngSequenceSink`] (here): one EXR file ([`crate::io::exr`]) or
//!   one tonemapped PNG ([`png`], with the display transforms of [`tonemap`]) per frame;
//! * [`crate::io::pfm::PfmWriter`]: a PFM stream, on standard output through [`stream`];
//! * [`video::VideoSink`]: encoded video through FFmpeg (H.264 SDR, HEVC Main10 HDR10, FFV1).
//!
//! Every file is written atomically ([`crate::io::write_atomically`]) — into a temporary file
//! in the destination folder, then renamed over the destination — so an interrupted or failed
//! write never leaves a truncated file behind and never damages a file written earlier.

pub mod png;
pub mod stream;
pub mod tonemap;
pub mod video;

use crate::error::Result;
use crate::frame::{EnvFrame, RenderedFrame};
use crate::io::exr::{ExrWriteOptions, write_exr};
use crate::source::pattern::SequencePattern;

use self::png::write_png;
use self::tonemap::DisplayTransform;

/// Where rendered frames go: a file sequence, a stream, a video encoder. The encode stage calls
/// [`FrameSink::write`] once per frame in stream order and [`FrameSink::finish`] exactly once at
/// the end — also when the pipeline stops on an error, so that what was written stays usable
/// (a video gets its trailer).
pub trait FrameSink: Send {
    /// Writes one frame.
    ///
    /// # Errors
    /// Whatever the output fails with, naming the file and frame.
    fn write(&mut self, frame: &RenderedFrame) -> Result<()>;

    /// Completes the output: flushes buffers, writes trailers.
    ///
    /// # Errors
    /// Whatever the output fails with, naming the file.
    fn finish(&mut self) -> Result<()>;
}

impl<S: FrameSink + ?Sized> FrameSink for Box<S> {
    fn write(&mut self, frame: &RenderedFrame) -> Result<()> {
        (**self).write(frame)
    }
    fn finish(&mut self) -> Result<()> {
        (**self).finish()
    }
}

/// A rendered frame in the layout the EXR writer takes.
fn as_env_frame(frame: &RenderedFrame) -> EnvFrame {
    EnvFrame::new(
        frame.number,
        frame.time,
        frame.width,
        frame.height,
        frame.pixels.clone(),
    )
}

/// Frame `n` of the stream as file `pattern.path(n)`, one EXR per frame, each written atomically
/// by [`write_exr`].
#[derive(Clone, Debug)]
pub struct ExrSequenceSink {
    pattern: SequencePattern,
    options: ExrWriteOptions,
}

impl ExrSequenceSink {
    /// A sink writing `pattern`'s files with `options`.
    pub fn new(pattern: SequencePattern, options: ExrWriteOptions) -> Self {
        ExrSequenceSink { pattern, options }
    }

    /// The file names.
    pub fn pattern(&self) -> &SequencePattern {
        &self.pattern
    }
}

impl FrameSink for ExrSequenceSink {
    fn write(&mut self, frame: &RenderedFrame) -> Result<()> {
        write_exr(
            self.pattern.path(frame.number),
            &as_env_frame(frame),
            &self.options,
        )
        .map_err(|e| e.in_frame(frame.number))
    }

    fn finish(&mut self) -> Result<()> {
        Ok(())
    }
}

/// Frame `n` of the stream as tonemapped 8-bit sRGB PNG `pattern.path(n)`, written atomically.
#[derive(Clone, Debug)]
pub struct PngSequenceSink {
    pattern: SequencePattern,
    transform: DisplayTransform,
}

impl PngSequenceSink {
    /// A sink writing `pattern`'s files through `transform`.
    pub fn new(pattern: SequencePattern, transform: DisplayTransform) -> Self {
        PngSequenceSink { pattern, transform }
    }
}

impl FrameSink for PngSequenceSink {
    fn write(&mut self, frame: &RenderedFrame) -> Result<()> {
        write_png(&self.pattern.path(frame.number), frame, &self.transform)
            .map_err(|e| e.in_frame(frame.number))
    }

    fn finish(&mut self) -> Result<()> {
        Ok(())
    }
}
