//! File formats: everything that turns bytes on disk or in a pipe into frames and back.
//!
//! * [`exr`]: OpenEXR images, read in every compression the `exr` crate knows and written
//!   with a chosen compression, precision and header attributes;
//! * [`hdr`]: Radiance RGBE (`.hdr`) images;
//! * [`pfm`]: Portable FloatMap frames, the layout of ffmpeg's PFM pipes, read and written;
//! * [`raw`]: headerless planar `gbrpf32le` frames (ffmpeg's raw video);
//! * [`video`]: HDR video — the colour mathematics of PQ, HLG and the SDR curves, the FFmpeg
//!   helpers that decoding and encoding share, and the linear encoding of dynibl's FFV1 files.
//!
//! Here too: [`read_image`], which tells EXR from `.hdr` by the file's first bytes, the size
//! limit [`MAX_TEXELS`] of the image and stream readers, and [`write_atomically`], through
//! which every file dynibl writes appears complete or not at all. The sources of [`crate::source`] and the
//! sinks of [`crate::output`] are the stream-side adapters over these formats; tonemapped PNG,
//! a display format rather than an interchange one, is written by [`crate::output::png`].
//!
//! The image readers take regular files only (a device such as `/dev/zero`, a FIFO or a folder
//! is refused before it is opened) and refuse images with texels beyond
//! [`crate::frame::MAX_RADIANCE`], naming the texel.

pub mod exr;
pub mod hdr;
pub mod pfm;
pub mod raw;
pub mod video;

use std::fs::File;
use std::io::{BufReader, BufWriter, ErrorKind, Read, Seek, SeekFrom, Write};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

use crate::error::{Error, Result};
use crate::frame::EnvFrame;

/// The largest image, in texels, that the readers accept (a 16k × 16k map); larger headers
/// are almost certainly corrupt and would exhaust memory.
pub const MAX_TEXELS: u64 = 1 << 28;

/// The image formats dynibl reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ImageFormat {
    /// OpenEXR.
    Exr,
    /// Radiance RGBE (`.hdr`).
    Hdr,
}

/// The format of the image at `path` as [`read_image`] decides it: from its magic bytes, else
/// (for a file too damaged to have them) from its extension.
///
/// # Errors
/// [`Error::Io`] when the file cannot be opened; [`Error::InvalidFile`] for an empty or
/// non-regular file; [`Error::NotSupported`] when neither the contents nor the extension name
/// a format dynibl reads.
pub fn image_format(path: impl AsRef<Path>) -> Result<ImageFormat> {
    detect_format(path.as_ref())
}

