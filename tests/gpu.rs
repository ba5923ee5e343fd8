//! The GPU backend against the CPU reference, on whatever adapter wgpu finds (lavapipe in CI).
//!
//! Without an adapter each test prints one skip line and passes, except under `CI=true`, where
//! a missing adapter fails the suite: CI installs lavapipe (`scripts/install-deps`), so no adapter
//! there means a broken install, not a machine without a GPU.

use dynibl::brdf::{Brdf, Material, ShadingBasis};
use dynibl::estimator::bir::{self, CandidateSource};
use dynibl::estimator::per_frame::{PerFrame, estimate_point};
use dynibl::estimator::{
    EstimatorConfig, FrameInput, KernelClock, LightSampler, Method, ShadingPoint, ShadingPoints,
    SurfacePoint, visible,
};
use dynibl::frame::EnvFrame;
use dynibl::gpu::GpuContext;
use dynibl::gpu::estimator::GpuPerFrame;
use dynibl::gpu::kernels::rng_answers;
use dynibl::gpu::layout::{POINT_BACKGROUND, POINT_SURFACE, RngQuery, SAMPLE_NONE, SAMPLE_VISIBLE};
use dynibl::gpu::scene::{GpuPoints, GpuScene, gpu_point};
use dynibl::io::exr::read_exr;
use dynibl::sampling::env::EnvDistribution;
use dynibl::sampling::rng::SampleRng;
use dynibl::scene::builtin::BUILTIN_SCENES;
use dynibl::scene::mesh::TriangleMesh;
use dynibl::scene::{LoadOptions, Scene, SceneMaterial, Texture, TextureId, pixel_offsets};
use dynibl::source::EnvSource;
use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};
use glam::Vec3;

mod common;

use common::gpu_context as context;
use common::pixel_bits;

#[test]
fn rng_matches_the_cpu_bit_for_bit() {
    let Some(ctx) = context() else { return };
    // Keys around the edges of u32 and a spread of ordinary ones; dimensions across several
    // blocks of four.
    let specials = [
        0u32,
        1,
        2,
        7,
        0x7fff_ffff,
        0x8000_0000,
        u32::MAX - 1,
        u32::MAX,
    ];
    let mut queries = Vec::new();
    for (n, &a) in specials.iter().enumerate() {
        for &b in &specials[..4] {
            let key = [a, b, specials[(n + 3) % 8], specials[(n + 5) % 8]];
            for dimension in [0, 1, 2, 3, 4, 5, 7, 8, 13, 1000, u32::MAX] {
                queries.push(RngQuery {
                    key,
                    dimension,
                    ..Default::default()
                });
            }
        }
    }
    let mut x = 12345u32;
    for _ in 0..20_000 {
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x
        };
        let key = [next() % 97, next() % 600, next(), next() % 64];
        let dimension = next() % 40;
        queries.push(RngQuery {
            key,
            dimension,
            ..Default::default()
        });
    }
    let answers = rng_answers(ctx, &queries).unwrap();
    assert_eq!(answers.len(), queries.len());
    for (q, a) in queries.iter().zip(&answers) {
        let [seed, frame, point, sample] = q.key;
        let mut s = SampleRng::new(seed, frame, point, sample).at_dimension(q.dimension);
        let bits = s.next_u32();
        let mut t = SampleRng::new(seed, frame, point, sample).at_dimension(q.dimension);
        let unit = t.next_f32();
        assert_eq!(a.bits, bits, "{q:?}");
        assert_eq!(a.unit.to_bits(), unit.to_bits(), "{q:?}");
    }
}

#[test]
fn rng_known_answers() {
    // Values of pcg4d as published (computed independently, by a separate implementation of the
    // paper's hash), so that a change on either side is caught even if both change together.
    /// `(seed, frame, point, sample, dimension)` and the 32 bits drawn there.
    type Known = ((u32, u32, u32, u32, u32), u32);
    const KNOWN: [Known; 4] = [
        ((0, 0, 0, 0, 0), 629_284_576),
        ((1, 2, 3, 4, 0), 398_085_205),
        ((1, 2, 3, 4, 5), 3_178_286_888),
        ((7, 0, 100, 3, 11), 1_999_608_231),
    ];
    let queries: Vec<RngQuery> = KNOWN
        .iter()
        .map(|&((s, f, p, k, d), _)| RngQuery {
            key: [s, f, p, k],
            dimension: d,
            ..Default::default()
        })
        .collect();
    for (&((s, f, p, k, d), bits), _) in KNOWN.iter().zip(&queries) {
        let cpu = SampleRng::new(s, f, p, k).at_dimension(d).next_u32();
        assert_eq!(cpu, bits, "CPU generator changed at {:?}", (s, f, p, k, d));
    }
    let Some(ctx) = context() else { return };
    let answers = rng_answers(ctx, &queries).unwrap();
    for (&(key, bits), a) in KNOWN.iter().zip(&answers) {
        assert_eq!(a.bits, bits, "GPU at {key:?}");
    }
}

/// The largest absolute difference between two vectors' components.
fn max_diff(a: [f32; 3], b: [f32; 3]) -> f32 {
    (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f32::max)
}

/// A copy of `builtin:sphere-plane` whose every material has a 3×2 base-colour texture, so that
/// the texture lookup of the primary kernel is compared too.
fn textured_sphere_plane(width: u32) -> Scene {
    let base = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: None,
            default_width: width,
        },
    )
    .unwrap();
    let texture = Texture::new(
        3,
        2,
        vec![
            Vec3::new(1.0, 0.2, 0.1),
            Vec3::new(0.1, 0.9, 0.2),
            Vec3::new(0.2, 0.3, 1.0),
            Vec3::new(0.5, 0.5, 0.5),
            Vec3::new(0.9, 0.8, 0.1),
            Vec3::new(0.05, 0.05, 0.05),
        ],
    )
    .unwrap();
    let materials = base
        .materials()
        .iter()
        .map(|m| SceneMaterial {
            base_color_texture: Some(TextureId(0)),
            ..*m
        })
        .collect();
    Scene::from_parts(
        base.mesh().clone(),
        materials,
        vec![texture],
        *base.camera(),
    )
    .unwrap()
}

