//! A command's outputs, made ready before anything is rendered: their folders are created, and
//! the run is refused when an output would overwrite one of its inputs or another output, or
//! when another run is writing the same files.
//!
//! * **Folders**: every output's folder is created (with its parents), and a lock file in it
//!   proves that it can be written — before the first frame, not after it has rendered.
//! * **Inputs**: every file the outputs would write (the frames of the run) is compared with
//!   the input files by identity (device and inode, so `in.%04d.exr` and `./in.####.exr`, a
//!   symbolic or a hard link are all the same file). Where the frame numbers are not known in
//!   advance (a video or standard input), any file name the pattern could produce counts.
//! * **Each other**: two outputs that would write the same file for some frame are refused.
//! * **Other runs**: each output takes an advisory lock ([`std::fs::File::try_lock`]) on a lock
//!   file next to it, `.PREFIX#SUFFIX.dynibl-lock` for a sequence (whatever its padding) and
//!   `.NAME.dynibl-lock` for a file; a second run writing the same output finds it held and
//!   stops with the first run's process id. The lock is released when the run ends (also when
//!   it is killed), and its file removed on a normal end.

use std::collections::HashSet;
use std::fs::{self, File, OpenOptions, TryLockError};
use std::io::Write;
use std::path::{Path, PathBuf};

use dynibl::Error;
use dynibl::source::pattern::SequencePattern;

/// What an output writes: a file per frame, or one file.
#[derive(Clone, Debug)]
pub enum Target {
    /// A numbered sequence, one file per frame.
    Sequence(SequencePattern),
    /// One file (a video).
    File(PathBuf),
}

/// An output of the run, with the flag that asked for it (for messages).
#[derive(Clone, Debug)]
pub struct Output {
    /// The flag, e.g. `-o` or `--png`.
    pub flag: &'static str,
    /// What it writes.
    pub target: Target,
}

impl Output {
    /// A sequence output of `flag`.
    pub fn sequence(flag: &'static str, pattern: &SequencePattern) -> Self {
        Output {
            flag,
            target: Target::Sequence(pattern.clone()),
        }
    }

    /// A single-file output of `flag`.
    pub fn file(flag: &'static str, path: &Path) -> Self {
        Output {
            flag,
            target: Target::File(path.to_path_buf()),
        }
    }

    /// The output as given, for messages.
    fn shown(&self) -> String {
        match &self.target {
            Target::Sequence(p) => format!("{} `{p}`", self.flag),
            Target::File(f) => format!("{} `{}`", self.flag, f.display()),
        }
    }

    /// The folder the output writes in, as given.
    fn dir(&self) -> PathBuf {
        match &self.target {
            Target::Sequence(p) => p.dir().to_path_buf(),
            Target::File(f) => match f.parent() {
                Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
                _ => PathBuf::from("."),
            },
        }
    }
}

/// An output with its folder made and resolved.
struct Resolved<'a> {
    output: &'a Output,
    /// The canonical folder.
    dir: PathBuf,
}

impl Resolved<'_> {
    /// The name of the file written for frame `n`.
    fn name(&self, n: i64) -> String {
        match &self.output.target {
            Target::Sequence(p) => p.file_name(n),
            Target::File(f) => f
                .file_name()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default(),
        }
    }

    /// Whether the output could write a file named `name` (when the frames are not known);
    /// for a sequence, the frame number it would have.
    fn could_write(&self, name: &str, frames: Option<&HashSet<i64>>) -> Option<Option<i64>> {
        match &self.output.target {
            Target::Sequence(p) => {
                let n = p.frame_of(name)?;
                frames.is_none_or(|f| f.contains(&n)).then_some(Some(n))
            }
            Target::File(_) => (self.name(0) == name).then_some(None),
        }
    }
}

