//! Writing rendered frames as a PFM stream to any writer — standard output above all (`-o -`),
//! so that dynibl can sit in the middle of an ffmpeg pipe (`… | dynibl stream --env - -o - |
//! ffmpeg -f image2pipe -c:v pfm -i - …`).
//!
//! Every frame is a complete Portable FloatMap: the header `PF\n<W> <H>\n-1.0\n` (RGB,
//! little-endian) followed by `W·H` RGB triples of `f32`, rows in a [`PfmRowOrder`]: by default
//! ffmpeg's top to bottom, or bottom to top for Netpbm-convention readers (see
//! [`crate::source::stream`] on the two conventions). It is what
//! [`crate::source::stream::PfmStream`] with the same order reads back bit for bit.

use std::io::{BufWriter, Stdout, Write};
use std::path::{Path, PathBuf};

use glam::Vec3;

use crate::error::{Error, Result};
use crate::frame::{EnvFrame, Frame};
use crate::source::stream::PfmRowOrder;

/// The name errors give standard output.
pub const STDOUT_NAME: &str = "<stdout>";

/// A writer of concatenated PFM frames.
#[derive(Debug)]
pub struct PfmWriter<W: Write> {
    writer: W,
    name: PathBuf,
    rows: PfmRowOrder,
    frames: u64,
    bytes: Vec<u8>,
    /// Set once a write failed: the stream is cut, and the error has been reported.
    broken: bool,
}

impl PfmWriter<BufWriter<Stdout>> {
    /// A PFM stream on standard output.
    pub fn stdout() -> Self {
        PfmWriter::new(
            BufWriter::with_capacity(1 << 20, std::io::stdout()),
            STDOUT_NAME,
        )
    }
}

impl<W: Write> PfmWriter<W> {
    /// A PFM stream written to `writer`, which errors call `name`, rows in ffmpeg's order (see
    /// [`PfmWriter::with_row_order`]).
    pub fn new(writer: W, name: impl Into<PathBuf>) -> Self {
        PfmWriter {
            writer,
            name: name.into(),
            rows: PfmRowOrder::default(),
            frames: 0,
            bytes: Vec::new(),
            broken: false,
        }
    }

    /// The writer with its rows written in `order`.
    #[must_use]
    pub fn with_row_order(mut self, order: PfmRowOrder) -> Self {
        self.rows = order;
        self
    }

    /// The name errors give the stream.
    pub fn name(&self) -> &Path {
        &self.name
    }

    /// Frames written so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Writes one `width`×`height` frame of row-major pixels, rows top to bottom.
    ///
    /// # Errors
    /// [`Error::Config`] when `pixels` does not hold `width·height` pixels; [`Error::Io`]
    /// naming the stream when writing fails (a closed pipe included).
    pub fn write_pixels(&mut self, width: u32, height: u32, pixels: &[Vec3]) -> Result<()> {
        let w = width as usize;
        if w == 0 || height == 0 || pixels.len() != w * height as usize {
            return Err(Error::config(
                "PFM frame",
                format!(
                    "{} pixels do not make a {width}x{height} image",
                    pixels.len()
                ),
            ));
        }
        self.bytes.clear();
        self.bytes
            .extend_from_slice(format!("PF\n{width} {height}\n-1.0\n").as_bytes());
        let mut put = |row: &[Vec3]| {
            for v in row.iter().flat_map(|p| p.to_array()) {
                self.bytes.extend_from_slice(&v.to_le_bytes());
            }
        };
        match self.rows {
            PfmRowOrder::TopToBottom => pixels.chunks_exact(w).for_each(&mut put),
            // The last image row is the first in the file.
            PfmRowOrder::BottomToTop => pixels.chunks_exact(w).rev().for_each(&mut put),
        }
        if let Err(e) = self.writer.write_all(&self.bytes) {
            self.broken = true;
            return Err(Error::io(&self.name, e));
        }
        self.frames += 1;
        Ok(())
    }

    /// Writes a rendered frame.
    ///
    /// # Errors
    /// As [`PfmWriter::write_pixels`].
    pub fn write_frame(&mut self, frame: &Frame) -> Result<()> {
        self.write_pixels(frame.width, frame.height, &frame.pixels)
    }

    /// Writes an environment frame.
    ///
    /// # Errors
    /// As [`PfmWriter::write_pixels`].
    pub fn write_env(&mut self, frame: &EnvFrame) -> Result<()> {
        self.write_pixels(frame.width(), frame.height(), frame.texels())
    }

    /// Flushes what is buffered to the underlying writer. After a failed write (a reader that
    /// closed the pipe, say) there is nothing left to flush, and this does nothing.
    ///
    /// # Errors
    /// [`Error::Io`] naming the stream.
    pub fn flush(&mut self) -> Result<()> {
        if self.broken {
            return Ok(());
        }
        self.writer.flush().map_err(|e| {
            self.broken = true;
            Error::io(&self.name, e)
        })
    }

    /// The underlying writer (not flushed).
    pub fn into_inner(self) -> W {
        self.writer
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::source::EnvSource;
    use crate::source::stream::PfmStream;

    #[test]
    fn round_trip_is_bit_exact_in_both_row_orders() {
        let texels: Vec<Vec3> = (0..12)
            .map(|k| Vec3::new(k as f32 * 0.37, -(k as f32), f32::from_bits(k + 1)))
            .collect();
        let frame = EnvFrame::new(0, 0.0, 4, 3, texels);
        let row_bytes = |bytes: &[u8], r: usize| -> Vec<u8> {
            let start = "PF\n4 3\n-1.0\n".len() + r * 4 * 12;
            bytes[start..start + 4 * 12].to_vec()
        };
        for order in [PfmRowOrder::TopToBottom, PfmRowOrder::BottomToTop] {
            let mut w = PfmWriter::new(Vec::new(), "mem").with_row_order(order);
            w.write_env(&frame).unwrap();
            w.write_env(&frame).unwrap();
            let bytes = w.into_inner();
            assert_eq!(bytes.len(), 2 * ("PF\n4 3\n-1.0\n".len() + 12 * 12));
            // The image's top row is the file's first row, or its last.
            let top: Vec<u8> = frame
                .row(0)
                .iter()
                .flat_map(|p| p.to_array())
                .flat_map(f32::to_le_bytes)
                .collect();
            let file_row = if order == PfmRowOrder::TopToBottom {
                0
            } else {
                2
            };
            assert_eq!(row_bytes(&bytes, file_row), top, "{order:?}");
            let mut r = PfmStream::new(std::io::Cursor::new(bytes), "mem", 1.0)
                .unwrap()
                .with_row_order(order);
            for k in 0..2 {
                let back = r.next_frame().unwrap().unwrap();
                assert_eq!(back.index, k);
                let same =
                    back.texels().iter().zip(frame.texels()).all(|(a, b)| {
                        a.to_array().map(f32::to_bits) == b.to_array().map(f32::to_bits)
                    });
                assert!(same, "{order:?}: frame {k} differs after the round trip");
            }
            assert!(r.next_frame().unwrap().is_none());
        }
    }
}