/// Every primary scene of the parity tests, at `width` pixels across: the built-in scenes, a
/// textured one and the glTF scene.
fn parity_scenes(width: u32) -> Vec<(String, Scene)> {
    let opts = LoadOptions {
        size: None,
        default_width: width,
    };
    let mut scenes: Vec<(String, Scene)> = BUILTIN_SCENES
        .iter()
        .map(|n| {
            let spec = format!("builtin:{n}");
            let scene = Scene::load(&spec, &opts).unwrap();
            (spec, scene)
        })
        .collect();
    scenes.push(("textured sphere-plane".into(), textured_sphere_plane(width)));
    // The glTF scene of fixtures/scenes (a metal, a rough dielectric with
    // KHR_materials_specular and a base-colour cube on a ground grid, its own 16:9 camera).
    let gltf = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/fixtures/scenes/three-materials.gltf"
    );
    scenes.push((gltf.into(), Scene::load(gltf, &opts).unwrap()));
    scenes
}

#[test]
fn primary_hits_match_the_cpu_shading_points() {
    let Some(ctx) = context() else { return };
    // Tolerances: positions (shadow-ray origins) within 2e-5 of the scene's scale, unit vectors
    // (normals, frame, wo) within 2e-5, base colours within 1e-5; the kind of every point and the
    // material id of every surface point are equal. The GPU may fuse multiply-adds where the CPU
    // rounds twice, so bits can differ; a point whose ray grazes an edge shared by two triangles
    // may pick the other one, which the tolerance on normals would catch on a curved surface.
    for (name, scene) in parity_scenes(48) {
        let cpu = ShadingPoints::build(&scene, 4);
        let gpu_scene = GpuScene::new(ctx, &scene);
        let gpu = GpuPoints::trace(ctx, &gpu_scene, &scene, 4).unwrap();
        assert_eq!(gpu.points.len(), cpu.points().len(), "{name}");
        let (lo, hi) = scene.bounds();
        let scale = lo.abs().max(hi.abs()).max_element().max(1.0);
        let (mut worst_pos, mut worst_dir, mut worst_colour) = (0.0f32, 0.0f32, 0.0f32);
        let mut surfaces = 0;
        let offsets = pixel_offsets(4);
        let camera = scene.camera();
        for (k, (c, g)) in cpu.points().iter().zip(&gpu.points).enumerate() {
            match c {
                ShadingPoint::Background(dir) => {
                    assert_eq!(g.kind, POINT_BACKGROUND, "{name}: point {k} should miss");
                    assert_eq!(g.origin, dir.to_array());
                }
                ShadingPoint::Surface(_) => {
                    assert_eq!(g.kind, POINT_SURFACE, "{name}: point {k} should hit");
                    surfaces += 1;
                    let e = gpu_point(c);
                    worst_pos = worst_pos.max(max_diff(e.origin, g.origin) / scale);
                    for (a, b) in [
                        (e.geometric_normal, g.geometric_normal),
                        (e.tangent, g.tangent),
                        (e.bitangent, g.bitangent),
                        (e.normal, g.normal),
                        (e.wo, g.wo),
                    ] {
                        worst_dir = worst_dir.max(max_diff(a, b));
                    }
                    worst_colour = worst_colour.max(max_diff(e.base_color, g.base_color));
                    assert_eq!(
                        (e.metallic, e.roughness, e.specular_factor, e.specular_color),
                        (g.metallic, g.roughness, g.specular_factor, g.specular_color),
                        "{name}: point {k}"
                    );
                    let p = k as u32 / 4;
                    let (w, _) = (camera.width(), camera.height());
                    let (origin, dir) = camera.ray(p % w, p / w, offsets[k % 4]);
                    let hit = scene.closest_hit(origin, dir, f32::INFINITY).unwrap();
                    assert_eq!(g.material, hit.material, "{name}: point {k}");
                }
            }
        }
        eprintln!(
            "{name}: {surfaces} surface points; worst position {worst_pos:.2e} (relative), unit \
             vectors {worst_dir:.2e}, base colour {worst_colour:.2e}"
        );
        assert!(surfaces > 0, "{name}");
        assert!(worst_pos <= 2e-5, "{name}: position off by {worst_pos}");
        assert!(worst_dir <= 2e-5, "{name}: direction off by {worst_dir}");
        assert!(
            worst_colour <= 1e-5,
            "{name}: base colour off by {worst_colour}"
        );
    }
}

/// A synthetic sky frame (sun, clouds) and its distribution.
fn sky(width: u32, height: u32, frame: usize) -> (EnvFrame, EnvDistribution) {
    let mut source = SyntheticSource::new(SyntheticConfig {
        width,
        height,
        ..Default::default()
    })
    .unwrap();
    let mut env = source.next_frame().unwrap().unwrap();
    for _ in 0..frame {
        env = source.next_frame().unwrap().unwrap();
    }
    let dist = EnvDistribution::new(&env);
    (env, dist)
}

fn mis_config(spp: u32, seed: u32) -> EstimatorConfig {
    EstimatorConfig {
        spp,
        seed,
        ..Default::default()
    }
}

/// The largest relative difference over the channels between a CPU estimate and the GPU's (a
/// channel below 1e-3 counts against 1e-3).
fn estimate_error(cpu: Vec3, gpu: [f32; 3]) -> f32 {
    (0..3)
        .map(|c| (cpu[c] - gpu[c]).abs() / cpu[c].abs().max(1e-3))
        .fold(0.0f32, f32::max)
}

fn rel(a: f32, b: f32) -> f32 {
    (a - b).abs() / a.abs().max(b.abs()).max(1e-30)
}

