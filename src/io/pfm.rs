//! Portable FloatMap (PFM) frames: the header, the pixel data in both row orders, and
//! [`PfmWriter`], which writes concatenated frames to any writer.
//!
//! Each frame is an ASCII header `PF\n<W> <H>\n<scale>\n` (`Pf` for one grey channel) followed
//! by `W·H·C` 32-bit floats, little-endian when `scale < 0` and big-endian otherwise. Reading,
//! grey frames are replicated to RGB, and samples are divided by `|scale|` when it is not 1, as
//! ffmpeg's own PFM decoder does. [`PfmWriter`] writes RGB frames with the header
//! `PF\n<W> <H>\n-1.0\n` (little-endian), which the reader gives back bit for bit.
//!
//! **Row order.** PFM has two conventions ([`PfmRowOrder`]): Debevec's page, Netpbm and GIMP
//! store rows bottom to top; Photoshop — and ffmpeg, whose PFM encoder and decoder (checked
//! with ffmpeg 5.1 against `-f rawvideo` of the same frames) store them top to bottom like
//! every other Netpbm format. Nothing in the header tells them apart, so the order is a
//! setting; the default is ffmpeg's, since a PFM stream in a pipe comes from or goes to ffmpeg.
//!
//! The stream adapters are [`crate::source::stream::PfmStream`] (frames from standard input)
//! and the PFM sink of [`crate::output::stream`] (frames to standard output).

use std::io::{BufRead, ErrorKind, Write};
use std::path::{Path, PathBuf};

use glam::Vec3;

use super::{checked_texels, read_full};
use crate::error::{Error, Result};
use crate::frame::{EnvFrame, RenderedFrame};

/// The order of the rows of a PFM raster (see the module docs).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum PfmRowOrder {
    /// The first row of the raster is the image's top row: ffmpeg's and Photoshop's order.
    #[default]
    TopToBottom,
    /// The first row of the raster is the image's bottom row: the order of Debevec's
    /// description, Netpbm (`pamtopfm`) and GIMP.
    BottomToTop,
}

impl std::str::FromStr for PfmRowOrder {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.to_ascii_lowercase().as_str() {
            "top-down" | "top-to-bottom" | "ffmpeg" => Ok(PfmRowOrder::TopToBottom),
            "bottom-up" | "bottom-to-top" | "netpbm" => Ok(PfmRowOrder::BottomToTop),
            _ => Err(format!(
                "unknown PFM row order `{s}` (expected top-down or bottom-up)"
            )),
        }
    }
}

/// The header of one PFM frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PfmHeader {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Whether the frame has one grey channel (`Pf`) rather than RGB (`PF`).
    pub grey: bool,
    /// The scale field: its sign gives the byte order (negative: little-endian), its magnitude
    /// the factor the stored samples are divided by.
    pub scale: f32,
}

impl PfmHeader {
    /// Channels per pixel: 1 or 3.
    pub fn channels(&self) -> usize {
        if self.grey { 1 } else { 3 }
    }

    /// Whether the samples are little-endian.
    pub fn little_endian(&self) -> bool {
        self.scale.is_sign_negative()
    }

    /// Bytes of pixel data after the header.
    pub fn data_bytes(&self) -> usize {
        self.width as usize * self.height as usize * self.channels() * 4
    }
}

/// How a header token appears in messages: its first 16 bytes with everything but printable
/// ASCII escaped (`\x1b`, `\n`), and `…` when longer, so that binary garbage on standard input
/// never reaches the terminal raw.
fn shown(token: &[u8]) -> String {
    const SHOWN: usize = 16;
    let mut out: String = token[..token.len().min(SHOWN)].escape_ascii().to_string();
    if token.len() > SHOWN {
        out.push('…');
    }
    out
}

/// Reads one whitespace-delimited header token, skipping leading whitespace and consuming the one
/// whitespace byte that ends it. `None` when the stream ends first.
fn read_token(reader: &mut impl BufRead, name: &Path) -> Result<Option<Vec<u8>>> {
    const MAX_TOKEN: usize = 32;
    let mut token = Vec::new();
    loop {
        let mut byte = [0u8; 1];
        match reader.read(&mut byte) {
            Ok(0) => return Ok(None),
            Ok(_) => {}
            Err(e) if e.kind() == ErrorKind::Interrupted => continue,
            Err(e) => return Err(Error::io(name, e)),
        }
        if byte[0].is_ascii_whitespace() {
            if token.is_empty() {
                continue;
            }
            return Ok(Some(token));
        }
        token.push(byte[0]);
        if token.len() > MAX_TOKEN {
            return Ok(Some(token));
        }
    }
}

