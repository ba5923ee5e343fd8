//! A small mutation fuzzer on stable Rust, shared by `examples/fuzz.rs` (long local runs) and
//! `tests/hardening_input.rs` (a short bounded run over the committed corpus in CI).
//!
//! Each [`Target`] feeds bytes to one parser of user input: the EXR reader (through a file,
//! as dynibl reads it), the PFM and raw `gbrpf32le` stream parsers, the glTF/GLB importer
//! (through a file) and the frame-range parser. An error is a fine outcome; a panic that
//! escapes the parser is a crash. The mutator flips, sets, inserts, deletes, duplicates and
//! splices bytes (and, for text targets, characters of the grammar). Without coverage
//! instrumentation, the *outcome* stands in for it: an input whose result (`ok`, or the error
//! message with its numbers blanked) has not been seen before joins the working corpus, so
//! the search wanders into deeper errors than the seeds reach.

#![allow(dead_code)]

use std::collections::HashSet;
use std::io::Cursor;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use dynibl::source::EnvSource;
use dynibl::source::stream::{PfmStream, RawStream};

/// A parser under test.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Target {
    /// `io::read_image` (EXR, and .hdr by magic) on a file holding the bytes.
    Exr,
    /// `PfmStream` then `RawStream` (4×2 frames) over the bytes, every frame read.
    Stream,
    /// `Scene::load` on a `.gltf`/`.glb` file holding the bytes.
    Gltf,
    /// `FrameRange::from_str` (and `to_vec` when it parses) on the bytes as UTF-8.
    FrameRange,
}

impl Target {
    /// Every target, in the order the runs go.
    pub const ALL: [Target; 4] = [
        Target::Exr,
        Target::Stream,
        Target::Gltf,
        Target::FrameRange,
    ];

    /// The name on the command line and the corpus folder's name.
    pub fn name(self) -> &'static str {
        match self {
            Target::Exr => "exr",
            Target::Stream => "stream",
            Target::Gltf => "gltf",
            Target::FrameRange => "frame-range",
        }
    }

    /// The target called `name`.
    pub fn from_name(name: &str) -> Option<Target> {
        Target::ALL.into_iter().find(|t| t.name() == name)
    }

    /// Whether the inputs are text (the mutator then favours the grammar's characters).
    fn is_text(self) -> bool {
        matches!(self, Target::FrameRange)
    }

    /// The largest input the mutator makes.
    fn max_len(self) -> usize {
        match self {
            Target::FrameRange => 64,
            _ => 4096,
        }
    }
}

/// The committed seed corpus of `target`: `fuzz/corpus/<name>/`.
pub fn corpus_dir(target: Target) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("fuzz/corpus")
        .join(target.name())
}

/// The corpus files of `target`, sorted by name.
pub fn load_corpus(target: Target) -> Vec<(PathBuf, Vec<u8>)> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(corpus_dir(target))
        .map(|d| d.filter_map(|e| e.ok().map(|e| e.path())).collect())
        .unwrap_or_default();
    files.sort();
    files
        .into_iter()
        .filter_map(|p| std::fs::read(&p).ok().map(|b| (p, b)))
        .collect()
}

/// Where file targets write their input: one scratch folder per runner.
pub struct Scratch {
    dir: PathBuf,
}