#[test]
fn mis_samples_and_estimates_match_the_cpu_for_the_same_random_numbers() {
    let Some(ctx) = context() else { return };
    // Identical shading points (the CPU's, uploaded) and identical random numbers: the
    // directions of all but 0.1 % of samples agree to 1e-5 and all to 1e-3, their BRDF values
    // to 1e-4 and pdfs to 1e-3 (relative: a GGX lobe of α = 0.09 turns a 1e-6 change of
    // direction into 5e-4 of pdf), and the visibility of all but 0.1 % of shadow rays is the
    // same; each point's estimate agrees to 1e-3 relative for all but 1 % of points, and to
    // 2e-2 for all (a grazing BRDF sample's cos θ / pdf is where rounding shows most). The GPU's sqrt, division, atan2 and acos are not libm's (sin and cos are our
    // own, shaders/math.wgsl), so a direction can differ in its last bits, and an environment
    // sample within a hair of a texel edge can be nudged back into its texel by a different
    // amount (`sample_near_edge`).
    let (env, dist) = sky(128, 64, 3);
    for method in [Method::Mis, Method::Env, Method::Brdf] {
        for (name, scene) in parity_scenes(24) {
            let cpu_points = ShadingPoints::build(&scene, 2);
            let config = mis_config(6, 11);
            let input = FrameInput {
                env: &env,
                distribution: &dist,
                position: 5,
            };
            let mut gpu = GpuPerFrame::with_points(
                ctx,
                method,
                config,
                GpuScene::new(ctx, &scene),
                GpuPoints::from_cpu(ctx, &cpu_points),
            )
            .unwrap();
            let split = PerFrame::new(method, config).split();
            let spp = (split.0 + split.1) as usize;
            let records = gpu.probe(ctx, &input).unwrap();
            let results = gpu.point_results(ctx, &input).unwrap();
            let (mut worst_dir, mut worst_pdf, mut worst_f) = (0.0f32, 0.0f32, 0.0f32);
            let (mut samples, mut vis_mismatch, mut est_mismatch, mut surfaces) = (0, 0, 0, 0);
            let mut dir_mismatch = 0;
            let mut worst_est = 0.0f32;
            for (k, p) in cpu_points.points().iter().enumerate() {
                let ShadingPoint::Surface(p) = p else {
                    continue;
                };
                surfaces += 1;
                for s in 0..spp {
                    let r = &records[k * spp + s];
                    let mut rng = SampleRng::new(config.seed, 5, k as u32, s as u32);
                    let (wi, pdf, f) = if s < split.0 as usize {
                        let (wi, pdf, _) = input.sample_env(rng.next_vec2());
                        let local = p.basis.to_local(wi);
                        let f = if local.z > 0.0 {
                            p.material.eval(p.wo, local)
                        } else {
                            Vec3::ZERO
                        };
                        (wi, pdf, f)
                    } else {
                        let u = rng.next_vec2();
                        match p.material.sample(p.wo, u, rng.next_f32()) {
                            Some(b) => (p.basis.to_world(b.wi), b.pdf, b.f),
                            None => {
                                assert_eq!(r.status, SAMPLE_NONE, "{name} point {k} sample {s}");
                                continue;
                            }
                        }
                    };
                    assert_ne!(r.status, SAMPLE_NONE, "{name} point {k} sample {s}");
                    samples += 1;
                    let dd = max_diff(wi.to_array(), r.wi);
                    if dd > 1e-5 {
                        dir_mismatch += 1;
                    }
                    worst_dir = worst_dir.max(dd);
                    let gpu_pdf = if s < split.0 as usize {
                        r.pdf_env
                    } else {
                        r.pdf_brdf
                    };
                    worst_pdf = worst_pdf.max(rel(pdf, gpu_pdf));
                    for c in 0..3 {
                        worst_f = worst_f.max(rel(f[c], r.f[c]));
                    }
                    let visible = visible(p, scene.bvh(), wi);
                    if visible != (r.status == SAMPLE_VISIBLE) {
                        vis_mismatch += 1;
                    }
                }
                let cpu = estimate_point(p, scene.bvh(), &input, &config, (k as u32, 1), split);
                let g = &results[k];
                let e = estimate_error(cpu.radiance, g.radiance);
                worst_est = worst_est.max(e);
                if e > 1e-3
                    || cpu.shadow_rays != g.shadow_rays
                    || cpu.shading_samples != g.shading_samples
                {
                    est_mismatch += 1;
                }
            }
            eprintln!(
                "{} {name}: {samples} samples: worst direction {worst_dir:.1e}, pdf {worst_pdf:.1e}, \
                 f {worst_f:.1e}, {dir_mismatch} directions beyond 1e-5, {vis_mismatch} visibility \
                 differences; {surfaces} points: worst estimate {worst_est:.1e}, {est_mismatch} \
                 beyond 1e-3",
                method.name()
            );
            assert!(samples > 0);
            assert!(worst_dir <= 1e-3, "{name}: direction {worst_dir}");
            assert!(
                dir_mismatch * 1000 <= samples,
                "{name}: {dir_mismatch} of {samples}"
            );
            assert!(worst_est <= 2e-2, "{name}: estimate {worst_est}");
            assert!(worst_pdf <= 1e-3, "{name}: pdf {worst_pdf}");
            assert!(worst_f <= 1e-4, "{name}: f {worst_f}");
            assert!(
                vis_mismatch * 1000 <= samples,
                "{name}: {vis_mismatch} of {samples}"
            );
            assert!(
                est_mismatch * 100 <= surfaces,
                "{name}: {est_mismatch} of {surfaces}"
            );
        }
    }
}

