//! File-sequence patterns and frame ranges.
//!
//! A [`SequencePattern`] names the files of an image sequence with one frame-number placeholder
//! in the file name: `%04d` (zero padded to 4 digits), `%d` (no padding) or `####` (as many
//! digits as there are `#`, zero padded). It formats the path of a frame and discovers the frames
//! that exist on disk. A [`FrameRange`] is a list of frame numbers in oiiotool's syntax
//! (`7`, `1-100`, `1-100x2`, `1-10y3`, `3,4,10-20`).

use std::fmt;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use crate::error::{Error, Result};

/// The most frames a [`FrameRange`] may hold; longer ranges are almost certainly typos.
pub const MAX_RANGE_FRAMES: usize = 1 << 24;

/// The frame-number placeholder of a sequence pattern, split into the text around it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct SequencePattern {
    pattern: String,
    /// The folder of the files, if the pattern names one.
    dir: Option<PathBuf>,
    /// The file-name text before the frame number.
    prefix: String,
    /// The file-name text after the frame number.
    suffix: String,
    /// The number of digits the frame number is zero padded to (0: no padding).
    padding: usize,
}

/// One placeholder found while scanning a pattern: where it ends and its padding.
struct Placeholder {
    end: usize,
    padding: usize,
}

impl SequencePattern {
    /// Parses a pattern such as `shots/env.%04d.exr`, `env.%d.exr` or `env.####.exr`.
    /// `%%` stands for a literal `%`.
    ///
    /// # Errors
    /// [`Error::Pattern`] when the pattern has no placeholder, more than one, a placeholder
    /// outside the file name, space padding (`%4d`) or an unknown `%` directive.
    pub fn parse(pattern: &str) -> Result<Self> {
        let bad = |reason: &str| Error::Pattern {
            pattern: pattern.to_owned(),
            reason: reason.to_owned(),
        };
        let mut found: Option<Placeholder> = None;
        // The pattern without its placeholder (and with `%%` unescaped), and where the
        // placeholder stood in it.
        let mut literal = String::with_capacity(pattern.len());
        let mut split_at = 0;
        let bytes = pattern.as_bytes();
        let mut k = 0;
        while k < bytes.len() {
            let c = bytes[k];
            let placeholder = if c == b'%' {
                if bytes.get(k + 1) == Some(&b'%') {
                    literal.push('%');
                    k += 2;
                    continue;
                }
                let mut e = k + 1;
                while e < bytes.len() && bytes[e].is_ascii_digit() {
                    e += 1;
                }
                if bytes.get(e) != Some(&b'd') {
                    return Err(bad("`%` must start `%d`, `%0Nd` or `%%`"));
                }
                let digits = &pattern[k + 1..e];
                let padding = if digits.is_empty() {
                    0
                } else if digits.starts_with('0') {
                    digits
                        .parse::<usize>()
                        .map_err(|_| bad("padding is too large"))?
                } else {
                    return Err(bad("space padding (`%Nd`) is not supported; use `%0Nd`"));
                };
                Placeholder {
                    end: e + 1,
                    padding,
                }
            } else if c == b'#' {
                let mut e = k;
                while e < bytes.len() && bytes[e] == b'#' {
                    e += 1;
                }
                Placeholder {
                    end: e,
                    padding: e - k,
                }
            } else {
                // Copy one whole UTF-8 character.
                let ch = pattern[k..].chars().next().unwrap_or('\u{FFFD}');
                literal.push(ch);
                k += ch.len_utf8();
                continue;
            };
            if found.is_some() {
                return Err(bad("more than one frame-number placeholder"));
            }
            if placeholder.padding > 18 {
                return Err(bad("padding is too large (at most 18 digits)"));
            }
            split_at = literal.len();
            k = placeholder.end;
            found = Some(placeholder);
        }
        let Some(placeholder) = found else {
            return Err(bad("no frame-number placeholder (`%04d`, `%d` or `####`)"));
        };
        let (before, after) = literal.split_at(split_at);
        if after.chars().any(std::path::is_separator) {
            return Err(bad(
                "the frame number must be in the file name, not in a folder name",
            ));
        }
        let (dir, prefix) = match before.rfind(std::path::is_separator) {
            Some(cut) => {
                let dir = if cut == 0 {
                    &before[..1]
                } else {
                    &before[..cut]
                };
                (Some(PathBuf::from(dir)), before[cut + 1..].to_owned())
            }
            None => (None, before.to_owned()),
        };
        Ok(SequencePattern {
            pattern: pattern.to_owned(),
            dir,
            prefix,
            suffix: after.to_owned(),
            padding: placeholder.padding,
        })
    }

