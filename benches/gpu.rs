//! The GPU backend against the CPU path, side by side in one run: ms/frame of `mis` and `bir`
//! on `builtin:sphere-plane` under a 1024×512 synthetic frame, on the CPU (every core) and on
//! whatever adapter wgpu finds (Mesa's lavapipe on a machine without a GPU), with the
//! adapter's name. The GPU's time is a whole frame as `dynibl render --device gpu` spends it:
//! the environment's upload, the kernel, the read-back and the pixel averaging; the kernel
//! column is the kernel alone, the least over the runs (timestamp queries where the adapter has
//! them, else the host's clock per submit, marked `*`).
//!
//! Run with `cargo bench --bench gpu` (`DYNIBL_BENCH_QUICK=1`: 128×128 and fewer runs). Without
//! an adapter it prints one line saying so and measures the CPU alone.

use dynibl::estimator::bir::CandidateSource;
use dynibl::estimator::{self, EstimatorConfig, FrameInput, KernelClock, Method, ShadingPoints};
use dynibl::gpu::GpuContext;
use dynibl::gpu::estimator::GpuPerFrame;
use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use dynibl::scene::{LoadOptions, Scene};
use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};
use std::time::{Duration, Instant};

/// The GPU samples with the binary-search tables; the CPU uses the same, so that both draw the
/// same directions.
const BINARY: EnvDistributionOptions = EnvDistributionOptions {
    sampler: SamplerKind::BinarySearch,
    compensated: false,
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
        frames: 1,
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
        let ms = |d: Duration| d.as_secs_f64() * 1e3;
        match gpu_time {
            Some((g, (kernel_ns, clock))) => println!(
                "  {label:<14} {:>12.1} {:>12.1} {:>10.2} {:>9.1}{}",
                ms(cpu_time),
                ms(g),
                ms(g) / ms(cpu_time),
                kernel_ns as f64 * 1e-6,
                if clock == KernelClock::Timestamps {
                    " "
                } else {
                    "*"
                }
            ),
            None => println!(
                "  {label:<14} {:>12.1} {:>12} {:>10}",
                ms(cpu_time),
                "-",
                "-"
            ),
        }
    }
}
