//! Environment streams read from any byte stream — standard input above all — so that dynibl can
//! sit at the end (or in the middle) of an ffmpeg pipe.
//!
//! Two layouts are understood:
//!
//! * [`PfmStream`]: concatenated Portable FloatMap frames, what `ffmpeg … -c:v pfm -f image2pipe -`
//!   writes, decoded by [`crate::io::pfm`] (which describes the format and its two row orders,
//!   [`PfmRowOrder`]; the default is ffmpeg's, since a PFM stream on standard input comes from
//!   an ffmpeg pipe).
//! * [`RawStream`]: headerless planar `gbrpf32le` (ffmpeg's `-pix_fmt gbrpf32le -f rawvideo`),
//!   decoded by [`crate::io::raw`]. Its size and frame rate must be given.
//!
//! Zero bytes at a frame boundary end the stream cleanly (but standard input with no frame at
//! all is an error, see [`open_stdin`]); a frame cut short anywhere (in a PFM
//! header or in the pixel data) is [`Error::InvalidFile`] naming the stream and the frame, and
//! ends the stream. [`open_reader`] opens either from a [`StreamLayout`]; a PFM stream is
//! recognised by its first bytes (`PF` or `Pf`), and anything else is rejected at once with a hint
//! to give the raw layout's size.

use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use super::EnvSource;
use crate::error::{Error, Result};
use crate::frame::EnvFrame;
use crate::io::pfm::{self, PfmHeader, PfmRowOrder};
use crate::io::{checked_texels, raw, read_full};

/// The name errors give standard input.
pub const STDIN_NAME: &str = "<stdin>";

/// Buffer size of the readers: large enough for ffmpeg's pipe writes to arrive in few calls.
const BUFFER_BYTES: usize = 1 << 20;

/// Checks a frame rate given for a stream.
fn checked_rate(frame_rate: f64) -> Result<f64> {
    if frame_rate.is_finite() && frame_rate > 0.0 {
        Ok(frame_rate)
    } else {
        Err(Error::config(
            "frame rate",
            format!("{frame_rate} must be a positive number"),
        ))
    }
}

/// How the bytes of a stream are laid out.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum StreamLayout {
    /// Concatenated PFM frames, rows in the given order.
    Pfm(PfmRowOrder),
    /// Headerless planar `gbrpf32le` frames of `(width, height)`.
    RawGbrpf32le(u32, u32),
}

impl Default for StreamLayout {
    fn default() -> Self {
        StreamLayout::Pfm(PfmRowOrder::default())
    }
}

/// A stream of concatenated PFM frames from any reader (see the module docs). Frame `k` of the
/// stream (from 0) gets number `k` and time `k / frame_rate`.
pub struct PfmStream<R> {
    reader: BufReader<R>,
    name: PathBuf,
    frame_rate: f64,
    rows: PfmRowOrder,
    next: i64,
    size: Option<(u32, u32)>,
    /// The header of the next frame, read ahead (the first one, by the constructor).
    pending: Option<PfmHeader>,
    ended: bool,
    bytes: Vec<u8>,
}

impl<R> std::fmt::Debug for PfmStream<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PfmStream")
            .field("name", &self.name)
            .field("next", &self.next)
            .field("size", &self.size)
            .finish_non_exhaustive()
    }
}

impl<R: Read> PfmStream<R> {
    /// A PFM stream read from `reader`, which errors call `name`, at `frame_rate` frames per
    /// second, rows in ffmpeg's order (see [`PfmStream::with_row_order`]). The first frame's
    /// header is read at once, so the size is known; an empty stream is a stream without frames.
    ///
    /// # Errors
    /// [`Error::Config`] for a non-positive frame rate; [`Error::InvalidFile`] naming `name`
    /// and frame 0 when the stream does not start with a valid PFM header; [`Error::Io`] when
    /// reading fails.
    pub fn new(reader: R, name: impl Into<PathBuf>, frame_rate: f64) -> Result<Self> {
        let frame_rate = checked_rate(frame_rate)?;
        let mut stream = PfmStream {
            reader: BufReader::with_capacity(BUFFER_BYTES, reader),
            name: name.into(),
            frame_rate,
            rows: PfmRowOrder::default(),
            next: 0,
            size: None,
            pending: None,
            ended: false,
            bytes: Vec::new(),
        };
        match pfm::read_header(&mut stream.reader, &stream.name, 0)? {
            None => stream.ended = true,
            Some(h) => {
                stream.size = Some((h.width, h.height));
                stream.pending = Some(h);
            }
        }
        Ok(stream)
    }