#[test]
fn sobol_light_samples_match_the_cpu_point_by_point() {
    let Some(ctx) = context() else { return };
    // The pixels' Sobol' nets drawn on both sides from the same keys: each point's estimate
    // agrees to 1e-3 relative, with as many shadow rays, for all but 2 % of points (a shadow
    // ray grazing an edge can see through on one side only, and the GPU's transcendental
    // functions move BRDF samples on the glTF scene's narrow gold lobe by 1-3e-3, as with
    // independent samples), and the points' sum to 1e-3; and the nets change the estimates
    // (they are not the independent samples).
    let (env, dist) = sky(128, 64, 3);
    let input = FrameInput {
        env: &env,
        distribution: &dist,
        position: 2,
    };
    for method in [Method::Mis, Method::Env, Method::Brdf] {
        for (name, scene) in parity_scenes(24) {
            let cpu_points = ShadingPoints::build(&scene, 4);
            let config = EstimatorConfig {
                sampler: LightSampler::Sobol,
                ..mis_config(6, 3)
            };
            let mut gpu = GpuPerFrame::with_points(
                ctx,
                method,
                config,
                GpuScene::new(ctx, &scene),
                GpuPoints::from_cpu(ctx, &cpu_points),
            )
            .unwrap();
            let split = PerFrame::new(method, config).split();
            let results = gpu.point_results(ctx, &input).unwrap();
            let (mut surfaces, mut mismatch, mut worst, mut changed) = (0, 0, 0.0f32, 0);
            let (mut cpu_sum, mut gpu_sum) = (0.0f64, 0.0f64);
            for (k, p) in cpu_points.points().iter().enumerate() {
                let ShadingPoint::Surface(p) = p else {
                    continue;
                };
                surfaces += 1;
                let key = (k as u32, 4);
                let cpu = estimate_point(p, scene.bvh(), &input, &config, key, split);
                let iid = EstimatorConfig {
                    sampler: LightSampler::Independent,
                    ..config
                };
                let independent = estimate_point(p, scene.bvh(), &input, &iid, key, split);
                changed += usize::from(cpu.radiance != independent.radiance);
                let g = &results[k];
                cpu_sum += f64::from(cpu.radiance.element_sum());
                gpu_sum += g.radiance.iter().map(|&c| f64::from(c)).sum::<f64>();
                let e = estimate_error(cpu.radiance, g.radiance);
                worst = worst.max(e);
                if e > 1e-3 || cpu.shadow_rays != g.shadow_rays {
                    mismatch += 1;
                }
            }
            eprintln!(
                "{} {name} (sobol): {surfaces} points, worst {worst:.1e}, {mismatch} beyond 1e-3, \
                 sums {cpu_sum:.6e} / {gpu_sum:.6e}, {changed} differ from independent samples",
                method.name()
            );
            assert!(
                (cpu_sum - gpu_sum).abs() <= 1e-3 * cpu_sum.abs(),
                "{name}: {cpu_sum} vs {gpu_sum}"
            );
            assert!(
                mismatch * 50 <= surfaces,
                "{name}: {mismatch} of {surfaces}"
            );
            assert!(changed * 2 > surfaces, "{name}: {changed} of {surfaces}");
        }
    }
}

/// `count` copies of one surface point in a `count × 1` image, over an empty scene.
fn furnace(
    ctx: &GpuContext,
    material: Material,
    wo: Vec3,
    count: u32,
    spp: u32,
) -> (GpuPerFrame, EnvFrame, EnvDistribution) {
    let base = Scene::load("builtin:furnace-sphere", &LoadOptions::default()).unwrap();
    let empty = Scene::from_parts(
        TriangleMesh::new(),
        vec![SceneMaterial::default()],
        Vec::new(),
        *base.camera(),
    )
    .unwrap();
    let normal = Vec3::new(0.3, 0.9, -0.2).normalize();
    let frame = ShadingBasis::new(normal);
    let p = SurfacePoint::new(Vec3::ZERO, normal, frame.to_world(wo), material);
    let points = vec![ShadingPoint::Surface(p); count as usize];
    let gpu = GpuPerFrame::with_points(
        ctx,
        Method::Mis,
        mis_config(spp, 3),
        GpuScene::new(ctx, &empty),
        GpuPoints::from_points(ctx, &points, (count, 1), 1),
    )
    .unwrap();
    let env = EnvFrame::constant(64, 32, Vec3::ONE);
    let dist = EnvDistribution::new(&env);
    (gpu, env, dist)
}

#[test]
fn mis_white_furnace_gives_the_albedo() {
    let Some(ctx) = context() else { return };
    // Under L = 1 with nothing in the way the estimate's mean is the directional albedo
    // ∫ f cos dω: the Lambertian albedo, and for a GGX metal with F0 = 1 the single-scattering
    // albedo (0.89703 at roughness 0.5, cos θo = 0.8, from the quadrature in tests/render.rs).
    // The mean over 8192 independent points lies within 4.5 standard errors.
    let cases = common::furnace_cases();
    for (name, material, wo, expected) in cases {
        let n = 8192u32;
        let (mut gpu, env, dist) = furnace(ctx, material, wo, n, 8);
        let input = FrameInput {
            env: &env,
            distribution: &dist,
            position: 0,
        };
        let results = gpu.point_results(ctx, &input).unwrap();
        let mut sum = Vec3::ZERO;
        let mut sum2 = Vec3::ZERO;
        for r in results {
            let v = Vec3::from_array(r.radiance);
            sum += v;
            sum2 += v * v;
        }
        let nf = n as f32;
        let mean = sum / nf;
        let se = ((sum2 / nf - mean * mean).max(Vec3::ZERO) / (nf - 1.0)).powf(0.5);
        eprintln!("furnace {name}: mean {mean} ± {se}, expected {expected}");
        for c in 0..3 {
            let tol = 4.5 * se[c] + 5e-4 * expected[c];
            assert!(
                (mean[c] - expected[c]).abs() <= tol,
                "{name}: channel {c}: {} vs {} (±{tol})",
                mean[c],
                expected[c]
            );
        }
    }
}

#[test]
fn mis_agrees_with_a_high_budget_cpu_reference() {
    let Some(ctx) = context() else { return };
    // builtin:sphere-plane under the synthetic sky, 24 px wide: the GPU at 16 spp over 8 seeds
    // against the CPU's MIS at 2048 spp. Per pixel z = (mean − ref) / σ with σ from the seeds'
    // spread (and the reference's own share, 16·8/2048 of the GPU's variance per run); no pixel
    // beyond 6σ, at most 1 % beyond 3.5σ, and the image mean within 4σ.
    let scene = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: None,
            default_width: 24,
        },
    )
    .unwrap();
    let (env, dist) = sky(128, 64, 7);
    let input = FrameInput {
        env: &env,
        distribution: &dist,
        position: 0,
    };
    let points = ShadingPoints::build(&scene, 1);
    let mut cpu = dynibl::estimator::estimator(Method::Mis, mis_config(2048, 1000));
    let (reference, _) = cpu.render(&points, scene.bvh(), &input);
    let runs = 8u32;
    let mut gpu = GpuPerFrame::new(ctx, Method::Mis, mis_config(16, 0), &scene, 1).unwrap();
    let n = reference.pixels.len();
    let (mut sum, mut sum2) = (vec![Vec3::ZERO; n], vec![Vec3::ZERO; n]);
    for seed in 0..runs {
        gpu.set_seed(seed);
        let (frame, _) = gpu.render(ctx, &input).unwrap();
        for (k, v) in frame.pixels.iter().enumerate() {
            sum[k] += *v;
            sum2[k] += *v * *v;
        }
    }
    let r = runs as f32;
    let (mut beyond, mut worst, mut total, mut total_var, mut count) =
        (0, 0.0f32, 0.0f64, 0.0f64, 0);
    for k in 0..n {
        for c in 0..3 {
            let mean = sum[k][c] / r;
            let var_run = ((sum2[k][c] / r - mean * mean).max(0.0)) * r / (r - 1.0);
            let var = var_run / r * (1.0 + 16.0 * r / 2048.0);
            let diff = mean - reference.pixels[k][c];
            total += diff as f64;
            total_var += var as f64;
            count += 1;
            if var == 0.0 {
                assert!(
                    diff.abs() <= 1e-4 * reference.pixels[k][c].abs().max(1e-3),
                    "pixel {k}"
                );
                continue;
            }
            let z = diff.abs() / var.sqrt();
            worst = worst.max(z);
            if z > 3.5 {
                beyond += 1;
            }
        }
    }
    let z_mean = (total / (total_var.sqrt())).abs();
    eprintln!(
        "GPU vs CPU reference: worst |z| {worst:.2}, {beyond} of {count} beyond 3.5σ, image mean z {z_mean:.2}"
    );
    assert!(worst <= 6.0, "worst z {worst}");
    assert!(beyond * 100 <= count, "{beyond} of {count} beyond 3.5σ");
    assert!(z_mean <= 4.0, "image mean z {z_mean}");
}

