//! Rendered frames as a PFM stream on standard output (`-o -`), so that dynibl can sit in the
//! middle of an ffmpeg pipe (`… | dynibl stream --env - -o - | ffmpeg -f image2pipe -c:v pfm
//! -i - …`): [`PfmWriter::stdout`] is a [`PfmWriter`] of [`crate::io::pfm`] on a large
//! buffer over standard output, rows in ffmpeg's order unless told otherwise; any `PfmWriter`
//! is a [`FrameSink`] whose `finish` flushes it. What it writes,
//! [`crate::source::stream::PfmStream`] with the same row order reads back bit for bit.

use std::io::{BufWriter, Stdout, Write};

use super::FrameSink;
use crate::error::Result;
use crate::frame::RenderedFrame;
use crate::io::pfm::PfmWriter;

/// The name errors give standard output.
pub const STDOUT_NAME: &str = "<stdout>";

impl PfmWriter<BufWriter<Stdout>> {
    /// A PFM stream on standard output.
    pub fn stdout() -> Self {
        PfmWriter::new(
            BufWriter::with_capacity(1 << 20, std::io::stdout()),
            STDOUT_NAME,
        )
    }
}

/// A PFM stream; [`FrameSink::finish`] flushes it.
impl<W: Write + Send> FrameSink for PfmWriter<W> {
    fn write(&mut self, frame: &RenderedFrame) -> Result<()> {
        self.write_frame(frame)
    }

    fn finish(&mut self) -> Result<()> {
        self.flush()
    }
}