    /// Whether `spec` looks like a sequence pattern (contains `#`, `%d` or `%0Nd`), without
    /// validating it.
    pub fn looks_like_pattern(spec: &str) -> bool {
        if spec.contains('#') {
            return true;
        }
        let b = spec.as_bytes();
        (0..b.len()).any(|k| {
            if b[k] != b'%' {
                return false;
            }
            let mut e = k + 1;
            while e < b.len() && b[e].is_ascii_digit() {
                e += 1;
            }
            b.get(e) == Some(&b'd')
        })
    }

    /// The pattern as given.
    pub fn as_str(&self) -> &str {
        &self.pattern
    }

    /// The folder the frames live in (`.` when the pattern names none).
    pub fn dir(&self) -> &Path {
        self.dir.as_deref().unwrap_or(Path::new("."))
    }

    /// The file-name text before the frame number.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The file-name text after the frame number.
    pub fn suffix(&self) -> &str {
        &self.suffix
    }

    /// The number of digits frame numbers are zero padded to (0: no padding).
    pub fn padding(&self) -> usize {
        self.padding
    }

    /// The file name of frame `frame` (no folder).
    pub fn file_name(&self, frame: i64) -> String {
        format!(
            "{}{:0width$}{}",
            self.prefix,
            frame,
            self.suffix,
            width = self.padding
        )
    }

    /// The path of frame `frame`.
    pub fn path(&self, frame: i64) -> PathBuf {
        let name = self.file_name(frame);
        match &self.dir {
            Some(dir) => dir.join(name),
            None => PathBuf::from(name),
        }
    }

    /// The frame number of a file name that this pattern could have produced, if any. A padded
    /// pattern accepts exactly `padding` digits, or more without a leading zero (frame numbers
    /// that outgrew the padding); `%d` accepts numbers without leading zeros.
    pub fn frame_of(&self, file_name: &str) -> Option<i64> {
        let digits = file_name
            .strip_prefix(&self.prefix)?
            .strip_suffix(&self.suffix)?;
        if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
            return None;
        }
        let canonical = if self.padding == 0 {
            digits == "0" || !digits.starts_with('0')
        } else {
            digits.len() == self.padding
                || (digits.len() > self.padding && !digits.starts_with('0'))
        };
        if !canonical {
            return None;
        }
        digits.parse().ok()
    }

    /// The frame numbers of the files on disk that match the pattern, in increasing order.
    /// Sequences may start anywhere (1001 is common) and may have gaps (which
    /// [`crate::source::exr_sequence::ExrSequence`] refuses without an explicit range).
    ///
    /// # Errors
    /// [`Error::Io`] when the folder cannot be read, [`Error::Pattern`] when no file matches.
    pub fn discover(&self) -> Result<Vec<i64>> {
        let dir = self.dir();
        let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
        let mut frames = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|e| Error::io(dir, e))?;
            let name = entry.file_name();
            let Some(name) = name.to_str() else { continue };
            let Some(frame) = self.frame_of(name) else {
                continue;
            };
            // Follow symbolic links: a link to a frame is a frame.
            if std::fs::metadata(entry.path())
                .map(|m| m.is_file())
                .unwrap_or(false)
            {
                frames.push(frame);
            }
        }
        if frames.is_empty() {
            return Err(Error::Pattern {
                pattern: self.pattern.clone(),
                reason: format!("no file in folder {} matches", dir.display()),
            });
        }
        frames.sort_unstable();
        frames.dedup();
        Ok(frames)
    }
}

impl fmt::Display for SequencePattern {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(&self.pattern)
    }
}

/// One comma-separated part of a frame range: `start-end` every `step` frames, or (with
/// `complement`) the frames of `start-end` that `start-end x step` skips.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct RangePart {
    start: i64,
    end: i64,
    step: i64,
    complement: bool,
}

impl RangePart {
    /// Frames visited by the stepped walk from `start` towards `end`.
    fn stepped_len(&self) -> u64 {
        (self.end - self.start).unsigned_abs() / self.step.unsigned_abs() + 1
    }

    fn len(&self) -> u64 {
        if self.complement {
            (self.end - self.start).unsigned_abs() + 1 - self.stepped_len()
        } else {
            self.stepped_len()
        }
    }