/// The format of `path`, from its magic bytes, else from its extension.
fn detect_format(path: &Path) -> Result<ImageFormat> {
    let (_, head) = open_with_magic(path)?;
    if head.starts_with(&exr::EXR_MAGIC) {
        return Ok(ImageFormat::Exr);
    }
    if head.starts_with(b"#?") {
        return Ok(ImageFormat::Hdr);
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    match ext.as_deref() {
        // The readers say what is wrong with the contents.
        Some("exr") => Ok(ImageFormat::Exr),
        Some("hdr" | "pic" | "rgbe") => Ok(ImageFormat::Hdr),
        _ => Err(Error::NotSupported {
            path: path.to_owned(),
            frame: None,
            reason: "unknown image format (dynibl reads OpenEXR and Radiance .hdr)".to_owned(),
        }),
    }
}

/// Reads an OpenEXR or Radiance `.hdr` image, recognised by its magic bytes (or, failing
/// that, its extension), into a frame with index 0 and time 0.
///
/// # Errors
/// As [`exr::read_exr`] and [`hdr::read_hdr`]; [`Error::NotSupported`] for any other format.
pub fn read_image(path: impl AsRef<Path>) -> Result<EnvFrame> {
    let path = path.as_ref();
    match detect_format(path)? {
        ImageFormat::Exr => exr::read_exr(path),
        ImageFormat::Hdr => hdr::read_hdr(path),
    }
}

/// The size `(width, height)` of an image file (EXR or Radiance `.hdr`), from its header.
///
/// # Errors
/// As [`read_image`], for the header only.
pub fn image_size(path: impl AsRef<Path>) -> Result<(u32, u32)> {
    let path = path.as_ref();
    match detect_format(path)? {
        ImageFormat::Exr => exr::exr_info(path).map(|i| (i.width, i.height)),
        ImageFormat::Hdr => hdr::header_size(path),
    }
}

/// Writes `path` atomically: `write` fills a temporary file next to it, which is flushed,
/// synced and renamed over `path` only if `write` succeeds. On failure the temporary file is
/// removed and any earlier file at `path` is left as it was.
///
/// # Errors
/// [`Error::Io`] naming `path` when the folder cannot be written, or whatever `write` returns.
pub fn write_atomically(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> Result<()>,
) -> Result<()> {
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path
        .file_name()
        .ok_or_else(|| Error::invalid(path, "output path has no file name"))?;
    // Unique per process and per call, so concurrent writes to one path cannot share it.
    static COUNTER: AtomicU64 = AtomicU64::new(0);
    let unique = COUNTER.fetch_add(1, Ordering::Relaxed);
    let tmp = dir.join(format!(
        ".{}.{}.{unique}.tmp",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        let file = File::create_new(&tmp).map_err(|e| Error::io(path, e))?;
        let mut w = BufWriter::new(file);
        write(&mut w)?;
        w.flush().map_err(|e| Error::io(path, e))?;
        w.get_ref().sync_all().map_err(|e| Error::io(path, e))?;
        drop(w);
        std::fs::rename(&tmp, path).map_err(|e| Error::io(path, e))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

/// Runs `f`, turning a panic inside it into [`Error::InvalidFile`] for `path`.
fn guard<T>(path: &Path, what: &str, f: impl FnOnce() -> Result<T>) -> Result<T> {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(result) => result,
        Err(payload) => {
            let message = payload
                .downcast_ref::<&str>()
                .map(|s| (*s).to_owned())
                .or_else(|| payload.downcast_ref::<String>().cloned())
                .unwrap_or_else(|| "unknown panic".to_owned());
            Err(Error::invalid(
                path,
                format!("the {what} failed on malformed data ({message})"),
            ))
        }
    }
}

/// Opens `path` for reading and returns it with its first bytes (up to 16), rewound.
/// A device (`/dev/zero`), FIFO, socket or folder is refused before it is opened (opening a
/// FIFO blocks) and again on the open handle.
fn open_with_magic(path: &Path) -> Result<(BufReader<File>, Vec<u8>)> {
    let not_regular = || {
        Error::invalid(
            path,
            "not a regular file (a device, FIFO, socket or folder); give an OpenEXR or Radiance \
             .hdr image file",
        )
    };
    if !std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .is_file()
    {
        return Err(not_regular());
    }
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let meta = file.metadata().map_err(|e| Error::io(path, e))?;
    if !meta.is_file() {
        return Err(not_regular());
    }
    let len = meta.len();
    if len == 0 {
        return Err(Error::invalid(path, "empty file (0 bytes)"));
    }
    let mut reader = BufReader::new(file);
    let mut head = Vec::with_capacity(16);
    (&mut reader)
        .take(16)
        .read_to_end(&mut head)
        .map_err(|e| Error::io(path, e))?;
    reader
        .seek(SeekFrom::Start(0))
        .map_err(|e| Error::io(path, e))?;
    Ok((reader, head))
}

fn checked_size(path: &Path, width: usize, height: usize) -> Result<(u32, u32)> {
    if width == 0 || height == 0 {
        return Err(Error::invalid(
            path,
            format!("image has no texels ({width}x{height})"),
        ));
    }
    if width as u64 * height as u64 > MAX_TEXELS
        || width > u32::MAX as usize
        || height > u32::MAX as usize
    {
        return Err(Error::NotSupported {
            path: path.to_owned(),
            frame: None,
            reason: format!(
                "image of {width}x{height} texels is larger than the limit of {MAX_TEXELS} texels"
            ),
        });
    }
    Ok((width as u32, height as u32))
}

/// Reads until `buf` is full or the stream ends; returns how many bytes were read.
pub(crate) fn read_full(reader: &mut impl Read, buf: &mut [u8], name: &Path) -> Result<usize> {
    let mut filled = 0;
    while filled < buf.len() {
        match reader.read(&mut buf[filled..]) {
            Ok(0) => break,
            Ok(n) => filled += n,
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(e) => return Err(Error::io(name, e)),
        }
    }
    Ok(filled)
}

/// Checks the frame size of a stream (PFM, raw) and returns its texel count.
pub(crate) fn checked_texels(
    name: &Path,
    frame: Option<i64>,
    width: u32,
    height: u32,
) -> Result<usize> {
    let texels = width as u64 * height as u64;
    if width == 0 || height == 0 || texels > MAX_TEXELS {
        return Err(Error::InvalidFile {
            path: name.to_path_buf(),
            frame,
            reason: format!(
                "frame size {width}x{height} must be at least 1x1 and at most {MAX_TEXELS} texels"
            ),
        });
    }
    Ok(texels as usize)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn failed_write_keeps_the_old_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.txt");
        std::fs::write(&p, b"old").unwrap();
        let r = write_atomically(&p, |w| {
            w.write_all(b"partial").unwrap();
            Err(Error::invalid(&p, "injected"))
        });
        assert!(r.is_err());
        assert_eq!(std::fs::read(&p).unwrap(), b"old");
        assert_eq!(
            std::fs::read_dir(dir.path()).unwrap().count(),
            1,
            "temporary file left behind"
        );
        write_atomically(&p, |w| w.write_all(b"new").map_err(|e| Error::io(&p, e))).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), b"new");
    }
}