impl Scratch {
    /// A scratch folder under `parent`.
    pub fn new(parent: &Path) -> Scratch {
        let dir = parent.join(format!("dynibl-fuzz-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("the scratch folder can be made");
        Scratch { dir }
    }

    fn file(&self, name: &str, bytes: &[u8]) -> PathBuf {
        let path = self.dir.join(name);
        std::fs::write(&path, bytes).expect("the scratch file can be written");
        path
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// Runs `target` on `input`: `Ok` with a short outcome signature, or `Err` with the panic
/// message when a panic escaped the parser (a crash).
pub fn run_one(target: Target, input: &[u8], scratch: &Scratch) -> Result<String, String> {
    let outcome = catch_unwind(AssertUnwindSafe(|| -> String {
        match target {
            Target::Exr => {
                let path = scratch.file("input.exr", input);
                signature(dynibl::io::read_image(&path).map(|_| ()))
            }
            Target::Stream => {
                let pfm = PfmStream::new(Cursor::new(input), "<fuzz>", 30.0)
                    .and_then(|mut s| drain(&mut s));
                let raw = RawStream::new(Cursor::new(input), "<fuzz>", (4, 2), 30.0)
                    .and_then(|mut s| drain(&mut s));
                format!("{} | {}", signature(pfm), signature(raw))
            }
            Target::Gltf => {
                let name = if input.starts_with(b"glTF") {
                    "input.glb"
                } else {
                    "input.gltf"
                };
                let path = scratch.file(name, input);
                let options = dynibl::scene::LoadOptions {
                    size: Some((4, 4)),
                    ..Default::default()
                };
                signature(
                    dynibl::scene::Scene::load(path.to_str().unwrap_or(""), &options).map(|_| ()),
                )
            }
            Target::FrameRange => {
                let text = String::from_utf8_lossy(input);
                let parsed = text.parse::<dynibl::source::pattern::FrameRange>();
                if let Ok(r) = &parsed {
                    // Bounded: the parser caps the frame count.
                    let _ = r.iter().take(1 << 16).count();
                }
                signature(parsed.map(|_| ()))
            }
        }
    }));
    outcome.map_err(|payload| {
        payload
            .downcast_ref::<&str>()
            .map(|s| (*s).to_owned())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic with no message".to_owned())
    })
}

/// Reads every frame of a stream (at most 64).
fn drain(source: &mut impl EnvSource) -> dynibl::Result<()> {
    for _ in 0..64 {
        if source.next_frame()?.is_none() {
            break;
        }
    }
    Ok(())
}

/// The outcome's signature: `ok`, or the error message with digits blanked, at most 96 bytes.
fn signature(result: dynibl::Result<()>) -> String {
    match result {
        Ok(()) => "ok".to_owned(),
        Err(e) => e
            .to_string()
            .chars()
            .filter(|c| !c.is_ascii_digit())
            .take(96)
            .collect(),
    }
}

/// A xorshift64* generator: the mutator needs speed and reproducibility, not quality.
pub struct Rng(u64);

impl Rng {
    /// A generator from `seed` (any value).
    pub fn new(seed: u64) -> Rng {
        Rng(seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1)
    }

    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// A uniform integer in `0..n` (`n > 0`).
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

/// Characters of the frame-range grammar and a few that are not.
const GRAMMAR: &[u8] = b"0123456789-x,:@#% .y+";

/// Integers that tend to hit limits.
const INTERESTING: [u32; 10] = [
    0,
    1,
    2,
    0x7F,
    0xFF,
    0xFFFF,
    0x7FFF_FFFF,
    0x8000_0000,
    0xFFFF_FFFF,
    0x1000_0000,
];

/// Mutates `input` in place with one to four random edits, splicing from `other`.
pub fn mutate(rng: &mut Rng, input: &mut Vec<u8>, other: &[u8], target: Target) {
    let edits = 1 + rng.below(4);
    for _ in 0..edits {
        let len = input.len();
        match rng.below(9) {
            0 if len > 0 => {
                let k = rng.below(len);
                input[k] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let k = rng.below(len);
                input[k] = if target.is_text() {
                    GRAMMAR[rng.below(GRAMMAR.len())]
                } else {
                    rng.next() as u8
                };
            }
            2 => {
                let k = rng.below(len + 1);
                let b = if target.is_text() {
                    GRAMMAR[rng.below(GRAMMAR.len())]
                } else {
                    rng.next() as u8
                };
                input.insert(k, b);
            }
            3 if len > 0 => {
                let k = rng.below(len);
                let n = 1 + rng.below((len - k).min(16));
                input.drain(k..k + n);
            }
            4 if len >= 4 => {
                // A 32-bit little-endian integer at a limit (sizes, counts, offsets).
                let k = rng.below(len - 3);
                let v = INTERESTING[rng.below(INTERESTING.len())];
                input[k..k + 4].copy_from_slice(&v.to_le_bytes());
            }
            5 if len > 0 => {
                let k = rng.below(len);
                let n = 1 + rng.below((len - k).min(32));
                let copy: Vec<u8> = input[k..k + n].to_vec();
                let at = rng.below(len + 1);
                input.splice(at..at, copy);
            }
            6 if !other.is_empty() => {
                let k = rng.below(other.len());
                let n = 1 + rng.below((other.len() - k).min(64));
                let at = rng.below(len + 1);
                let end = (at + n).min(len);
                input.splice(at..end, other[k..k + n].iter().copied());
            }
            7 if len > 0 => input.truncate(rng.below(len)),
            _ if len > 0 => {
                // Small arithmetic on one byte.
                let k = rng.below(len);
                input[k] = input[k].wrapping_add((rng.below(32) as u8).wrapping_sub(16));
            }
            _ => input.push(rng.next() as u8),
        }
    }
    input.truncate(target.max_len());
}

/// What a run found.
#[derive(Debug, Default)]
pub struct Report {
    /// Inputs run (corpus files and mutants).
    pub executions: u64,
    /// Distinct outcome signatures seen.
    pub outcomes: usize,
    /// Inputs whose panic escaped the parser, with the panic message (the first 16 kept).
    pub crashes: Vec<(Vec<u8>, String)>,
    /// How many crashes there were in all.
    pub crash_count: u64,
}

/// Runs every corpus input, then `mutations` mutants of them (seeded by `seed`), on `target`;
/// `on_progress` is called every 65 536 executions.
pub fn fuzz(
    target: Target,
    corpus: &[Vec<u8>],
    mutations: u64,
    seed: u64,
    scratch: &Scratch,
    mut on_progress: impl FnMut(&Report),
) -> Report {
    const MAX_POOL: usize = 512;
    let mut report = Report::default();
    let mut seen: HashSet<String> = HashSet::new();
    let mut pool: Vec<Vec<u8>> = corpus.to_vec();
    if pool.is_empty() {
        pool.push(Vec::new());
    }
    for input in corpus {
        let result = run_one(target, input, scratch);
        record(&mut report, &mut seen, input, result);
    }
    let mut rng = Rng::new(seed);
    for k in 0..mutations {
        let mut input = pool[rng.below(pool.len())].clone();
        let other = pool[rng.below(pool.len())].clone();
        mutate(&mut rng, &mut input, &other, target);
        let result = run_one(target, &input, scratch);
        if record(&mut report, &mut seen, &input, result) && pool.len() < MAX_POOL {
            pool.push(input);
        }
        if (k + 1) % 65_536 == 0 {
            report.outcomes = seen.len();
            on_progress(&report);
        }
    }
    report.outcomes = seen.len();
    report
}

/// Counts one execution; `true` when its outcome is new.
fn record(
    report: &mut Report,
    seen: &mut HashSet<String>,
    input: &[u8],
    result: Result<String, String>,
) -> bool {
    report.executions += 1;
    match result {
        Ok(sig) => seen.insert(sig),
        Err(message) => {
            report.crash_count += 1;
            if report.crashes.len() < 16 {
                report.crashes.push((input.to_vec(), message));
            }
            false
        }
    }
}
