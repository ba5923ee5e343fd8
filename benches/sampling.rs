//! Benchmarks of environment-map importance sampling: building an [`EnvDistribution`] (binary
//! search, alias, compensated; from scratch, rebuilt in place, and from an owned frame) against
//! a plain streaming read of the same frame, and sampling throughput of the binary-search and
//! alias samplers, at 1024×512 and 2048×1024.
//!
//! Run with `cargo bench --bench sampling`; criterion prints the figures.

use criterion::{Criterion, SamplingMode, Throughput, criterion_group, criterion_main};
use dynibl::frame::{EnvFrame, luminance};
use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use dynibl::sampling::rng::SampleRng;
use glam::{Vec2, Vec3};
use std::hint::black_box;
use std::time::Duration;

const SIZES: [(u32, u32); 2] = [(1024, 512), (2048, 1024)];
/// Samples drawn per timed iteration of the throughput benchmarks.
const BATCH: usize = 1 << 16;

/// A synthetic-looking sky: a smooth gradient brighter towards +Y, per-texel noise, and a small
/// sun disc about 10⁴ times brighter than the sky.
fn synthetic_frame(width: u32, height: u32) -> EnvFrame {
    let sun = Vec3::new(0.3, 0.8, -0.5).normalize();
    let mut texels = Vec::with_capacity(width as usize * height as usize);
    for j in 0..height {
        let theta = std::f32::consts::PI * (j as f32 + 0.5) / height as f32;
        for i in 0..width {
            let phi = std::f32::consts::TAU * (i as f32 + 0.5) / width as f32;
            let d = Vec3::new(
                phi.sin() * theta.sin(),
                theta.cos(),
                -phi.cos() * theta.sin(),
            );
            let noise = SampleRng::new(42, 0, j * width + i, 0).next_f32();
            let sky =
                Vec3::new(0.35, 0.55, 0.95) * (0.3 + 0.7 * d.y.max(0.0)) * (0.9 + 0.2 * noise);
            let sun_light = if d.dot(sun) > 0.9995 {
                Vec3::new(2.0e4, 1.8e4, 1.5e4)
            } else {
                Vec3::ZERO
            };
            texels.push(sky + sun_light);
        }
    }
    EnvFrame::new(0, 0.0, width, height, texels)
}

/// Sum of luminance over every texel, in one sequential pass with independent accumulators:
/// the cost of reading the frame once.
fn streaming_read(frame: &EnvFrame) -> f32 {
    let texels = frame.texels();
    let mut acc = [0.0f32; 8];
    let chunks = texels.chunks_exact(8);
    let rest: f32 = chunks.remainder().iter().map(|&c| luminance(c)).sum();
    for chunk in chunks {
        for (a, &c) in acc.iter_mut().zip(chunk) {
            *a += luminance(c);
        }
    }
    acc.iter().sum::<f32>() + rest
}

fn options(sampler: SamplerKind, compensated: bool) -> EnvDistributionOptions {
    EnvDistributionOptions {
        sampler,
        compensated,
        cosine: false,
    }
}

/// Builds from scratch (`with_options`: copies the frame into fresh memory), in place
/// (`rebuild`: copies it into the distribution's own buffers, as a stream does frame after
/// frame) and without a copy (`replace_frame`: takes the frame, returns the previous one).
fn build(c: &mut Criterion) {
    for (w, h) in SIZES {
        let frame = synthetic_frame(w, h);
        let mut group = c.benchmark_group(format!("env_build/{w}x{h}"));
        group.sampling_mode(SamplingMode::Flat);
        group.bench_function("streaming_read", |b| {
            b.iter(|| streaming_read(black_box(&frame)))
        });
        for (name, opts) in [
            ("binary_search", options(SamplerKind::BinarySearch, false)),
            ("alias", options(SamplerKind::Alias, false)),
            ("compensated", options(SamplerKind::BinarySearch, true)),
        ] {
            group.bench_function(format!("{name}/new"), |b| {
                b.iter(|| EnvDistribution::with_options(black_box(&frame), opts))
            });
            let mut dist = EnvDistribution::with_options(&frame, opts);
            group.bench_function(format!("{name}/rebuild"), |b| {
                b.iter(|| dist.rebuild(black_box(&frame)))
            });
            let mut spare = Some(frame.clone());
            group.bench_function(format!("{name}/replace_frame"), |b| {
                b.iter(|| {
                    let f = spare
                        .take()
                        .expect("the spare frame is put back every iteration");
                    spare = Some(dist.replace_frame(black_box(f)));
                })
            });
        }
        group.finish();
    }
}

fn sample(c: &mut Criterion) {
    let us: Vec<Vec2> = (0..BATCH as u32)
        .map(|k| SampleRng::new(7, 0, k, 0).next_vec2())
        .collect();
    for (w, h) in SIZES {
        let frame = synthetic_frame(w, h);
        let mut group = c.benchmark_group(format!("env_sample/{w}x{h}"));
        group.throughput(Throughput::Elements(BATCH as u64));
        for (name, kind) in [
            ("binary_search", SamplerKind::BinarySearch),
            ("alias", SamplerKind::Alias),
        ] {
            let dist = EnvDistribution::with_options(&frame, options(kind, false));
            group.bench_function(name, |b| {
                b.iter(|| {
                    let mut acc = 0.0f32;
                    for &u in &us {
                        let s = dist.sample(black_box(u));
                        acc += s.pdf + s.direction.x;
                    }
                    acc
                })
            });
        }
        group.finish();
    }
}

fn config() -> Criterion {
    Criterion::default()
        .warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_millis(1500))
        .sample_size(20)
}

criterion_group! {
    name = benches;
    config = config();
    targets = build, sample
}
criterion_main!(benches);