    /// Whether `frame` (inside the span) is on the stepped walk.
    fn on_walk(&self, frame: i64) -> bool {
        (frame - self.start) % self.step == 0
    }

    fn iter(self) -> impl Iterator<Item = i64> {
        let direction = if self.end >= self.start { 1 } else { -1 };
        let stride = if self.complement {
            direction
        } else {
            self.step
        };
        let count = if self.complement {
            (self.end - self.start).unsigned_abs() + 1
        } else {
            self.stepped_len()
        };
        (0..count as i64)
            .map(move |k| self.start + k * stride)
            .filter(move |&f| !self.complement || !self.on_walk(f))
    }
}

/// A list of frame numbers in oiiotool syntax: comma-separated parts, each a frame `7`, a span
/// `1-100`, a stepped span `1-100x2` (every 2nd frame; a reversed span needs a negative step:
/// `10-1x-1`) or a complement `1-10y3` (the frames of `1-10` that `1-10x3` skips). Frame
/// numbers are non-negative integers; the frames are visited in the order written.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FrameRange {
    spec: String,
    parts: Vec<RangePart>,
    len: usize,
}

impl FrameRange {
    /// The frames `start, start + step, …` up to and including `end` (a negative `step` walks
    /// down).
    ///
    /// # Errors
    /// [`Error::FrameRange`] for a zero step, a step whose sign disagrees with the direction
    /// from `start` to `end`, or more than [`MAX_RANGE_FRAMES`] frames.
    pub fn new(start: i64, end: i64, step: i64) -> Result<Self> {
        let spec = if start == end {
            format!("{start}")
        } else if step == 1 {
            format!("{start}-{end}")
        } else {
            format!("{start}-{end}x{step}")
        };
        let part = checked_part(&spec, start, end, Some(step), false)?;
        Self::from_parts(&spec, vec![part])
    }

    /// The `count` frames `first, first + 1, …`.
    ///
    /// # Errors
    /// [`Error::FrameRange`] when `count` is zero or too large.
    pub fn first_n(first: i64, count: usize) -> Result<Self> {
        if count == 0 {
            return Err(Error::FrameRange {
                spec: format!("{first}+0"),
                reason: "no frames".into(),
            });
        }
        let end = i64::try_from(count - 1)
            .ok()
            .and_then(|c| first.checked_add(c))
            .ok_or_else(|| Error::FrameRange {
                spec: format!("{first}+{count}"),
                reason: "too many frames".into(),
            })?;
        Self::new(first, end, 1)
    }

    fn from_parts(spec: &str, parts: Vec<RangePart>) -> Result<Self> {
        let total: u64 = parts.iter().map(RangePart::len).sum();
        if total == 0 {
            return Err(Error::FrameRange {
                spec: spec.to_owned(),
                reason: "selects no frames".into(),
            });
        }
        if total > MAX_RANGE_FRAMES as u64 {
            return Err(Error::FrameRange {
                spec: spec.to_owned(),
                reason: format!("{total} frames is more than the limit of {MAX_RANGE_FRAMES}"),
            });
        }
        Ok(FrameRange {
            spec: spec.to_owned(),
            parts,
            len: total as usize,
        })
    }

    /// The number of frames (counting repeats).
    pub fn len(&self) -> usize {
        self.len
    }

    /// Always false: an empty range is rejected when it is made.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The first frame in iteration order.
    pub fn first(&self) -> i64 {
        self.iter().next().unwrap_or(0)
    }

    /// The frame numbers, in the order written.
    pub fn iter(&self) -> impl Iterator<Item = i64> + '_ {
        self.parts.iter().flat_map(|p| p.iter())
    }

    /// The first frame that the range lists a second time, if any (`3,3,3` → 3, `1-5,4` → 4).
    pub fn first_repeat(&self) -> Option<i64> {
        let mut seen = std::collections::HashSet::with_capacity(self.len);
        self.iter().find(|&f| !seen.insert(f))
    }

    /// The frame numbers collected into a vector.
    pub fn to_vec(&self) -> Vec<i64> {
        self.iter().collect()
    }

    /// The range as written.
    pub fn as_str(&self) -> &str {
        &self.spec
    }
}

impl fmt::Display for FrameRange {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.pad(&self.spec)
    }
}

fn range_error(spec: &str, reason: impl Into<String>) -> Error {
    Error::FrameRange {
        spec: spec.to_owned(),
        reason: reason.into(),
    }
}

