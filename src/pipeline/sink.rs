//! The encode stage's outputs: the [`FrameSink`] trait and the sinks for EXR and PNG sequences
//! and PFM streams (video encoders implement the same trait in [`crate::output`]).

use std::io::Write;

use crate::error::Result;
use crate::frame::{EnvFrame, Frame};
use crate::io::exr::{ExrWriteOptions, write_exr};
use crate::io::pfm::PfmWriter;
use crate::output::png::write_png;
use crate::output::tonemap::DisplayTransform;
use crate::source::pattern::SequencePattern;

/// Where rendered frames go: a file sequence, a stream, a video encoder. The encode stage calls
/// [`FrameSink::write`] once per frame in stream order and [`FrameSink::finish`] exactly once at
/// the end — also when the pipeline stops on an error, so that what was written stays usable
/// (a video gets its trailer).
pub trait FrameSink: Send {
    /// Writes one frame.
    ///
    /// # Errors
    /// Whatever the output fails with, naming the file and frame.
    fn write(&mut self, frame: &Frame) -> Result<()>;

    /// Completes the output: flushes buffers, writes trailers.
    ///
    /// # Errors
    /// Whatever the output fails with, naming the file.
    fn finish(&mut self) -> Result<()>;
}

impl<S: FrameSink + ?Sized> FrameSink for Box<S> {
    fn write(&mut self, frame: &Frame) -> Result<()> {
        (**self).write(frame)
    }
    fn finish(&mut self) -> Result<()> {
        (**self).finish()
    }
}

/// A rendered frame in the layout the EXR writer takes.
fn as_env_frame(frame: &Frame) -> EnvFrame {
    EnvFrame::new(
        frame.index,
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
    fn write(&mut self, frame: &Frame) -> Result<()> {
        write_exr(
            self.pattern.path(frame.index),
            &as_env_frame(frame),
            &self.options,
        )
        .map_err(|e| e.in_frame(frame.index))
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
    fn write(&mut self, frame: &Frame) -> Result<()> {
        write_png(&self.pattern.path(frame.index), frame, &self.transform)
            .map_err(|e| e.in_frame(frame.index))
    }

    fn finish(&mut self) -> Result<()> {
        Ok(())
    }
}

/// A PFM stream; [`FrameSink::finish`] flushes it.
impl<W: Write + Send> FrameSink for PfmWriter<W> {
    fn write(&mut self, frame: &Frame) -> Result<()> {
        self.write_frame(frame)
    }

    fn finish(&mut self) -> Result<()> {
        self.flush()
    }
}
