//! Decoding cost of environment frames per EXR compression: a 2048×1024 RGB half map (a frame
//! of the synthetic sky) written once per compression into a temporary folder, then read back
//! with [`read_exr`] (parallel block decompression on rayon's pool).
//!
//! Run with `cargo bench --bench exr_decode`; the setup prints each file's size and criterion
//! prints the decode times. About a minute in all.

use std::hint::black_box;
use std::path::PathBuf;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use dynibl::io::exr::{Compression, ExrWriteOptions, Precision, read_exr, write_exr};
use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};

const WIDTH: u32 = 2048;
const HEIGHT: u32 = 1024;

fn exr_decode(c: &mut Criterion) {
    let dir = tempfile::tempdir().expect("temporary folder");
    let sky = SyntheticSource::new(SyntheticConfig {
        width: WIDTH,
        height: HEIGHT,
        ..Default::default()
    })
    .expect("valid synthetic configuration");
    let frame = sky.frame_at(30);
    let raw_bytes = WIDTH as u64 * HEIGHT as u64 * 3 * 2;
    let files: Vec<(Compression, PathBuf)> = Compression::ALL
        .into_iter()
        .map(|compression| {
            let path = dir.path().join(format!("sky-{compression}.exr"));
            let options = ExrWriteOptions {
                compression,
                precision: Precision::Half,
                attributes: Vec::new(),
            };
            write_exr(&path, &frame, &options).expect("write benchmark file");
            let size = std::fs::metadata(&path).expect("benchmark file").len();
            eprintln!(
                "{compression:>6}: {:>9} bytes ({:.1} % of raw half RGB)",
                size,
                100.0 * size as f64 / raw_bytes as f64
            );
            (compression, path)
        })
        .collect();

    let mut group = c.benchmark_group(format!("exr_decode/{WIDTH}x{HEIGHT}_rgb_half"));
    group
        .sample_size(10)
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(3));
    group.throughput(Throughput::Elements(WIDTH as u64 * HEIGHT as u64));
    for (compression, path) in &files {
        group.bench_with_input(BenchmarkId::from_parameter(compression), path, |b, path| {
            b.iter(|| black_box(read_exr(path).expect("decode benchmark file")));
        });
    }
    group.finish();
}

criterion_group!(benches, exr_decode);
criterion_main!(benches);