    /// The stream with its rows read in `order`.
    #[must_use]
    pub fn with_row_order(mut self, order: PfmRowOrder) -> Self {
        self.rows = order;
        self
    }

    /// The name errors give the stream.
    pub fn name(&self) -> &Path {
        &self.name
    }

    /// Reads frame `self.next` (header already read) and converts it.
    fn read_frame(&mut self, header: PfmHeader) -> Result<EnvFrame> {
        let frame = self.next;
        let need = header.data_bytes();
        self.bytes.resize(need, 0);
        let got = read_full(&mut self.reader, &mut self.bytes, &self.name)?;
        if got < need {
            return Err(Error::InvalidFile {
                path: self.name.clone(),
                frame: Some(frame),
                reason: format!(
                    "frame cut short: the stream ended after {got} of its {need} bytes of pixel data"
                ),
            });
        }
        let expected = self.size.unwrap_or((header.width, header.height));
        if (header.width, header.height) != expected {
            return Err(Error::SizeMismatch {
                path: self.name.clone(),
                frame,
                expected,
                actual: (header.width, header.height),
            });
        }
        let texels = pfm::decode_pixels(&header, &self.bytes, self.rows);
        let env = EnvFrame::new(
            frame,
            frame as f64 / self.frame_rate,
            header.width,
            header.height,
            texels,
        );
        crate::frame::check_radiance(&env, &self.name, Some(frame))?;
        Ok(env)
    }
}

impl<R: Read + Send> EnvSource for PfmStream<R> {
    fn next_frame(&mut self) -> Result<Option<EnvFrame>> {
        if self.ended {
            return Ok(None);
        }
        let header = match self.pending.take() {
            Some(h) => h,
            None => match pfm::read_header(&mut self.reader, &self.name, self.next) {
                Ok(Some(h)) => h,
                Ok(None) => {
                    self.ended = true;
                    return Ok(None);
                }
                Err(e) => {
                    // A broken header leaves no way to find the next frame.
                    self.ended = true;
                    return Err(e);
                }
            },
        };
        let result = self.read_frame(header);
        match &result {
            Err(Error::SizeMismatch { .. }) => {}
            Err(_) => self.ended = true,
            Ok(_) => {}
        }
        self.next += 1;
        result.map(Some)
    }

    fn frame_rate(&self) -> f64 {
        self.frame_rate
    }

    fn len_hint(&self) -> Option<usize> {
        self.ended.then_some(0)
    }

    fn describe(&self) -> String {
        match self.size {
            Some((w, h)) => format!(
                "PFM stream {} ({w}x{h}, {} fps)",
                self.name.display(),
                self.frame_rate
            ),
            None => format!("PFM stream {} (empty)", self.name.display()),
        }
    }

    fn size(&self) -> Option<(u32, u32)> {
        self.size
    }
}

/// A stream of headerless planar `gbrpf32le` frames of a given size from any reader (see the
/// module docs). Frame `k` of the stream (from 0) gets number `k` and time `k / frame_rate`.
pub struct RawStream<R> {
    reader: BufReader<R>,
    name: PathBuf,
    width: u32,
    height: u32,
    frame_rate: f64,
    next: i64,
    ended: bool,
    bytes: Vec<u8>,
}

impl<R> std::fmt::Debug for RawStream<R> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RawStream")
            .field("name", &self.name)
            .field("size", &(self.width, self.height))
            .field("next", &self.next)
            .finish_non_exhaustive()
    }
}