fn dynibl(args: &[&str], envs: &[(&str, &str)]) -> std::process::Output {
    let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_dynibl"));
    cmd.args(args);
    for (k, v) in envs {
        cmd.env(k, v);
    }
    cmd.output().unwrap()
}

#[test]
fn render_and_stream_on_the_gpu_match_the_cpu() {
    let Some(_) = context() else { return };
    for command in ["render", "stream"] {
        gpu_matches_cpu_through(command);
    }
}

/// One command's render on the GPU against the CPU's.
fn gpu_matches_cpu_through(command: &str) {
    // The same render (binary-search environment sampler on both) through the command line
    // (`render` one by one, `stream` through the pipeline): --device gpu traces its own primary rays and runs the mis kernel; the images agree to
    // 1e-3 in the mean relative difference and are not identical by accident of the device
    // flag being ignored (the log names the adapter).
    let dir = tempfile::tempdir().unwrap();
    let mut images = Vec::new();
    for device in ["cpu", "gpu"] {
        let pattern = dir.path().join(format!("{device}.%04d.exr"));
        let out = dynibl(
            &[
                command,
                "--scene",
                "builtin:sphere-plane",
                "--env",
                "synthetic",
                "--env-size",
                "128x64",
                "--frames",
                "0-1",
                "--method",
                "mis",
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
            ],
            &[],
        );
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{command} {device}: {stderr}");
        if device == "gpu" {
            assert!(stderr.contains("rendering on"), "{stderr}");
        }
        images.push(read_exr(dir.path().join(format!("{device}.0001.exr"))).unwrap());
    }
    let mean = common::mean_relative_difference(&images[0], &images[1]);
    eprintln!("{command}: mean relative difference GPU vs CPU {mean:.2e}");
    assert!(mean < 1e-3, "{command}: {mean}");
}

#[test]
fn device_flag_without_an_adapter() {
    // WGPU_BACKEND=gl asks for the one backend this build leaves out: no adapter, on any
    // machine. `gpu` is one error line and exit status 1; `auto` says so in one line and
    // renders on the CPU.
    let dir = tempfile::tempdir().unwrap();
    let run = |device: &str| {
        let pattern = dir.path().join(format!("{device}.%04d.exr"));
        dynibl(
            &[
                "render",
                "--env",
                "synthetic",
                "--env-size",
                "64x32",
                "--frames",
                "0",
                "--size",
                "16x16",
                "--device",
                device,
                "-o",
                pattern.to_str().unwrap(),
            ],
            &[("WGPU_BACKEND", "gl")],
        )
    };
    let out = run("gpu");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let errors: Vec<&str> = stderr.lines().filter(|l| l.contains("error")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    assert!(errors[0].contains("no GPU adapter"), "{stderr}");
    let out = run("auto");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let notes: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("--device auto"))
        .collect();
    assert_eq!(notes.len(), 1, "{stderr}");
    assert!(notes[0].contains("rendering on the CPU"), "{stderr}");
    assert!(dir.path().join("auto.0000.exr").exists());
}

