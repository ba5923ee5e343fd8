//! Long fuzzing runs of dynibl's input parsers (see `fuzz/harness.rs`), on stable Rust:
//!
//! ```text
//! cargo run --release --example fuzz -- [TARGET|all] [--executions N] [--seed S]
//! ```
//!
//! TARGET is `exr`, `stream`, `gltf` or `frame-range` (default `all`, one after another);
//! N the executions per target (default 1 000 000). Each run starts from the committed corpus
//! in `fuzz/corpus/<target>/`. Crashing inputs (panics that escape a parser) are written to
//! `fuzz/crashes/<target>/`; the process exits with status 1 when there were any. Panics that
//! a parser catches itself and turns into an error (the EXR decoder's and the glTF importer's
//! guards) are counted apart, with where they happened: they are handled input, not crashes.

#[path = "../fuzz/harness.rs"]
mod harness;

use std::collections::BTreeMap;
use std::sync::Mutex;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use harness::{Report, Scratch, Target};

/// Every panic, caught or not (the hook sees both).
static PANICS: AtomicU64 = AtomicU64::new(0);
/// Where the panics of the current target happened, with their counts.
static PLACES: Mutex<BTreeMap<String, u64>> = Mutex::new(BTreeMap::new());

fn main() {
    let mut args = std::env::args().skip(1);
    let mut targets = Target::ALL.to_vec();
    let mut executions: u64 = 1_000_000;
    let mut seed: u64 = 1;
    while let Some(arg) = args.next() {
        let mut value = |name: &str| -> u64 {
            args.next()
                .and_then(|v| v.replace('_', "").parse().ok())
                .unwrap_or_else(|| usage(&format!("{name} needs a whole number")))
        };
        match arg.as_str() {
            "--executions" | "-n" => executions = value("--executions"),
            "--seed" => seed = value("--seed"),
            "all" => targets = Target::ALL.to_vec(),
            name => match Target::from_name(name) {
                Some(t) => targets = vec![t],
                None => usage(&format!("unknown target `{name}`")),
            },
        }
    }
    // Panic messages would flood the terminal; they are counted instead.
    std::panic::set_hook(Box::new(|info| {
        PANICS.fetch_add(1, Ordering::Relaxed);
        let at = info
            .location()
            .map_or_else(|| "?".to_owned(), |l| format!("{}:{}", l.file(), l.line()));
        if let Ok(mut places) = PLACES.lock() {
            *places.entry(at).or_default() += 1;
        }
    }));
    // Memory-backed where there is such a folder: the file targets write every input.
    let shm = std::path::Path::new("/dev/shm");
    let scratch = Scratch::new(&if shm.is_dir() {
        shm.to_path_buf()
    } else {
        std::env::temp_dir()
    });
    let mut crashed = false;
    for target in targets {
        let corpus: Vec<Vec<u8>> = harness::load_corpus(target)
            .into_iter()
            .map(|(_, b)| b)
            .collect();
        let start = Instant::now();
        let panics_before = PANICS.load(Ordering::Relaxed);
        let mutations = executions.saturating_sub(corpus.len() as u64);
        let progress = |r: &Report| {
            eprintln!(
                "  {}: {} executions, {} outcomes, {} crashes, {:.0} s",
                target.name(),
                r.executions,
                r.outcomes,
                r.crash_count,
                start.elapsed().as_secs_f64()
            );
        };
        let report = harness::fuzz(target, &corpus, mutations, seed, &scratch, progress);
        let caught = PANICS.load(Ordering::Relaxed) - panics_before - report.crash_count;
        println!(
            "{}: {} executions in {:.1} s ({:.0}/s) from {} corpus files, {} distinct outcomes, \
             {} crashes, {} panics caught by the parser itself",
            target.name(),
            report.executions,
            start.elapsed().as_secs_f64(),
            report.executions as f64 / start.elapsed().as_secs_f64().max(1e-9),
            corpus.len(),
            report.outcomes,
            report.crash_count,
            caught
        );
        if let Ok(mut places) = PLACES.lock() {
            for (at, n) in places.iter() {
                println!("  {n} panics at {at}");
            }
            places.clear();
        }
        if !report.crashes.is_empty() {
            crashed = true;
            let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("fuzz/crashes")
                .join(target.name());
            let _ = std::fs::create_dir_all(&dir);
            for (k, (input, message)) in report.crashes.iter().enumerate() {
                let path = dir.join(format!("crash-{seed}-{k}"));
                let _ = std::fs::write(&path, input);
                println!("  crash: {} ({message})", path.display());
            }
        }
    }
    if crashed {
        std::process::exit(1);
    }
}

fn usage(problem: &str) -> ! {
    eprintln!(
        "{problem}\nusage: fuzz [exr|stream|gltf|frame-range|all] [--executions N] [--seed S]"
    );
    std::process::exit(2);
}