fn parse_frame_number(spec: &str, text: &str) -> Result<i64> {
    let t = text.trim();
    if t.is_empty() {
        return Err(range_error(spec, "a frame number is missing"));
    }
    if !t.bytes().all(|b| b.is_ascii_digit()) {
        return Err(range_error(
            spec,
            format!("`{t}` is not a frame number (non-negative integer)"),
        ));
    }
    t.parse::<i64>()
        .map_err(|_| range_error(spec, format!("`{t}` is too large")))
}

fn checked_part(
    spec: &str,
    start: i64,
    end: i64,
    step: Option<i64>,
    complement: bool,
) -> Result<RangePart> {
    let step = match step {
        Some(0) => return Err(range_error(spec, "the step must not be zero")),
        Some(s) => s,
        None if end < start => {
            return Err(range_error(
                spec,
                format!("{start}-{end} runs backwards; give a negative step ({start}-{end}x-1)"),
            ));
        }
        None => 1,
    };
    if start != end && (end > start) != (step > 0) {
        return Err(range_error(
            spec,
            format!("step {step} does not lead from {start} to {end}"),
        ));
    }
    Ok(RangePart {
        start,
        end,
        step,
        complement,
    })
}

impl FromStr for FrameRange {
    type Err = Error;

    fn from_str(spec: &str) -> Result<Self> {
        if spec.trim().is_empty() {
            return Err(range_error(spec, "empty"));
        }
        let mut parts = Vec::new();
        for raw in spec.split(',') {
            let part = raw.trim();
            if part.is_empty() {
                return Err(range_error(spec, "empty part between commas"));
            }
            // `a`, `a-b`, `a-bxS`, `a-byS`; S may be negative (`x-1`).
            let (span, step, complement) = match part.find(['x', 'y']) {
                Some(k) => {
                    let step_text = part[k + 1..].trim();
                    let (negative, digits) = match step_text.strip_prefix('-') {
                        Some(d) => (true, d),
                        None => (false, step_text),
                    };
                    let magnitude = parse_frame_number(spec, digits)?;
                    let step = if negative { -magnitude } else { magnitude };
                    (&part[..k], Some(step), part.as_bytes()[k] == b'y')
                }
                None => (part, None, false),
            };
            let (start, end) = match span.split_once('-') {
                Some((a, b)) => (parse_frame_number(spec, a)?, parse_frame_number(spec, b)?),
                None => {
                    if step.is_some() {
                        return Err(range_error(
                            spec,
                            format!("`{part}`: a step needs a span `a-b`"),
                        ));
                    }
                    let f = parse_frame_number(spec, span)?;
                    (f, f)
                }
            };
            parts.push(checked_part(spec, start, end, step, complement)?);
        }
        Self::from_parts(spec, parts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pattern_splits_folder_prefix_suffix() {
        let p = SequencePattern::parse("a/b/env.%04d.exr").unwrap();
        assert_eq!(p.dir(), Path::new("a/b"));
        assert_eq!(p.path(7), Path::new("a/b/env.0007.exr"));
        assert_eq!(p.frame_of("env.1001.exr"), Some(1001));
        assert_eq!(p.frame_of("env.12345.exr"), Some(12345));
        assert_eq!(p.frame_of("env.01001.exr"), None);
        assert_eq!(p.frame_of("env.101.exr"), None);
        let q = SequencePattern::parse("100%%_##.exr").unwrap();
        assert_eq!(q.path(3), Path::new("100%_03.exr"));
    }

    #[test]
    fn repeats_are_found() {
        let r: FrameRange = "3,3,3".parse().unwrap();
        assert_eq!(r.first_repeat(), Some(3));
        let r: FrameRange = "1-5,7,4".parse().unwrap();
        assert_eq!(r.first_repeat(), Some(4));
        let r: FrameRange = "1-10x2,2-10x2".parse().unwrap();
        assert_eq!(r.first_repeat(), None);
    }

    #[test]
    fn complement_and_reverse_ranges() {
        let r: FrameRange = "1-10y3".parse().unwrap();
        assert_eq!(r.to_vec(), vec![2, 3, 5, 6, 8, 9]);
        assert_eq!(r.len(), 6);
        let r: FrameRange = "5-1x-2".parse().unwrap();
        assert_eq!(r.to_vec(), vec![5, 3, 1]);
    }
}