#[test]
fn bir_estimates_match_the_cpu_for_the_same_random_numbers() {
    let Some(ctx) = context() else { return };
    // BIR from each candidate source, M = 24 candidates resampled to N = 4, on the CPU's points:
    // the same shadow-ray and candidate counts at all but 1 % of points, estimates within 1e-3
    // relative at all but 5 % (all, for environment candidates), and the sum over all points
    // within half of one point's share (5.9e-4 at the 842 surface points of sphere-plane,
    // 1.3e-3 at the 397 of the glTF scene, where 6.2e-4 is reached). Single points with BRDF candidates can differ by much more (0.7 was seen at
    // roughness 0.05, α = 0.0025, in builtin:roughness-row). BIR amplifies
    // rounding: the BRDF's pdf differs from the CPU's by up to 1e-3 (see the mis test), which
    // moves the weights' sum W, and a threshold of the systematic resampling that falls near a
    // candidate's cumulative weight then picks its neighbour, changing one of the N samples. A
    // grazing BRDF candidate is the worst case: its weight f L cos / pdf divides the cosine of
    // the round trip local → world → local by the sampled one, both near zero.
    let (env, dist) = sky(128, 64, 2);
    let input = FrameInput {
        env: &env,
        distribution: &dist,
        position: 1,
    };
    for source in [
        CandidateSource::Env,
        CandidateSource::Brdf,
        CandidateSource::Both,
    ] {
        for (name, scene) in parity_scenes(24) {
            let cpu_points = ShadingPoints::build(&scene, 2);
            let config = EstimatorConfig {
                spp: 4,
                candidates: 24,
                seed: 9,
                ..Default::default()
            };
            let mut gpu = GpuPerFrame::with_points(
                ctx,
                Method::Bir(source),
                config,
                GpuScene::new(ctx, &scene),
                GpuPoints::from_cpu(ctx, &cpu_points),
            )
            .unwrap();
            let results = gpu.point_results(ctx, &input).unwrap();
            let (mut worst, mut mismatch, mut surfaces) = (0.0f32, 0, 0);
            let (mut counts_differ, mut total_rel) = (0, 0.0f64);
            let (mut sum_cpu, mut sum_gpu) = (0.0f64, 0.0f64);
            let mut scratch = Vec::new();
            for (k, p) in cpu_points.points().iter().enumerate() {
                let ShadingPoint::Surface(p) = p else {
                    continue;
                };
                surfaces += 1;
                let cpu = bir::estimate_point(
                    source,
                    p,
                    scene.bvh(),
                    &input,
                    &config,
                    k as u32,
                    &mut scratch,
                );
                let g = &results[k];
                let e = estimate_error(cpu.radiance, g.radiance);
                worst = worst.max(e);
                total_rel += e as f64;
                sum_cpu += cpu.radiance.element_sum() as f64;
                sum_gpu += g.radiance.iter().sum::<f32>() as f64;
                if e > 1e-3 {
                    mismatch += 1;
                }
                if cpu.shadow_rays != g.shadow_rays || cpu.shading_samples != g.shading_samples {
                    counts_differ += 1;
                }
            }
            let mean = total_rel / surfaces as f64;
            let sum_rel = (sum_gpu - sum_cpu).abs() / sum_cpu;
            eprintln!(
                "{} {name}: {surfaces} points, worst estimate {worst:.1e}, mean {mean:.1e}, \
                 {mismatch} beyond 1e-3, {counts_differ} with other counts; sum over points \
                 {sum_rel:.1e}",
                Method::Bir(source).name()
            );
            assert!(
                counts_differ * 100 <= surfaces,
                "{name}: {counts_differ} of {surfaces}"
            );
            assert!(
                mismatch * 20 <= surfaces,
                "{name}: {mismatch} of {surfaces}"
            );
            // A point resampled differently moves the sum by about its own estimate, one
            // point's share of the total: the sum stays within half a point's share.
            assert!(
                sum_rel <= 0.5 / surfaces as f64,
                "{name}: sum over points {sum_rel} ({surfaces} points)"
            );
            if source == CandidateSource::Env {
                assert!(worst <= 1e-3, "{name}: {worst}");
            }
        }
    }
}

/// The rows of an `evaluate` CSV as (header → value) maps.
fn csv_rows(dir: &std::path::Path) -> Vec<std::collections::HashMap<String, String>> {
    let csv = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|e| e == "csv"))
        .expect("a CSV is written");
    let text = std::fs::read_to_string(csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
    lines
        .map(|l| {
            header
                .iter()
                .cloned()
                .zip(l.split(',').map(String::from))
                .collect()
        })
        .collect()
}

#[test]
fn evaluate_on_the_gpu_matches_the_cpu_and_names_methods_without_a_kernel() {
    let Some(_) = context() else { return };
    let dir = tempfile::tempdir().unwrap();
    let evaluate = |device: &str, methods: &str, out: &str| {
        let out = dir.path().join(out);
        let o = dynibl(
            &[
                "evaluate",
                "--sequence",
                "sun-slow",
                "--env-size",
                "128x64",
                "--frames",
                "0-2",
                "--size",
                "24x24",
                "--spp",
                "4",
                "--reference-spp",
                "256",
                "--seeds",
                "6",
                "--no-equal-time",
                "--methods",
                methods,
                "--device",
                device,
                "--env-sampler",
                "binary",
                "-o",
                out.to_str().unwrap(),
            ],
            &[],
        );
        (o, out)
    };
    // The same methods (the particle filter among them) on both devices, the CPU sampling the
    // environment with the GPU's
    // binary-search tables: the same random numbers give the same samples (the parity tests
    // above bound the differences per point), so the error against the reference agrees to
    // 2 % in RMSE and the traced rays to 0.5 %, where independent runs of 6 seeds differ by
    // 10-30 % in RMSE (a sun in the sky). A kernel that ignored the seed or the frame, or
    // dropped or doubled samples, fails.
    let (cpu, cpu_dir) = evaluate("cpu", "env,mis,bir,pf", "cpu");

    assert!(
        cpu.status.success(),
        "{}",
        String::from_utf8_lossy(&cpu.stderr)
    );
    let (gpu, gpu_dir) = evaluate("gpu", "env,mis,bir,pf", "gpu");
    let stderr = String::from_utf8_lossy(&gpu.stderr);
    assert!(gpu.status.success(), "{stderr}");
    assert!(stderr.contains("evaluating on"), "{stderr}");
    let (cpu_rows, gpu_rows) = (csv_rows(&cpu_dir), csv_rows(&gpu_dir));
    assert_eq!(cpu_rows.len(), 4);
    assert_eq!(gpu_rows.len(), 4);
    for (c, g) in cpu_rows.iter().zip(&gpu_rows) {
        assert_eq!(c["method"], g["method"]);
        let num = |r: &std::collections::HashMap<String, String>, k: &str| -> f64 {
            r[k].parse().unwrap()
        };
        let ratio = num(g, "rmse") / num(c, "rmse");
        eprintln!(
            "{}: RMSE GPU {:.4e} CPU {:.4e} (ratio {ratio:.3}); rays/pt GPU {} CPU {}; ms/frame GPU {} CPU {}",
            c["method"],
            num(g, "rmse"),
            num(c, "rmse"),
            g["rays_per_point"],
            c["rays_per_point"],
            g["ms_per_frame"],
            c["ms_per_frame"]
        );
        assert!((ratio - 1.0).abs() < 0.02, "{}: {ratio}", c["method"]);
        let rays = num(g, "rays_per_point") / num(c, "rays_per_point");
        assert!(
            (rays - 1.0).abs() < 5e-3,
            "{}: rays ratio {rays}",
            c["method"]
        );
        assert!(num(g, "ms_per_frame") > 0.0);
    }
    // A method without a GPU kernel: an error naming it under `gpu`, before any work; one line
    // and the CPU under `auto`.
    let (o, _) = evaluate("gpu", "mis,restir", "gpu-restir");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{stderr}");
    let errors: Vec<&str> = stderr.lines().filter(|l| l.contains("error")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    assert!(
        errors[0].contains("--method restir has no GPU kernel"),
        "{stderr}"
    );
    let (o, out) = evaluate("auto", "mis,restir", "auto-restir");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    let notes: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("--device auto"))
        .collect();
    assert_eq!(notes.len(), 1, "{stderr}");
    assert!(
        notes[0].contains("--method restir") && notes[0].contains("on the CPU"),
        "{stderr}"
    );
    assert!(stderr.contains("evaluating on"), "{stderr}");
    assert_eq!(csv_rows(&out).len(), 2);
}