impl<R: Read> RawStream<R> {
    /// A raw `gbrpf32le` stream of `width`×`height` frames read from `reader`, which errors
    /// call `name`, at `frame_rate` frames per second.
    ///
    /// # Errors
    /// [`Error::Config`] for a non-positive frame rate; [`Error::InvalidFile`] for a zero or
    /// huge size.
    pub fn new(
        reader: R,
        name: impl Into<PathBuf>,
        (width, height): (u32, u32),
        frame_rate: f64,
    ) -> Result<Self> {
        let name = name.into();
        let frame_rate = checked_rate(frame_rate)?;
        checked_texels(&name, None, width, height)?;
        Ok(RawStream {
            reader: BufReader::with_capacity(BUFFER_BYTES, reader),
            name,
            width,
            height,
            frame_rate,
            next: 0,
            ended: false,
            bytes: Vec::new(),
        })
    }

    /// Bytes of one frame: three planes of `W·H` floats.
    pub fn frame_bytes(&self) -> usize {
        raw::frame_bytes(self.width, self.height)
    }
}

impl<R: Read + Send> EnvSource for RawStream<R> {
    fn next_frame(&mut self) -> Result<Option<EnvFrame>> {
        if self.ended {
            return Ok(None);
        }
        let need = self.frame_bytes();
        self.bytes.resize(need, 0);
        let got = match read_full(&mut self.reader, &mut self.bytes, &self.name) {
            Ok(n) => n,
            Err(e) => {
                self.ended = true;
                return Err(e);
            }
        };
        let frame = self.next;
        if got == 0 {
            self.ended = true;
            return Ok(None);
        }
        self.next += 1;
        if got < need {
            self.ended = true;
            return Err(Error::InvalidFile {
                path: self.name.clone(),
                frame: Some(frame),
                reason: format!(
                    "frame cut short: the stream ended after {got} of the {need} bytes of a {}x{} \
                     gbrpf32le frame",
                    self.width, self.height
                ),
            });
        }
        let texels = raw::decode_gbrpf32le(&self.bytes, self.width, self.height);
        let env = EnvFrame::new(
            frame,
            frame as f64 / self.frame_rate,
            self.width,
            self.height,
            texels,
        );
        crate::frame::check_radiance(&env, &self.name, Some(frame))?;
        Ok(Some(env))
    }

    fn frame_rate(&self) -> f64 {
        self.frame_rate
    }

    fn len_hint(&self) -> Option<usize> {
        self.ended.then_some(0)
    }

    fn describe(&self) -> String {
        format!(
            "raw gbrpf32le stream {} ({}x{}, {} fps)",
            self.name.display(),
            self.width,
            self.height,
            self.frame_rate
        )
    }

    fn size(&self) -> Option<(u32, u32)> {
        Some((self.width, self.height))
    }
}

/// Opens a stream read from `reader` (called `name` in errors) with the given layout.
///
/// # Errors
/// As [`PfmStream::new`] and [`RawStream::new`].
pub fn open_reader<R: Read + Send + 'static>(
    reader: R,
    name: impl Into<PathBuf>,
    layout: StreamLayout,
    frame_rate: f64,
) -> Result<Box<dyn EnvSource>> {
    Ok(match layout {
        StreamLayout::RawGbrpf32le(w, h) => {
            Box::new(RawStream::new(reader, name, (w, h), frame_rate)?)
        }
        StreamLayout::Pfm(rows) => {
            Box::new(PfmStream::new(reader, name, frame_rate)?.with_row_order(rows))
        }
    })
}

/// Opens standard input as a stream; see [`open_reader`]. Unlike a stream from any reader,
/// standard input must hold at least one frame: nothing on it (`dynibl stream --env -` run
/// without a pipe, or a producer that failed) is an error rather than an empty video.
///
/// # Errors
/// As [`open_reader`], naming [`STDIN_NAME`]; [`Error::InvalidFile`] when standard input ends
/// before its first frame (at once for PFM, whose first header is read here; at the first
/// [`EnvSource::next_frame`] for the raw layout).
pub fn open_stdin(layout: StreamLayout, frame_rate: f64) -> Result<Box<dyn EnvSource>> {
    let inner = open_reader(std::io::stdin(), STDIN_NAME, layout, frame_rate)?;
    if matches!(layout, StreamLayout::Pfm(_)) && inner.len_hint() == Some(0) {
        return Err(no_frames_on_stdin(layout));
    }
    Ok(Box::new(NonEmpty {
        inner,
        layout,
        frames: 0,
        failed: false,
    }))
}

