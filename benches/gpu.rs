//! The GPU backend against the CPU path, side by side in one run: ms/frame of `mis`, `bir` and
//! the particle filter `pf`
//! on `builtin:sphere-plane` under a 1024×512 synthetic frame, on the CPU (every core) and on
//! whatever adapter wgpu finds (Mesa's lavapipe on a machine without a GPU), with the
//! adapter's name. The GPU's time is a whole frame as `dynibl render --device gpu` spends it:
//! the environment's upload, the kernel, the read-back and the pixel averaging; the kernel
//! column is the kernel alone, the least over the runs (timestamp queries where the adapter has
//! them, else the host's clock per submit, marked `*`).
//!
//! A last line compares the filter on the GPU one frame at a time with one frame in flight
//! (submitted before the previous one is read back), as `render` and `stream` run it.
//!
//! Run with `cargo bench --bench gpu` (`DYNIBL_BENCH_QUICK=1`: 128×128 and fewer runs). Without
//! an adapter it prints one line saying so and measures the CPU alone.

use dynibl::estimator::bir::CandidateSource;
use dynibl::estimator::{self, EstimatorConfig, FrameInput, KernelClock, Method, ShadingPoints};
use dynibl::gpu::GpuContext;
use dynibl::gpu::estimator::GpuPerFrame;
use dynibl::gpu::particle_filter::GpuParticleFilter;
use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use dynibl::scene::{LoadOptions, Scene};
use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};
use std::time::{Duration, Instant};

/// The GPU samples with the binary-search tables; the CPU uses the same, so that both draw the
/// same directions.
const BINARY: EnvDistributionOptions = EnvDistributionOptions {
    sampler: SamplerKind::BinarySearch,
    compensated: false,
    cosine: false,
};

fn best_of(runs: usize, mut f: impl FnMut()) -> Duration {
    (0..runs)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed()
        })
        .min()
        .unwrap_or(Duration::ZERO)
}