/// The bits of every pixel of an image.

#[test]
fn persistent_double_buffers_render_the_images_of_fresh_buffers_bit_for_bit() {
    let Some(ctx) = context() else { return };
    // One estimator over seven frames of a moving sky, whose size changes at frame 4 and back
    // at frame 6 (both sets of buffers are re-created, then reused): each frame's image is, bit
    // for bit, the image of an estimator built for that frame alone, whose buffers are all new.
    // A set bound to the previous frame's environment, a stale parameter block or a bind group
    // left over a re-created buffer would change the image.
    let scene = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some((32, 24)),
            ..Default::default()
        },
    )
    .unwrap();
    let sizes = [
        (128, 64),
        (128, 64),
        (128, 64),
        (128, 64),
        (64, 32),
        (64, 32),
        (128, 64),
    ];
    let frames: Vec<(EnvFrame, EnvDistribution)> = sizes
        .iter()
        .enumerate()
        .map(|(k, &(w, h))| sky(w, h, 3 * k))
        .collect();
    for method in [Method::Mis, Method::Bir(CandidateSource::Both)] {
        let config = EstimatorConfig {
            spp: 4,
            candidates: 16,
            seed: 7,
            ..Default::default()
        };
        let mut persistent = GpuPerFrame::new(ctx, method, config, &scene, 2).unwrap();
        for (k, (env, dist)) in frames.iter().enumerate() {
            let input = FrameInput {
                env,
                distribution: dist,
                position: k as u32,
            };
            let (image, stats) = persistent.render(ctx, &input).unwrap();
            let mut fresh = GpuPerFrame::new(ctx, method, config, &scene, 2).unwrap();
            let (expected, expected_stats) = fresh.render(ctx, &input).unwrap();
            assert!(stats.shadow_rays > 0);
            assert_eq!(
                stats.shadow_rays, expected_stats.shadow_rays,
                "{method:?} frame {k}"
            );
            assert!(
                pixel_bits(&image) == pixel_bits(&expected),
                "{method:?} frame {k}: the persistent buffers' image differs"
            );
            if k > 0 {
                assert_ne!(
                    pixel_bits(&image),
                    pixel_bits(&persistent_first(ctx, method, config, &scene, &frames)),
                    "{method:?} frame {k} repeats frame 0"
                );
            }
        }
    }
}

/// Frame 0's image by a fresh estimator (frames must differ from it, or the comparison above
/// would pass with a stuck environment).
fn persistent_first(
    ctx: &GpuContext,
    method: Method,
    config: EstimatorConfig,
    scene: &Scene,
    frames: &[(EnvFrame, EnvDistribution)],
) -> dynibl::frame::RenderedFrame {
    let mut gpu = GpuPerFrame::new(ctx, method, config, scene, 2).unwrap();
    let input = FrameInput {
        env: &frames[0].0,
        distribution: &frames[0].1,
        position: 0,
    };
    gpu.render(ctx, &input).unwrap().0
}

#[test]
fn tiles_beyond_the_limits_give_the_images_of_one_tile_bit_for_bit() {
    let Some(ctx) = context() else { return };
    // A 64×64 image split into tiles of at most 1000 points (960, whole workgroups): 5 tiles
    // of primary hits, per-frame estimates and probe records, each its own dispatch over its
    // own buffers. The shading points, the images of mis and BIR and mis's samples are bit for
    // bit those of one tile; a tile whose random numbers were keyed by its local index, a
    // misplaced tile or a short last one would differ.
    let tiled = GpuContext::new().unwrap().with_max_points_per_tile(1000);
    let scene = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some((64, 64)),
            ..Default::default()
        },
    )
    .unwrap();
    let one = GpuPoints::trace(ctx, &GpuScene::new(ctx, &scene), &scene, 1).unwrap();
    let many = GpuPoints::trace(&tiled, &GpuScene::new(&tiled, &scene), &scene, 1).unwrap();
    assert_eq!(one.tiles.len(), 1);
    assert_eq!(many.tiles.len(), 5);
    assert_eq!(many.tiles[4].start, 4 * 960);
    assert_eq!(many.tiles[4].count, 4096 - 4 * 960);
    let bytes = |p: &GpuPoints| bytemuck::cast_slice::<_, u8>(&p.points).to_vec();
    assert!(bytes(&one) == bytes(&many), "tiled primary hits differ");
    let (env, dist) = sky(128, 64, 2);
    let input = FrameInput {
        env: &env,
        distribution: &dist,
        position: 5,
    };
    let config = EstimatorConfig {
        spp: 4,
        candidates: 16,
        seed: 11,
        ..Default::default()
    };
    for method in [Method::Mis, Method::Bir(CandidateSource::Both)] {
        let mut a = GpuPerFrame::new(ctx, method, config, &scene, 1).unwrap();
        let mut b = GpuPerFrame::new(&tiled, method, config, &scene, 1).unwrap();
        assert_eq!(b.points().tiles.len(), 5);
        let (ia, sa) = a.render(ctx, &input).unwrap();
        let (ib, sb) = b.render(&tiled, &input).unwrap();
        assert_eq!(sa.shadow_rays, sb.shadow_rays);
        assert!(
            pixel_bits(&ia) == pixel_bits(&ib),
            "{method:?}: tiled image differs"
        );
        if method == Method::Mis {
            let ra = a.probe(ctx, &input).unwrap();
            let rb = b.probe(&tiled, &input).unwrap();
            assert_eq!(ra.len(), 4096 * 4);
            assert!(
                bytemuck::cast_slice::<_, u8>(&ra) == bytemuck::cast_slice::<_, u8>(&rb),
                "tiled probe records differ"
            );
        }
    }
}