/// The locks of a run's outputs, held until it is dropped.
#[derive(Debug)]
pub struct OutputLocks(#[allow(dead_code)] Vec<Lock>);

/// Prepares `outputs` for a run that reads `inputs` and writes frames `frames` (`None`: not
/// known in advance): creates their folders, refuses outputs that would overwrite an input or
/// each other, and locks them against other runs.
///
/// # Errors
/// [`Error::Output`] naming the folder, file or pattern at fault and saying what to do.
pub fn prepare(
    outputs: &[Output],
    inputs: &[PathBuf],
    frames: Option<&[i64]>,
) -> Result<OutputLocks, Error> {
    let mut resolved = Vec::with_capacity(outputs.len());
    for output in outputs {
        let dir = output.dir();
        fs::create_dir_all(&dir).map_err(|e| {
            Error::output(
                &dir,
                format!(
                    "cannot create the folder of {} ({e}); give an output in a folder that can \
                     be created and written",
                    output.shown()
                ),
            )
        })?;
        let canonical = fs::canonicalize(&dir).map_err(|e| {
            Error::output(
                &dir,
                format!("cannot resolve the folder of {} ({e})", output.shown()),
            )
        })?;
        resolved.push(Resolved {
            output,
            dir: canonical,
        });
    }
    check_inputs(&resolved, inputs, frames)?;
    check_each_other(&resolved, frames)?;

    let mut locks: Vec<Lock> = Vec::new();
    for r in &resolved {
        let path = r.dir.join(lock_name(&r.output.target));
        if locks.iter().any(|l| l.path == path) {
            continue;
        }
        locks.push(Lock::acquire(path, r.output)?);
    }
    Ok(OutputLocks(locks))
}

/// The identity of an existing file: device and inode on Unix, the canonical path elsewhere.
#[derive(Clone, Debug, PartialEq, Eq, Hash)]
enum FileId {
    #[cfg(unix)]
    Inode(u64, u64),
    #[cfg_attr(unix, allow(dead_code))]
    Path(PathBuf),
}

fn file_id(path: &Path) -> Option<FileId> {
    let meta = fs::metadata(path).ok()?;
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        let _ = path;
        Some(FileId::Inode(meta.dev(), meta.ino()))
    }
    #[cfg(not(unix))]
    {
        let _ = meta;
        fs::canonicalize(path).ok().map(FileId::Path)
    }
}

fn check_inputs(
    outputs: &[Resolved<'_>],
    inputs: &[PathBuf],
    frames: Option<&[i64]>,
) -> Result<(), Error> {
    let ids: Vec<(FileId, &PathBuf)> = inputs
        .iter()
        .filter_map(|p| file_id(p).map(|id| (id, p)))
        .collect();
    if ids.is_empty() {
        return Ok(());
    }
    let clash = |r: &Resolved<'_>, input: &Path, frame: Option<i64>| {
        let frame = frame.map(|n| format!(" (frame {n})")).unwrap_or_default();
        Error::output(
            input,
            format!(
                "{} would overwrite this input file{frame}; write the output to another file \
                 name or folder",
                r.output.shown()
            ),
        )
    };
    match frames {
        // The files that will be written: any of them that exists and is an input.
        Some(frames) => {
            let ids: std::collections::HashMap<&FileId, &PathBuf> =
                ids.iter().map(|(id, p)| (id, *p)).collect();
            for r in outputs {
                let check = |name: String, frame: Option<i64>| match file_id(&r.dir.join(name)) {
                    Some(id) => match ids.get(&id) {
                        Some(input) => Err(clash(r, input, frame)),
                        None => Ok(()),
                    },
                    None => Ok(()),
                };
                match &r.output.target {
                    Target::Sequence(_) => {
                        for &n in frames {
                            check(r.name(n), Some(n))?;
                        }
                    }
                    Target::File(_) => check(r.name(0), None)?,
                }
            }
        }
        // Frame numbers unknown: any input the output could be named like.
        None => {
            for (_, input) in &ids {
                let Ok(canonical) = fs::canonicalize(input) else {
                    continue;
                };
                let (Some(dir), Some(name)) = (canonical.parent(), canonical.file_name()) else {
                    continue;
                };
                let name = name.to_string_lossy();
                for r in outputs.iter().filter(|r| r.dir == dir) {
                    if let Some(frame) = r.could_write(&name, None) {
                        return Err(clash(r, input, frame));
                    }
                }
            }
        }
    }
    Ok(())
}