/// The error for standard input that ends before its first frame.
fn no_frames_on_stdin(layout: StreamLayout) -> Error {
    let producer = match layout {
        StreamLayout::Pfm(_) => "ffmpeg -i INPUT -c:v pfm -f image2pipe -",
        StreamLayout::RawGbrpf32le(..) => "ffmpeg -i INPUT -pix_fmt gbrpf32le -f rawvideo -",
    };
    Error::invalid(
        STDIN_NAME,
        format!(
            "no frames were read from stdin: it was empty; pipe frames into dynibl (e.g. \
             `{producer} | dynibl stream --env - …`)"
        ),
    )
}

/// A source that fails, rather than ending, when its stream ends before the first frame.
struct NonEmpty {
    inner: Box<dyn EnvSource>,
    layout: StreamLayout,
    frames: u64,
    failed: bool,
}

impl EnvSource for NonEmpty {
    fn next_frame(&mut self) -> Result<Option<EnvFrame>> {
        if self.failed {
            return Ok(None);
        }
        let next = self.inner.next_frame();
        match &next {
            Ok(Some(_)) => self.frames += 1,
            Ok(None) if self.frames == 0 => {
                self.failed = true;
                return Err(no_frames_on_stdin(self.layout));
            }
            _ => {}
        }
        next
    }
    fn frame_rate(&self) -> f64 {
        self.inner.frame_rate()
    }
    fn len_hint(&self) -> Option<usize> {
        self.inner.len_hint()
    }
    fn describe(&self) -> String {
        self.inner.describe()
    }
    fn size(&self) -> Option<(u32, u32)> {
        self.inner.size()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    fn pfm_frame(header: &str, samples: &[f32], little: bool) -> Vec<u8> {
        let mut out = header.as_bytes().to_vec();
        for v in samples {
            out.extend(if little {
                v.to_le_bytes()
            } else {
                v.to_be_bytes()
            });
        }
        out
    }

    #[test]
    fn pfm_row_orders_and_byte_orders() {
        // A 1x2 RGB image whose file rows are (1, 2, 3) then (4, 5, 6).
        let samples = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let (first, second) = (Vec3::new(1.0, 2.0, 3.0), Vec3::new(4.0, 5.0, 6.0));
        for (header, little) in [("PF\n1 2\n-1.0\n", true), ("PF\n1 2\n1.0\n", false)] {
            for (order, top) in [
                (PfmRowOrder::TopToBottom, first),
                (PfmRowOrder::BottomToTop, second),
            ] {
                let bytes = pfm_frame(header, &samples, little);
                let mut s = PfmStream::new(std::io::Cursor::new(bytes), "t", 10.0)
                    .unwrap()
                    .with_row_order(order);
                let f = s.next_frame().unwrap().unwrap();
                assert_eq!(f.texel(0, 0), top, "{order:?}");
                assert_eq!(f.texel(0, 1), if top == first { second } else { first });
                assert!(s.next_frame().unwrap().is_none());
            }
        }
    }

    #[test]
    fn grey_pfm_and_scale() {
        let bytes = pfm_frame("Pf\n2 1\n-4\n", &[8.0, 2.0], true);
        let mut s = PfmStream::new(std::io::Cursor::new(bytes), "t", 10.0).unwrap();
        let f = s.next_frame().unwrap().unwrap();
        assert_eq!(f.texels(), &[Vec3::splat(2.0), Vec3::splat(0.5)]);
    }

    #[test]
    fn truncated_header_names_the_frame() {
        let mut bytes = pfm_frame("PF\n1 1\n-1.0\n", &[1.0, 2.0, 3.0], true);
        bytes.extend(b"PF\n1 ");
        let mut s = PfmStream::new(std::io::Cursor::new(bytes), "<stdin>", 10.0).unwrap();
        assert!(s.next_frame().unwrap().is_some());
        let e = s.next_frame().unwrap_err();
        assert!(
            matches!(&e, Error::InvalidFile { frame: Some(1), .. }),
            "{e}"
        );
        assert!(e.to_string().contains("<stdin> (frame 1)"), "{e}");
        assert!(s.next_frame().unwrap().is_none());
    }
}