#[test]
fn kernel_times_come_from_timestamps_or_the_host_clock() {
    let Some(ctx) = context() else { return };
    // Each frame's kernel time is positive and within the wall time of the render call that
    // ran it (the passes run between its submission and its read-back), by timestamp queries
    // where the device has them and by the host's clock per submit otherwise (forced here on a
    // second context), and it reaches the pipeline's counters through the frame's stats.
    let scene = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some((48, 32)),
            ..Default::default()
        },
    )
    .unwrap();
    let (env, dist) = sky(128, 64, 1);
    let input = FrameInput {
        env: &env,
        distribution: &dist,
        position: 0,
    };
    let host = GpuContext::new().unwrap().without_timestamps();
    let expected = if ctx.has_timestamps() {
        KernelClock::Timestamps
    } else {
        KernelClock::HostSubmit
    };
    for (ctx, clock) in [(ctx, expected), (&host, KernelClock::HostSubmit)] {
        let mut gpu = GpuPerFrame::new(ctx, Method::Mis, mis_config(8, 1), &scene, 1).unwrap();
        for _ in 0..2 {
            let t = std::time::Instant::now();
            let (_, stats) = gpu.render(ctx, &input).unwrap();
            let wall = t.elapsed().as_nanos() as u64;
            assert_eq!(stats.kernel_clock, Some(clock));
            assert_eq!(gpu.kernel_time(), (stats.kernel_ns, clock));
            assert!(
                stats.kernel_ns > 0 && stats.kernel_ns <= wall,
                "{clock:?}: kernel {} ns, call {wall} ns",
                stats.kernel_ns
            );
        }
    }
}

#[test]
fn evaluate_device_flag_without_an_adapter() {
    // As `render` (device_flag_without_an_adapter): no adapter under WGPU_BACKEND=gl. `gpu` is
    // one error line, before the reference is rendered; `auto` says so in one line and
    // evaluates on the CPU.
    let dir = tempfile::tempdir().unwrap();
    let run = |device: &str| {
        let out = dir.path().join(device);
        dynibl(
            &[
                "evaluate",
                "--env-size",
                "64x32",
                "--frames",
                "0-1",
                "--size",
                "8x8",
                "--spp",
                "2",
                "--reference-spp",
                "16",
                "--seeds",
                "2",
                "--no-equal-time",
                "--methods",
                "mis",
                "--device",
                device,
                "-o",
                out.to_str().unwrap(),
            ],
            &[("WGPU_BACKEND", "gl")],
        )
    };
    let out = run("gpu");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let errors: Vec<&str> = stderr.lines().filter(|l| l.contains("error")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    assert!(errors[0].contains("no GPU adapter"), "{stderr}");
    assert!(!stderr.contains("reference"), "{stderr}");
    let out = run("auto");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let notes: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("--device auto"))
        .collect();
    assert_eq!(notes.len(), 1, "{stderr}");
    assert!(notes[0].contains("evaluating on the CPU"), "{stderr}");
    assert!(stderr.contains("reference"), "{stderr}");
}

#[test]
fn tiles_fit_the_adapters_limits_and_cover_every_point() {
    let Some(ctx) = context() else { return };
    // Whatever the adapter's limits: a tile's largest buffer fits one storage binding and one
    // buffer, it is whole workgroups and a 1-D dispatch (at most 65 535 groups on lavapipe), and
    // the tiles of a 1920×1080 image cover its points once, in order. On lavapipe (128 MiB per
    // binding) that image's 144-byte points need three tiles.
    let limits = ctx.device().limits();
    let binding = limits
        .max_storage_buffer_binding_size
        .min(limits.max_buffer_size);
    let groups = u64::from(limits.max_compute_workgroups_per_dimension);
    for bytes in [1u64, 32, 144, 48 * 16] {
        let n = u64::from(ctx.points_per_tile(bytes));
        assert!(n * bytes <= binding, "{bytes} B/point: {n} points");
        assert_eq!(n % 64, 0);
        assert!(n / 64 <= groups);
    }
    let count = 1920 * 1080;
    let tiles = ctx.tiles(count, 144);
    let mut next = 0u32;
    for &(start, n) in &tiles {
        assert_eq!(start, next);
        assert!(n > 0 && n <= ctx.points_per_tile(144));
        next += n;
    }
    assert_eq!(next as usize, count);
    eprintln!(
        "{} B per binding and buffer, {groups} groups per dimension: 1920x1080 in {} tile(s) of up to {} points",
        binding,
        tiles.len(),
        ctx.points_per_tile(144)
    );
    if binding == 128 << 20 {
        assert_eq!(tiles.len(), 3);
    }
    assert_eq!(ctx.tiles(0, 144), vec![(0, 0)]);
}

#[test]
fn evaluate_on_the_gpu_holds_the_filter_at_its_particle_limit() {
    let Some(_) = context() else { return };
    // At equal rays with MIS at 40 spp the filter would need more particles than the GPU
    // filter's 64: `evaluate --device gpu` reports it at 64 (fewer rays per point, as the table
    // shows) instead of failing the whole evaluation.
    let dir = tempfile::tempdir().unwrap();
    let out = dynibl(
        &[
            "evaluate",
            "--device",
            "gpu",
            "--sequence",
            "sun-slow",
            "--frames",
            "0-2",
            "--size",
            "24x24",
            "--env-size",
            "256x128",
            "--seeds",
            "1",
            "--spp",
            "40",
            "--reference-spp",
            "64",
            "--methods",
            "mis,pf",
            "--no-equal-time",
            "-o",
            dir.path().to_str().unwrap(),
        ],
        &[],
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let pf = stdout
        .lines()
        .find(|l| l.starts_with("pf "))
        .unwrap_or_else(|| panic!("no pf row: {stdout}"));
    let cols: Vec<&str> = pf.split_whitespace().collect();
    assert_eq!(cols[2], "64", "{pf}");
    let (pf_rays, mis_rays): (f64, f64) = (
        cols[4].parse().unwrap(),
        stdout
            .lines()
            .find(|l| l.starts_with("mis "))
            .unwrap()
            .split_whitespace()
            .nth(4)
            .unwrap()
            .parse()
            .unwrap(),
    );
    assert!(pf_rays < mis_rays, "{stdout}");
}