fn main() {
    let quick = std::env::var_os("DYNIBL_BENCH_QUICK").is_some();
    let size = if quick { 128 } else { 256 };
    let runs = if quick { 2 } else { 5 };
    let scene = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some((size, size)),
            ..Default::default()
        },
    )
    .expect("built-in scene");
    let points = ShadingPoints::build(&scene, 1);
    let sky = SyntheticSource::new(SyntheticConfig {
        frames: 16,
        ..Default::default()
    })
    .expect("default sky");
    let env = sky.frame_at(0);
    let distribution = EnvDistribution::with_options(&env, BINARY);
    let input = FrameInput {
        env: &env,
        distribution: &distribution,
        position: 0,
    };
    let ctx = match GpuContext::new() {
        Ok(ctx) => Some(ctx),
        Err(e) => {
            println!("no GPU adapter ({e}): the CPU alone");
            None
        }
    };
    println!(
        "builtin:sphere-plane {size}x{size}, {} surface points, env {}x{}; CPU: {} threads; GPU: {}",
        points.surface_count(),
        env.width(),
        env.height(),
        rayon::current_num_threads(),
        ctx.as_ref().map_or("none".into(), GpuContext::description)
    );
    println!(
        "  {:<14} {:>12} {:>12} {:>10} {:>10}",
        "method", "CPU ms/frame", "GPU ms/frame", "GPU ÷ CPU", "kernel ms"
    );
    let cases = [
        ("mis 8 spp", Method::Mis, 8, 64),
        ("bir 4 of 32", Method::Bir(CandidateSource::Both), 4, 32),
    ];
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let row = |label: &str, cpu: Duration, gpu: Option<(Duration, (u64, KernelClock))>| match gpu {
        Some((g, (kernel_ns, clock))) => println!(
            "  {label:<14} {:>12.1} {:>12.1} {:>10.2} {:>9.1}{}",
            ms(cpu),
            ms(g),
            ms(g) / ms(cpu),
            kernel_ns as f64 * 1e-6,
            if clock == KernelClock::Timestamps {
                " "
            } else {
                "*"
            }
        ),
        None => println!("  {label:<14} {:>12.1} {:>12} {:>10}", ms(cpu), "-", "-"),
    };
    for (label, method, spp, candidates) in cases {
        let config = EstimatorConfig {
            spp,
            candidates,
            ..EstimatorConfig::default()
        };
        let mut cpu = estimator::estimator(method, config);
        let cpu_time = best_of(runs, || {
            std::hint::black_box(cpu.render(&points, scene.bvh(), &input));
        });
        let gpu_time = ctx.as_ref().map(|ctx| {
            let mut gpu = GpuPerFrame::new(ctx, method, config, &scene, 1).expect("GPU kernel");
            // One frame first: pipeline compilation and the first upload are not per frame.
            gpu.render(ctx, &input).expect("GPU frame");
            let mut kernel = (u64::MAX, KernelClock::Timestamps);
            let time = best_of(runs, || {
                std::hint::black_box(gpu.render(ctx, &input).expect("GPU frame"));
                let (ns, clock) = gpu.kernel_time();
                kernel = (kernel.0.min(ns), clock);
            });
            (time, kernel)
        });
        row(label, cpu_time, gpu_time);
    }

    // The particle filter over a sequence: the synthetic sky's frames one after another (the sun
    // moves), its time the best frame after the first.
    let frames: Vec<_> = (0..=runs as i64).map(|t| sky.frame_at(t)).collect();
    let dists: Vec<_> = frames
        .iter()
        .map(|f| EnvDistribution::with_options(f, BINARY))
        .collect();
    let inputs: Vec<FrameInput<'_>> = frames
        .iter()
        .zip(&dists)
        .enumerate()
        .map(|(t, (env, distribution))| FrameInput {
            env,
            distribution,
            position: t as u32,
        })
        .collect();
    let config = EstimatorConfig {
        spp: 16,
        ..EstimatorConfig::default()
    };
    let mut cpu = estimator::estimator(Method::ParticleFilter, config);
    let mut cpu_time = Duration::MAX;
    for (t, input) in inputs.iter().enumerate() {
        let start = Instant::now();
        std::hint::black_box(cpu.render(&points, scene.bvh(), input));
        if t > 0 {
            cpu_time = cpu_time.min(start.elapsed());
        }
    }
    let gpu_time = ctx.as_ref().map(|ctx| {
        let mut gpu = GpuParticleFilter::new(ctx, config, &scene, 1).expect("GPU kernel");
        let mut best = (Duration::MAX, (u64::MAX, KernelClock::Timestamps));
        for (t, input) in inputs.iter().enumerate() {
            let start = Instant::now();
            std::hint::black_box(gpu.render(ctx, input).expect("GPU frame"));
            if t > 0 {
                let (ns, clock) = gpu.kernel_time();
                best = (best.0.min(start.elapsed()), (best.1.0.min(ns), clock));
            }
        }
        best
    });
    row("pf 16", cpu_time, gpu_time);

    // The same sequence with one frame in flight (as `render` and `stream` run the GPU: frame
    // t submitted, then frame t − 1 read back), against one frame at a time, each over the
    // frames after the first, the best of `runs` passes.
    if let Some(ctx) = &ctx {
        let pass = |pipelined: bool| {
            let mut gpu = GpuParticleFilter::new(ctx, config, &scene, 1).expect("GPU kernel");
            gpu.render(ctx, &inputs[0]).expect("GPU frame");
            let start = Instant::now();
            for (t, input) in inputs.iter().enumerate().skip(1) {
                if pipelined {
                    gpu.dispatch(ctx, input).expect("GPU frame");
                    if t > 1 {
                        std::hint::black_box(
                            gpu.collect_frame(ctx, inputs[t - 1].env)
                                .expect("GPU frame"),
                        );
                    }
                } else {
                    std::hint::black_box(gpu.render(ctx, input).expect("GPU frame"));
                }
            }
            if pipelined {
                let last = inputs.last().expect("frames").env;
                std::hint::black_box(gpu.collect_frame(ctx, last).expect("GPU frame"));
            }
            start.elapsed() / (inputs.len() - 1) as u32
        };
        let (one, pipelined) = (1..=runs).fold((Duration::MAX, Duration::MAX), |(a, b), _| {
            (a.min(pass(false)), b.min(pass(true)))
        });
        println!(
            "  pf 16 on the GPU, ms/frame: one frame at a time {:.1}, one frame in flight {:.1} \
             (ratio {:.2})",
            ms(one),
            ms(pipelined),
            ms(pipelined) / ms(one)
        );
    }
}
