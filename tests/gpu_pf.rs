//! The particle filter on the GPU (`gpu::particle_filter`, `shaders/pf.wgsl`) against the CPU
//! filter, its reference, on whatever adapter wgpu finds (lavapipe in CI).
//!
//! * With the same random numbers, the GPU and CPU filters make the same frames point by point
//!   until rounding flips one of a point's decisions (an acceptance, an ancestor); the test
//!   bounds how many points differ.
//! * With independent random numbers, over 30 frames of a real HDRI spinning with its sun
//!   switched on halfway, the GPU filter's region means are the CPU filter's within their
//!   standard errors, frame by frame, and both agree with a high-budget MIS reference.
//! * In a white furnace (constant environment, nothing in the way) the GPU filter's mean over
//!   seeds is the albedo, in the first frame and in frames that carry state.
//!
//! Without an adapter each test prints one skip line and passes, except under `CI=true`.

use dynibl::brdf::ShadingBasis;
use dynibl::estimator::{
    self, EstimatorConfig, FrameInput, Method, ShadingPoint, ShadingPoints, SurfacePoint,
};
use dynibl::frame::{EnvFrame, luminance};
use dynibl::gpu::particle_filter::GpuParticleFilter;
use dynibl::gpu::scene::{GpuPoints, GpuScene};
use dynibl::gpu::{GpuContext, GpuEstimator};
use dynibl::sampling::env::EnvDistribution;
use dynibl::scene::mesh::TriangleMesh;
use dynibl::scene::{LoadOptions, Scene, SceneMaterial};
use glam::Vec3;

mod common;

use common::gpu_context as context;
use common::pixel_bits;

fn config(spp: u32, seed: u32) -> EstimatorConfig {
    EstimatorConfig {
        spp,
        seed,
        ..Default::default()
    }
}

fn scene(width: u32) -> (Scene, ShadingPoints) {
    scene_named("builtin:sphere-plane", width)
}

/// Scene `name` at `width`², one shading point per pixel.
fn scene_named(name: &str, width: u32) -> (Scene, ShadingPoints) {
    let scene = Scene::load(
        name,
        &LoadOptions {
            size: Some((width, width)),
            ..Default::default()
        },
    )
    .expect("scene loads");
    let points = ShadingPoints::build(&scene, 1);
    (scene, points)
}

/// `frames` frames of `fixtures/hdri/sunset.exr` spinning at `deg_per_s` (30 frames/s); with
/// `switch_at`, the texels above 1% of the peak (the sun) are black before that frame.
fn sunset(deg_per_s: f64, frames: usize, switch_at: Option<usize>) -> Vec<EnvFrame> {
    let mut out = common::spinning_hdri("sunset.exr", deg_per_s, frames);
    if let Some(at) = switch_at {
        let peak = out[0]
            .texels()
            .iter()
            .map(|&c| luminance(c))
            .fold(0.0f32, f32::max);
        for f in &mut out[..at] {
            for c in f.texels_mut() {
                if luminance(*c) > 0.01 * peak {
                    *c = Vec3::ZERO;
                }
            }
        }
    }
    out
}

fn gpu_filter(
    ctx: &GpuContext,
    scene: &Scene,
    points: &ShadingPoints,
    seed: u32,
    spp: u32,
) -> GpuParticleFilter {
    GpuParticleFilter::with_points(
        ctx,
        config(spp, seed),
        GpuScene::new(ctx, scene),
        GpuPoints::from_cpu(ctx, points),
    )
    .expect("GPU filter")
}

fn surface_pixels(points: &ShadingPoints) -> Vec<usize> {
    (0..points.points().len())
        .filter(|&k| matches!(points.points()[k], ShadingPoint::Surface(_)))
        .collect()
}

