//! The crate's error type, grouped by cause. Every variant that comes from input names the file
//! (and the frame, where there is one) at fault, so a message is enough to find the problem.

use std::path::PathBuf;

/// Shorthand for results whose error is [`Error`].
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Everything that can go wrong in dynibl.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The operating system refused a read or a write.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file being read or written.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },

    /// A file exists but its contents are not a valid image of a kind dynibl reads.
    #[error("{}{}: {reason}", path.display(), frame_suffix(*frame))]
    InvalidFile {
        /// The file at fault.
        path: PathBuf,
        /// The frame number of the file within its sequence, if it belongs to one.
        frame: Option<i64>,
        /// What is wrong with it.
        reason: String,
    },

    /// A file is valid but uses something dynibl does not support (a channel layout, say).
    #[error("{}{}: not supported: {reason}", path.display(), frame_suffix(*frame))]
    NotSupported {
        /// The file at fault.
        path: PathBuf,
        /// The frame number of the file within its sequence, if it belongs to one.
        frame: Option<i64>,
        /// What is not supported.
        reason: String,
    },

    /// A frame of a sequence is missing on disk.
    #[error("{}: frame {frame} of the sequence is missing", path.display())]
    MissingFrame {
        /// The path the frame was expected at.
        path: PathBuf,
        /// The missing frame number.
        frame: i64,
    },

    /// A sequence found on disk (no frame range given) has a hole: a sparse sequence must be
    /// asked for frame by frame, so that a lost file is never skipped unnoticed.
    #[error(
        "sequence `{pattern}`: frame {missing} is missing (the files go from frame {before} to \
         frame {after}); restore it, or give the frames to read with --frames (e.g. \
         `--frames {},{}`) for a sparse sequence",
        span(*first, *before), span(*after, *last)
    )]
    SequenceGap {
        /// The sequence's pattern, as given.
        pattern: String,
        /// The first missing frame number.
        missing: i64,
        /// The frame before the gap.
        before: i64,
        /// The frame after the gap.
        after: i64,
        /// The sequence's first frame on disk.
        first: i64,
        /// The sequence's last frame on disk.
        last: i64,
    },

    /// An output that cannot be written as asked: it would overwrite an input or another
    /// output, its folder cannot be made or written, or another run is writing it.
    #[error("{}: {reason}", path.display())]
    Output {
        /// The output file, pattern or folder at fault.
        path: PathBuf,
        /// What is wrong and what to do.
        reason: String,
    },

    /// The memory a run needs could not be had.
    #[error("not enough memory for {what}: about {} MiB needed; {advice}", bytes.div_ceil(1 << 20))]
    OutOfMemory {
        /// What the memory is for (naming the size).
        what: String,
        /// How many bytes were asked for.
        bytes: u64,
        /// What to do.
        advice: String,
    },

    /// A frame's size differs from the first frame of its stream.
    #[error(
        "{} (frame {frame}): size {}x{} differs from the stream's {}x{}",
        path.display(), actual.0, actual.1, expected.0, expected.1
    )]
    SizeMismatch {
        /// The file at fault.
        path: PathBuf,
        /// Its frame number.
        frame: i64,
        /// The size of the stream's first frame.
        expected: (u32, u32),
        /// The size of this frame.
        actual: (u32, u32),
    },

    /// A sequence pattern such as `env.%04d.exr` could not be understood.
    #[error("sequence pattern `{pattern}`: {reason}")]
    Pattern {
        /// The pattern as given.
        pattern: String,
        /// What is wrong with it.
        reason: String,
    },

    /// A frame range such as `1-100x2` could not be understood.
    #[error("frame range `{spec}`: {reason}")]
    FrameRange {
        /// The range as given.
        spec: String,
        /// What is wrong with it.
        reason: String,
    },

    /// A configuration value is out of its valid range.
    #[error("invalid {name}: {reason}")]
    Config {
        /// The parameter's name, as the user sees it.
        name: &'static str,
        /// Why the value is rejected.
        reason: String,
    },

    /// The GPU backend failed: no adapter, a device that was lost or ran out of memory, or a
    /// kernel that could not be built.
    #[error("GPU{}: {reason}", frame_suffix(*frame))]
    Gpu {
        /// The frame being rendered when it failed, if any.
        frame: Option<i64>,
        /// What went wrong.
        reason: String,
    },
}

/// `a-b`, or `a` alone when the span is one frame.
fn span(a: i64, b: i64) -> String {
    if a == b {
        a.to_string()
    } else {
        format!("{a}-{b}")
    }
}

fn frame_suffix(frame: Option<i64>) -> String {
    frame.map(|f| format!(" (frame {f})")).unwrap_or_default()
}

impl Error {
    /// An [`Error::Io`] for `path`.
    pub fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.into(),
            source,
        }
    }

    /// An [`Error::InvalidFile`] for `path`, outside any sequence.
    pub fn invalid(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::InvalidFile {
            path: path.into(),
            frame: None,
            reason: reason.into(),
        }
    }

    /// An [`Error::Output`] for `path`.
    pub fn output(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::Output {
            path: path.into(),
            reason: reason.into(),
        }
    }

    /// An [`Error::Gpu`], for `frame` when one was being rendered.
    pub fn gpu(frame: Option<i64>, reason: impl Into<String>) -> Self {
        Error::Gpu {
            frame,
            reason: reason.into(),
        }
    }

    /// An [`Error::Config`] for the parameter `name`.
    pub fn config(name: &'static str, reason: impl Into<String>) -> Self {
        Error::Config {
            name,
            reason: reason.into(),
        }
    }

    /// Attaches a frame number to a file error that has none yet.
    #[must_use]
    pub fn in_frame(mut self, frame_number: i64) -> Self {
        match &mut self {
            Error::InvalidFile { frame, .. } | Error::NotSupported { frame, .. }
                if frame.is_none() =>
            {
                *frame = Some(frame_number);
            }
            _ => {}
        }
        self
    }
}
