//! A numbered sequence of image files (EXR, or Radiance `.hdr`) as an environment stream.
//!
//! The files are named by a [`SequencePattern`]; the frames are a [`FrameRange`] or, without
//! one, the files found on disk, which must then be consecutive (a hole is an error: a sparse
//! sequence is read by giving its frames). Every file of the range is checked to exist before
//! the first frame is read, and every frame must have the size of the first.

use std::path::PathBuf;

use crate::error::{Error, Result};
use crate::frame::EnvFrame;

use super::EnvSource;
use super::pattern::{FrameRange, SequencePattern};
use crate::io::{image_size, read_image};

/// An image sequence on disk, read one frame at a time.
#[derive(Debug)]
pub struct ExrSequence {
    pattern: SequencePattern,
    frames: Vec<i64>,
    next: usize,
    frame_rate: f64,
    size: (u32, u32),
}

impl ExrSequence {
    /// The sequence of `pattern` over `range` (default: every frame found on disk, in
    /// increasing order), at `frame_rate` frames per second. Frame `n` has time
    /// `|n - first| / frame_rate`, `first` being the range's first frame.
    ///
    /// # Errors
    /// [`Error::Config`] for a non-positive frame rate; [`Error::Pattern`] when no file
    /// matches; [`Error::SequenceGap`] when, without a range, the files on disk skip a frame
    /// number; [`Error::MissingFrame`] for the first frame of the range that has no file; the
    /// first frame's header errors (with its frame number).
    pub fn new(
        pattern: SequencePattern,
        range: Option<FrameRange>,
        frame_rate: f64,
    ) -> Result<Self> {
        if !(frame_rate.is_finite() && frame_rate > 0.0) {
            return Err(Error::config(
                "frame rate",
                format!("{frame_rate} must be a positive number"),
            ));
        }
        let frames = match range {
            Some(r) => r.to_vec(),
            None => {
                let found = pattern.discover()?;
                if let Some(w) = found.windows(2).find(|w| w[1] != w[0] + 1) {
                    return Err(Error::SequenceGap {
                        pattern: pattern.as_str().to_owned(),
                        missing: w[0] + 1,
                        before: w[0],
                        after: w[1],
                        first: found[0],
                        last: found[found.len() - 1],
                    });
                }
                found
            }
        };
        for &frame in &frames {
            let path = pattern.path(frame);
            if !path.is_file() {
                return Err(Error::MissingFrame { path, frame });
            }
        }
        let first = frames[0];
        let size = image_size(pattern.path(first)).map_err(|e| e.in_frame(first))?;
        Ok(ExrSequence {
            pattern,
            frames,
            next: 0,
            frame_rate,
            size,
        })
    }

    /// Parses `pattern` and opens the sequence; see [`ExrSequence::new`].
    ///
    /// # Errors
    /// As [`SequencePattern::parse`] and [`ExrSequence::new`].
    pub fn open(pattern: &str, range: Option<FrameRange>, frame_rate: f64) -> Result<Self> {
        Self::new(SequencePattern::parse(pattern)?, range, frame_rate)
    }

    /// The frame numbers of the sequence, in stream order.
    pub fn frames(&self) -> &[i64] {
        &self.frames
    }

    /// The pattern the files are named by.
    pub fn pattern(&self) -> &SequencePattern {
        &self.pattern
    }

    /// The path of frame `frame`.
    pub fn path(&self, frame: i64) -> PathBuf {
        self.pattern.path(frame)
    }

    fn read(&self, frame: i64) -> Result<EnvFrame> {
        let path = self.pattern.path(frame);
        let mut image = match read_image(&path) {
            Ok(image) => image,
            Err(Error::Io { source, .. }) if source.kind() == std::io::ErrorKind::NotFound => {
                return Err(Error::MissingFrame { path, frame });
            }
            Err(e) => return Err(e.in_frame(frame)),
        };
        let actual = (image.width(), image.height());
        if actual != self.size {
            return Err(Error::SizeMismatch {
                path,
                frame,
                expected: self.size,
                actual,
            });
        }
        image.number = frame;
        image.time = (frame - self.frames[0]).unsigned_abs() as f64 / self.frame_rate;
        Ok(image)
    }
}

impl EnvSource for ExrSequence {
    fn next_frame(&mut self) -> Result<Option<EnvFrame>> {
        let Some(&frame) = self.frames.get(self.next) else {
            return Ok(None);
        };
        self.next += 1;
        self.read(frame).map(Some)
    }

    fn frame_rate(&self) -> f64 {
        self.frame_rate
    }

    fn len_hint(&self) -> Option<usize> {
        Some(self.frames.len() - self.next)
    }

    fn describe(&self) -> String {
        let (first, last) = (self.frames[0], self.frames[self.frames.len() - 1]);
        format!(
            "image sequence {} ({} frames, {first}..{last}, {}x{}, {} fps)",
            self.pattern,
            self.frames.len(),
            self.size.0,
            self.size.1,
            self.frame_rate
        )
    }

    fn size(&self) -> Option<(u32, u32)> {
        Some(self.size)
    }
}