#[test]
fn pf_matches_the_cpu_point_by_point_for_the_same_random_numbers() {
    let Some(ctx) = context() else { return };
    // sphere-plane and the glTF scene (a gold metal, a rough dielectric, a red cube on a grid)
    // at 32², 8 particles, sunset.exr spinning at 30°/s for 8 frames. A point's estimate
    // matches when it is within 1e-3 relative (1e-5 of the image mean absolute). The rest
    // differ because a direction on a texel's edge can map to the neighbouring texel (the
    // GPU's atan2 and acos are less exact than the CPU's), or rounding flips an acceptance or
    // an ancestor, after which a point follows its own trajectory; and on the glTF scene's
    // gold metal, whose GGX lobe is narrow, the GPU's transcendental functions alone move 10–15%
    // of the points by 1–3e-3 (their sum moves by 0.2%). Required share of matching points
    // (measured on lavapipe): sphere-plane frame 0 (BIR and the normaliser) 98% (99.1%), later
    // frames 95% (97.9–99.2%); the glTF scene 93% (95.2%) and 92% (95.1–96.9%). The image means
    // agree within 0.1% on both.
    // Last, sphere-plane under the map upsampled to 2048×1024 for 4 frames: the rest
    // distribution over blocks of 2×2 texels, on both sides.
    let frames = sunset(30.0, 8, None);
    let wide: Vec<EnvFrame> = frames[..4].iter().map(|f| f.upsampled(2)).collect();
    let gltf = format!(
        "{}/fixtures/scenes/three-materials.gltf",
        env!("CARGO_MANIFEST_DIR")
    );
    for (name, frames, first, later) in [
        ("builtin:sphere-plane", &frames, 0.98, 0.95),
        (gltf.as_str(), &frames, 0.93, 0.92),
        ("builtin:sphere-plane", &wide, 0.98, 0.95),
    ] {
        let (scene, points) = scene_named(name, 32);
        let mut cpu = estimator::estimator(Method::ParticleFilter, config(8, 5));
        let mut gpu = gpu_filter(ctx, &scene, &points, 5, 8);
        let surface = surface_pixels(&points);
        for (t, env) in frames.iter().enumerate() {
            let dist = EnvDistribution::new(env);
            let input = FrameInput {
                env,
                distribution: &dist,
                position: t as u32,
            };
            let (a, _) = cpu.render(&points, scene.bvh(), &input);
            let (b, _) = gpu.render(ctx, &input).expect("GPU frame");
            let mean = |f: &[Vec3]| {
                surface.iter().map(|&k| luminance(f[k]) as f64).sum::<f64>() / surface.len() as f64
            };
            let (ma, mb) = (mean(&a.pixels), mean(&b.pixels));
            let floor = 1e-5 * ma as f32;
            let matching = surface
                .iter()
                .filter(|&&k| {
                    (0..3).all(|c| {
                        let (x, y) = (a.pixels[k][c], b.pixels[k][c]);
                        (x - y).abs() <= 1e-3 * x.abs().max(y.abs()) + floor
                    })
                })
                .count();
            let share = matching as f64 / surface.len() as f64;
            eprintln!(
                "{name} {}x{} frame {t}: {:.2}% of {} points match, means {ma:.5} (CPU) {mb:.5} (GPU)",
                env.width(),
                env.height(),
                100.0 * share,
                surface.len()
            );
            let need = if t == 0 { first } else { later };
            assert!(
                share >= need,
                "{name} frame {t}: {:.2}% match",
                100.0 * share
            );
            assert!(
                (ma - mb).abs() <= 1e-3 * ma,
                "{name} frame {t}: means {ma} {mb}"
            );
        }
    }
}

/// Luminance means over the plane's and the sphere's pixels.
fn region_means(image: &[Vec3], regions: &[Option<usize>]) -> [f64; 2] {
    let mut sums = [0.0f64; 2];
    let mut counts = [0usize; 2];
    for (v, r) in image.iter().zip(regions) {
        if let Some(r) = r {
            sums[*r] += luminance(*v) as f64;
            counts[*r] += 1;
        }
    }
    [sums[0] / counts[0] as f64, sums[1] / counts[1] as f64]
}