fn check_each_other(outputs: &[Resolved<'_>], frames: Option<&[i64]>) -> Result<(), Error> {
    let frame_set: Option<HashSet<i64>> = frames.map(|f| f.iter().copied().collect());
    for (i, a) in outputs.iter().enumerate() {
        for b in outputs[i + 1..].iter().filter(|b| b.dir == a.dir) {
            let same = match (&a.output.target, &b.output.target) {
                (Target::File(_), Target::File(_)) => (a.name(0) == b.name(0)).then_some(None),
                (Target::Sequence(_), Target::File(_)) => {
                    a.could_write(&b.name(0), frame_set.as_ref())
                }
                (Target::File(_), Target::Sequence(_)) => {
                    b.could_write(&a.name(0), frame_set.as_ref())
                }
                (Target::Sequence(p), Target::Sequence(q)) => match frames {
                    Some(frames) => frames
                        .iter()
                        .find(|&&n| p.file_name(n) == q.file_name(n))
                        .map(|&n| Some(n)),
                    // Some frame number gives both the same name.
                    None => (p.prefix() == q.prefix() && p.suffix() == q.suffix()).then_some(None),
                },
            };
            if let Some(frame) = same {
                // The file both would write (for unknown frames, one named like those).
                let name = match (frame, &b.output.target) {
                    (Some(n), _) => a.name(n),
                    (None, Target::File(_)) => b.name(0),
                    (None, Target::Sequence(_)) => a.name(0),
                };
                let path = a.dir.join(name);
                let frame = frame.map(|n| format!(" (frame {n})")).unwrap_or_default();
                return Err(Error::output(
                    path,
                    format!(
                        "{} and {} would both write this file{frame}; give them different names",
                        a.output.shown(),
                        b.output.shown()
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// The lock file's name for an output: one per sequence whatever its padding (`%d`, `%04d` and
/// `####` name overlapping files).
fn lock_name(target: &Target) -> String {
    match target {
        Target::Sequence(p) => format!(".{}#{}.dynibl-lock", p.prefix(), p.suffix()),
        Target::File(f) => format!(
            ".{}.dynibl-lock",
            f.file_name()
                .map(|s| s.to_string_lossy())
                .unwrap_or_default()
        ),
    }
}

/// A held advisory lock on a lock file.
#[derive(Debug)]
struct Lock {
    path: PathBuf,
    file: File,
}

impl Lock {
    /// Locks `path` for `output`, creating it.
    fn acquire(path: PathBuf, output: &Output) -> Result<Lock, Error> {
        // A run that ends removes its lock file; one opened just before that is no longer the
        // file at `path` once locked, so try again with the new one.
        for _ in 0..8 {
            let file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .map_err(|e| {
                    Error::output(
                        &path,
                        format!(
                            "cannot write in the folder of {} ({e}); give an output in a folder \
                             that can be written",
                            output.shown()
                        ),
                    )
                })?;
            match file.try_lock() {
                Ok(()) => {}
                Err(TryLockError::WouldBlock) => {
                    let holder = fs::read_to_string(&path).unwrap_or_default();
                    let holder = match holder.trim() {
                        "" => "another process".to_owned(),
                        h => h.to_owned(),
                    };
                    return Err(Error::output(
                        &path,
                        format!(
                            "{} is being written by another dynibl run ({holder} holds this \
                             lock); wait for it to end, or write somewhere else",
                            output.shown()
                        ),
                    ));
                }
                Err(TryLockError::Error(e)) => {
                    return Err(Error::output(
                        &path,
                        format!("cannot lock {} ({e})", output.shown()),
                    ));
                }
            }
            if !still_at(&file, &path) {
                continue;
            }
            let mut lock = Lock { path, file };
            lock.write_holder();
            return Ok(lock);
        }
        Err(Error::output(
            &path,
            format!(
                "cannot lock {}: the lock file keeps being replaced by other runs",
                output.shown()
            ),
        ))
    }

    /// Writes who holds the lock into it, for the message of a run that finds it held.
    fn write_holder(&mut self) {
        let command: Vec<String> = std::env::args().collect();
        let text = format!("pid {} ({})\n", std::process::id(), command.join(" "));
        let written = self
            .file
            .set_len(0)
            .and_then(|()| self.file.write_all(text.as_bytes()));
        if let Err(e) = written {
            tracing::debug!("cannot write {}: {e}", self.path.display());
        }
    }
}

/// Whether the open `file` is still the file at `path` (not removed or replaced since).
fn still_at(file: &File, path: &Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        match file.metadata() {
            Ok(meta) => Some(FileId::Inode(meta.dev(), meta.ino())) == file_id(path),
            Err(_) => false,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = (file, path);
        true
    }
}

impl Drop for Lock {
    fn drop(&mut self) {
        // Only our own file: another run may have replaced a removed one.
        if still_at(&self.file, &self.path) {
            let _ = fs::remove_file(&self.path);
        }
        // Closing the file releases the lock.
    }
}
