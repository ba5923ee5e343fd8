//! Writing rendered frames: tonemapped PNG ([`png`], with the display transforms of
//! [`tonemap`]), PFM streams for pipes ([`stream`]) and encoded video through FFmpeg
//! ([`video`]: H.264 SDR, HEVC Main10 HDR10, FFV1); EXR frames are written by
//! [`crate::source::exr_io`]. Every file is written atomically — into a temporary file in the
//! destination folder, then renamed over the destination — so an interrupted or failed write
//! never leaves a truncated file behind and never damages a file written earlier.

pub mod png;
pub mod stream;
pub mod tonemap;
pub mod video;

use crate::{Error, Result};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};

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