/// Reads the header of frame `frame` of the stream `name`: magic `PF`/`Pf`, width, height and
/// scale, the last followed by exactly one whitespace byte. `None` when the stream ends cleanly
/// before the header's first byte.
///
/// # Errors
/// [`Error::InvalidFile`] naming `name` and `frame` for a header cut short, garbage or a size
/// beyond [`super::MAX_TEXELS`]; [`Error::Io`] when reading fails.
pub(crate) fn read_header(
    reader: &mut impl BufRead,
    name: &Path,
    frame: i64,
) -> Result<Option<PfmHeader>> {
    let invalid = |reason: String| Error::InvalidFile {
        path: name.to_path_buf(),
        frame: Some(frame),
        reason,
    };
    let mut magic = [0u8; 2];
    match read_full(reader, &mut magic, name)? {
        0 => return Ok(None),
        2 => {}
        _ => {
            return Err(invalid(
                "the stream ended inside the frame's PFM header".into(),
            ));
        }
    }
    let grey = match &magic {
        b"PF" => false,
        b"Pf" => true,
        other => {
            return Err(invalid(format!(
                "not a PFM frame: it starts with bytes {:02x} {:02x}, not `PF` or `Pf` (for raw \
                 gbrpf32le give the video size)",
                other[0], other[1]
            )));
        }
    };
    let mut field = |what: &str| -> Result<Vec<u8>> {
        read_token(reader, name)?.ok_or_else(|| {
            invalid(format!(
                "the stream ended inside the frame's PFM header (before its {what})"
            ))
        })
    };
    let (w, h, s) = (field("width")?, field("height")?, field("scale")?);
    let text = |v: &[u8]| std::str::from_utf8(v).ok().map(str::to_owned);
    let dim = |v: &[u8], what: &str| {
        text(v).and_then(|t| t.parse::<u32>().ok()).ok_or_else(|| {
            invalid(format!(
                "PFM {what} `{}` is not a whole number; the input is not a PFM stream",
                shown(v)
            ))
        })
    };
    let (width, height) = (dim(&w, "width")?, dim(&h, "height")?);
    let scale = text(&s)
        .and_then(|t| t.parse::<f32>().ok())
        .filter(|v| v.is_finite() && *v != 0.0)
        .ok_or_else(|| {
            invalid(format!(
                "PFM scale `{}` is not a finite non-zero number; the input is not a PFM stream",
                shown(&s)
            ))
        })?;
    checked_texels(name, Some(frame), width, height)?;
    Ok(Some(PfmHeader {
        width,
        height,
        grey,
        scale,
    }))
}

/// The texels, top row first, of a frame with `header` whose pixel data is `bytes`
/// ([`PfmHeader::data_bytes`] of them) stored in `rows` order: grey replicated to RGB, samples
/// divided by `|scale|` when it is not 1.
pub(crate) fn decode_pixels(header: &PfmHeader, bytes: &[u8], rows: PfmRowOrder) -> Vec<Vec3> {
    let (w, h, c) = (
        header.width as usize,
        header.height as usize,
        header.channels(),
    );
    let little = header.little_endian();
    // ffmpeg's decoder reads v = stored / |scale|; 1 leaves the bits untouched.
    let scale = header.scale.abs();
    let sample = |k: usize| {
        let b: [u8; 4] = bytes[4 * k..4 * k + 4].try_into().unwrap_or([0; 4]);
        let v = if little {
            f32::from_le_bytes(b)
        } else {
            f32::from_be_bytes(b)
        };
        if scale == 1.0 { v } else { v / scale }
    };
    let mut texels = Vec::with_capacity(w * h);
    for j in 0..h {
        // Image row j (from the top) is file row j, or h - 1 - j when the file starts at the
        // bottom.
        let r = match rows {
            PfmRowOrder::TopToBottom => j,
            PfmRowOrder::BottomToTop => h - 1 - j,
        };
        for i in 0..w {
            let k = (r * w + i) * c;
            texels.push(if c == 1 {
                Vec3::splat(sample(k))
            } else {
                Vec3::new(sample(k), sample(k + 1), sample(k + 2))
            });
        }
    }
    texels
}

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
    pub fn write_frame(&mut self, frame: &RenderedFrame) -> Result<()> {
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
                assert_eq!(back.number, k);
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