fn mean_and_se(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

#[test]
#[allow(clippy::needless_range_loop)] // frame and region index the cells of means[side][frame][region]
fn pf_over_30_frames_is_statistically_the_cpu_filter() {
    let Some(ctx) = context() else { return };
    // sphere-plane at 32², 8 particles, sunset.exr spinning at 30°/s with its sun switched on at
    // frame 15 (births, the normaliser's fresh residual, the bright texels coming apart), 12
    // seeds, each run on both devices with the same random numbers.
    // * Paired: for each frame and region (plane, sphere), the mean over seeds of the GPU's
    //   region mean less the CPU's is 0 within 4.4 standard errors of that mean (Šidák over the
    //   60 checks at family level 0.001) + 1e-5 relative; the test asserts that this bound is
    //   below 0.5% of the region's mean, so a 0.5% difference between the two filters cannot pass
    //   (the run prints the actual bound).
    // * Against the truth: at frames 0, 14, 15, 16 and 29 each device's seed mean agrees with
    //   MIS at 1024 spp within 1% + 4.4 se (se from the seeds' spread, about 0.4%).
    // * The work: shadow rays after frame 0 on the GPU within 10% of the CPU's.
    let (scene, points) = scene(32);
    let regions: Vec<Option<usize>> = points
        .points()
        .iter()
        .map(|p| match p {
            ShadingPoint::Surface(s) => Some(usize::from(!s.material.is_lambertian())),
            ShadingPoint::Background(_) => None,
        })
        .collect();
    let frames = sunset(30.0, 30, Some(15));
    let dists: Vec<EnvDistribution> = frames.iter().map(EnvDistribution::new).collect();
    let input = |t: usize| FrameInput {
        env: &frames[t],
        distribution: &dists[t],
        position: t as u32,
    };
    let seeds = 12u32;
    // means[side][frame][region] per seed.
    let mut means = vec![vec![vec![Vec::new(); 2]; frames.len()]; 2];
    let mut rays = [0u64; 2];
    let mut gpu = gpu_filter(ctx, &scene, &points, 0, 8);
    for s in 0..seeds {
        let mut cpu = estimator::estimator(Method::ParticleFilter, config(8, s));
        gpu.set_seed(s);
        for t in 0..frames.len() {
            let (a, sa) = cpu.render(&points, scene.bvh(), &input(t));
            let (b, sb) = gpu.render(ctx, &input(t)).expect("GPU frame");
            if t > 0 {
                rays[0] += sa.shadow_rays;
                rays[1] += sb.shadow_rays;
            }
            for (side, image) in [(0, &a.pixels), (1, &b.pixels)] {
                let m = region_means(image, &regions);
                for r in 0..2 {
                    means[side][t][r].push(m[r]);
                }
            }
        }
    }
    let z_max = 4.4;
    let mut worst_bound = 0.0f64;
    let mut worst_z = 0.0f64;
    for t in 0..frames.len() {
        for r in 0..2 {
            let d: Vec<f64> = (0..seeds as usize)
                .map(|s| means[1][t][r][s] - means[0][t][r][s])
                .collect();
            let (md, se) = mean_and_se(&d);
            let (mc, _) = mean_and_se(&means[0][t][r]);
            let bound = z_max * se + 1e-5 * mc;
            worst_bound = worst_bound.max(bound / mc);
            if se > 0.0 {
                worst_z = worst_z.max(md.abs() / se);
            }
            assert!(
                bound < 0.005 * mc,
                "frame {t} region {r}: too little power ({bound})"
            );
            assert!(
                md.abs() <= bound,
                "frame {t} region {r}: GPU − CPU {md:.3e} (bound {bound:.3e}, mean {mc})"
            );
        }
    }
    let ray_ratio = rays[1] as f64 / rays[0] as f64;
    eprintln!(
        "GPU vs CPU filter, paired: largest |z| {worst_z:.2}, smallest relative difference \
         detected {:.3}%, shadow rays GPU/CPU {ray_ratio:.3}",
        100.0 * worst_bound
    );
    assert!(
        (ray_ratio - 1.0).abs() < 0.1,
        "shadow rays after frame 0: GPU/CPU {ray_ratio}"
    );

    let reference_spp = 1024;
    for t in [0usize, 14, 15, 16, 29] {
        let mut mis = estimator::estimator(Method::Mis, config(reference_spp, 77));
        let (reference, _) = mis.render(&points, scene.bvh(), &input(t));
        let expected = region_means(&reference.pixels, &regions);
        for side in 0..2 {
            for r in 0..2 {
                let (m, se) = mean_and_se(&means[side][t][r]);
                let bias = m / expected[r] - 1.0;
                let tol = 0.01 + z_max * se / expected[r];
                eprintln!(
                    "frame {t} {} {}: bias {:+.3}% (tolerance {:.3}%)",
                    ["CPU", "GPU"][side],
                    ["plane", "sphere"][r],
                    100.0 * bias,
                    100.0 * tol
                );
                assert!(
                    bias.abs() <= tol,
                    "frame {t} side {side} region {r}: bias {bias}"
                );
            }
        }
    }
}

#[test]
fn pf_white_furnace_gives_the_albedo() {
    let Some(ctx) = context() else { return };
    // 64 copies of one surface point over an empty scene under L = 1, three frames: the mean of
    // 32 seeds' point means is the directional albedo (Lambert 0.8/0.5/0.2; a GGX metal with
    // F0 = 1 at roughness 0.5, cos θo = 0.8: 0.89703) within 4.5 standard errors + 0.05%, in
    // the first frame and in the frames that carry state over.
    let base = Scene::load("builtin:furnace-sphere", &LoadOptions::default()).unwrap();
    let empty = Scene::from_parts(
        TriangleMesh::new(),
        vec![SceneMaterial::default()],
        Vec::new(),
        *base.camera(),
    )
    .unwrap();
    let cases = common::furnace_cases();
    let env = EnvFrame::constant(64, 32, Vec3::ONE);
    let dist = EnvDistribution::new(&env);
    for (name, material, wo, expected) in cases {
        let normal = Vec3::new(0.3, 0.9, -0.2).normalize();
        let frame = ShadingBasis::new(normal);
        let p = SurfacePoint::new(Vec3::ZERO, normal, frame.to_world(wo), material);
        let count = 64u32;
        let points = vec![ShadingPoint::Surface(p); count as usize];
        let seeds = 32u32;
        let mut per_frame = vec![Vec::new(); 3];
        let mut gpu = GpuParticleFilter::with_points(
            ctx,
            config(8, 0),
            GpuScene::new(ctx, &empty),
            GpuPoints::from_points(ctx, &points, (count, 1), 1),
        )
        .unwrap();
        for seed in 0..seeds {
            gpu.set_seed(seed);
            for (t, slot) in per_frame.iter_mut().enumerate() {
                let input = FrameInput {
                    env: &env,
                    distribution: &dist,
                    position: t as u32,
                };
                let results = gpu.point_results(ctx, &input).unwrap();
                let sum: Vec3 = results.iter().map(|r| Vec3::from_array(r.radiance)).sum();
                slot.push(sum / count as f32);
            }
        }
        for (t, values) in per_frame.iter().enumerate() {
            for c in 0..3 {
                let v: Vec<f64> = values.iter().map(|m| m[c] as f64).collect();
                let (mean, se) = mean_and_se(&v);
                let tol = 4.5 * se + 5e-4 * expected[c] as f64;
                eprintln!(
                    "furnace {name} frame {t} channel {c}: {mean:.5} ± {se:.5}, expected {}",
                    expected[c]
                );
                assert!(
                    (mean - expected[c] as f64).abs() <= tol,
                    "{name} frame {t} channel {c}: {mean} vs {} (±{tol})",
                    expected[c]
                );
            }
        }
    }
}

#[test]
fn render_and_stream_pf_on_the_gpu_match_the_cpu() {
    let Some(_) = context() else { return };
    // `dynibl render` (frame by frame) and `dynibl stream` (through the pipeline) with
    // `--method pf` over 6 frames of the synthetic sky (a moving sun, drifting clouds) on both
    // devices with the binary-search sampler: the same random numbers, so the last frame's
    // pixels agree to 0.2% in the mean relative difference (measured: 7e-5 on both, from the
    // few points whose trajectories part), and the log names the adapter.
    // At 1024×512 the synthetic sun covers more texels than the normaliser's 16 directions
    // for them, which are then picked among them (checked below): `render` there too.
    let sun = dynibl::source::synthetic::SyntheticSource::new(
        dynibl::source::synthetic::SyntheticConfig {
            width: 1024,
            height: 512,
            ..Default::default()
        },
    )
    .unwrap()
    .frame_at(0);
    let mut shared = dynibl::estimator::particle_filter::normaliser::SharedDirections::default();
    shared.rebuild(
        &sun,
        0,
        &Default::default(),
        dynibl::sampling::env::SamplerKind::BinarySearch,
    );
    assert!(
        shared.bright_count() > shared.bright_direction_count(),
        "{} bright texels, {} directions",
        shared.bright_count(),
        shared.bright_direction_count()
    );
    for (command, env_size) in [
        ("render", "128x64"),
        ("stream", "128x64"),
        ("render", "1024x512"),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let mut images = Vec::new();
        for device in ["cpu", "gpu"] {
            let pattern = dir.path().join(format!("{device}.%04d.exr"));
            let out = std::process::Command::new(env!("CARGO_BIN_EXE_dynibl"))
                .args([
                    command,
                    "--scene",
                    "builtin:sphere-plane",
                    "--env",
                    "synthetic",
                    "--env-size",
                    env_size,
                    "--frames",
                    "0-5",
                    "--method",
                    "pf",
                    "--spp",
                    "8",
                    "--size",
                    "32x32",
                    "--env-sampler",
                    "binary",
                    "--device",
                    device,
                    "-v",
                    "-o",
                    pattern.to_str().unwrap(),
                ])
                .output()
                .unwrap();
            let stderr = String::from_utf8_lossy(&out.stderr);
            assert!(out.status.success(), "{command} {device}: {stderr}");
            if device == "gpu" {
                assert!(stderr.contains("rendering on"), "{stderr}");
            }
            images.push(
                dynibl::io::exr::read_exr(dir.path().join(format!("{device}.0005.exr"))).unwrap(),
            );
        }
        let mean = common::mean_relative_difference(&images[0], &images[1]);
        eprintln!("{command} pf at {env_size}: mean relative difference GPU vs CPU {mean:.2e}");
        assert!(mean < 2e-3, "{command} at {env_size}: {mean}");
    }
}

#[test]
fn pf_in_tiles_is_bit_for_bit_one_tile() {
    let Some(ctx) = context() else { return };
    // The filter's state in tiles: with at most 48 KiB per per-point buffer, the 32×32 image's
    // shading points (144 bytes each) come in tiles of 320, 320, 320 and 64, and the filter's particles (8 × 48
    // bytes a point) in tiles of 128 points inside them, at offsets 0, 128, 256 of each. Over 5
    // frames of a spinning HDRI every pixel is bit for bit the one-tile render's: a tile whose
    // random numbers were keyed by its local index, or that read the wrong points, would
    // differ.
    let tiled = GpuContext::new().unwrap().with_max_tile_bytes(48 * 1024);
    let (scene, points) = scene(32);
    let frames = sunset(30.0, 5, None);
    let mut one = gpu_filter(ctx, &scene, &points, 3, 8);
    let mut many = GpuParticleFilter::with_points(
        &tiled,
        config(8, 3),
        GpuScene::new(&tiled, &scene),
        GpuPoints::from_cpu(&tiled, &points),
    )
    .unwrap();
    assert!(many.points().tiles.len() > 1, "points in one tile");
    assert!(
        many.tiles() > many.points().tiles.len(),
        "no tile inside a tile of points"
    );
    for (t, env) in frames.iter().enumerate() {
        let dist = EnvDistribution::new(env);
        let input = FrameInput {
            env,
            distribution: &dist,
            position: t as u32,
        };
        let (a, _) = one.render(ctx, &input).unwrap();
        let (b, _) = many.render(&tiled, &input).unwrap();
        assert!(
            pixel_bits(&a) == pixel_bits(&b),
            "frame {t}: tiles differ from one tile"
        );
    }
}

#[test]
fn frames_in_flight_are_the_frames_one_at_a_time_bit_for_bit() {
    let Some(ctx) = context() else { return };
    // `render` and `stream` keep one frame in flight on the GPU (frame t submitted before frame
    // t − 1 is read back, the two in alternating sets of buffers). For the filter (whose state
    // frame t reads after frame t − 1 wrote it) and for mis, 6 frames of a spinning HDRI that
    // way are the frames rendered one at a time, every bit, in order; a third frame submitted
    // while two are in flight is an error naming it.
    let (scene, _) = scene(24);
    let frames = sunset(30.0, 6, None);
    let dists: Vec<EnvDistribution> = frames.iter().map(EnvDistribution::new).collect();
    let input = |t: usize| FrameInput {
        env: &frames[t],
        distribution: &dists[t],
        position: t as u32,
    };
    for method in [Method::ParticleFilter, Method::Mis] {
        let make = || GpuEstimator::new(ctx, method, config(8, 9), &scene, 1).expect("estimator");
        let mut one = make();
        let expected: Vec<Vec<[u32; 3]>> = (0..frames.len())
            .map(|t| {
                let (image, _) = one.render(ctx, &input(t)).expect("GPU frame");
                pixel_bits(&image)
            })
            .collect();
        let mut pipelined = make();
        let mut got = Vec::new();
        for t in 0..frames.len() {
            pipelined.dispatch(ctx, &input(t)).expect("GPU frame");
            if t > 0 {
                got.push(
                    pipelined
                        .collect_frame(ctx, &frames[t - 1])
                        .expect("GPU frame"),
                );
            }
        }
        got.push(
            pipelined
                .collect_frame(ctx, &frames[frames.len() - 1])
                .expect("GPU frame"),
        );
        assert!(pipelined.collect_frame(ctx, &frames[0]).unwrap().is_none());
        for (t, frame) in got.into_iter().enumerate() {
            let (image, stats) = frame.expect("a frame in flight");
            assert_eq!(image.number, frames[t].number);
            assert!(stats.shadow_rays > 0);
            assert!(
                pixel_bits(&image) == expected[t],
                "{method:?} frame {t} differs in flight"
            );
        }
        pipelined.dispatch(ctx, &input(0)).unwrap();
        pipelined.dispatch(ctx, &input(1)).unwrap();
        let err = pipelined.dispatch(ctx, &input(2)).unwrap_err().to_string();
        assert!(err.contains("in flight") && err.contains('2'), "{err}");
    }
}
