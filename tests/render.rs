//! Estimator tests against analytic answers: white furnace, GGX energy, an analytic occlusion,
//! agreement between estimators on a map with a small bright sun, and unbiasedness over seeds.

use dynibl::brdf::{Brdf, Material, ShadingBasis};
use dynibl::estimator::bir::{self, CandidateSource};
use dynibl::estimator::per_frame::PerFrame;
use dynibl::estimator::{
    Estimator, EstimatorConfig, FrameInput, LightSampler, Method, PointEstimate, ShadingPoint,
    ShadingPoints, SurfacePoint, per_frame,
};
use dynibl::frame::EnvFrame;
use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions};
use dynibl::scene::bvh::Bvh;
use dynibl::scene::mesh::TriangleMesh;
use dynibl::scene::{LoadOptions, Scene};
use dynibl::tile::Region;
use glam::{Vec2, Vec3};

mod common;

use common::sun_map;

/// Every estimator, as (name, closure estimating one point with a given seed).
#[derive(Clone, Copy, Debug)]
enum Which {
    Env,
    Brdf,
    Mis,
    Bir(CandidateSource),
}

const ALL: [Which; 6] = [
    Which::Env,
    Which::Brdf,
    Which::Mis,
    Which::Bir(CandidateSource::Env),
    Which::Bir(CandidateSource::Brdf),
    Which::Bir(CandidateSource::Both),
];

fn estimate(
    which: Which,
    p: &SurfacePoint,
    bvh: &Bvh,
    input: &FrameInput<'_>,
    spp: u32,
    seed: u32,
) -> PointEstimate {
    let config = EstimatorConfig {
        spp,
        candidates: 4 * spp,
        seed,
        ..EstimatorConfig::default()
    };
    match which {
        Which::Env => per_frame::estimate_point(p, bvh, input, &config, (0, 1), (spp, 0)),
        Which::Brdf => per_frame::estimate_point(p, bvh, input, &config, (0, 1), (0, spp)),
        Which::Mis => {
            per_frame::estimate_point(p, bvh, input, &config, (0, 1), (spp.div_ceil(2), spp / 2))
        }
        Which::Bir(source) => {
            bir::estimate_point(source, p, bvh, input, &config, 0, &mut Vec::new())
        }
    }
}

/// Mean and standard error of the luminance-free green channel over `runs` seeds.
fn mean_and_error(
    which: Which,
    p: &SurfacePoint,
    bvh: &Bvh,
    input: &FrameInput<'_>,
    spp: u32,
    runs: u32,
) -> (Vec3, Vec3) {
    let (mean, var) = mean_and_variance(runs, |seed| {
        estimate(which, p, bvh, input, spp, seed).radiance
    });
    (mean, (var / runs as f32).powf(0.5))
}

/// The mean of `sample(k)` over `k = 0..n` and its unbiased sample variance, per channel.
fn mean_and_variance(n: u32, mut sample: impl FnMut(u32) -> Vec3) -> (Vec3, Vec3) {
    let (mut sum, mut sum2) = (Vec3::ZERO, Vec3::ZERO);
    for k in 0..n {
        let v = sample(k);
        sum += v;
        sum2 += v * v;
    }
    let n = n as f32;
    let mean = sum / n;
    let var = (sum2 / n - mean * mean).max(Vec3::ZERO) * (n / (n - 1.0));
    (mean, var)
}

fn empty_bvh() -> Bvh {
    Bvh::new(TriangleMesh::new())
}

fn assert_within(label: &str, mean: Vec3, err: Vec3, expected: Vec3, k: f32) {
    for c in 0..3 {
        let tol = k * err[c] + 1e-4 * expected[c].abs().max(1e-3);
        assert!(
            (mean[c] - expected[c]).abs() <= tol,
            "{label}: channel {c}: mean {} vs expected {} (±{tol}, σ = {})",
            mean[c],
            expected[c],
            err[c]
        );
    }
}

#[test]
fn white_furnace_lambert_gives_the_albedo() {
    let env = EnvFrame::constant(64, 32, Vec3::ONE);
    let dist = EnvDistribution::new(&env);
    let input = FrameInput {
        env: &env,
        distribution: &dist,
        position: 0,
    };
    let albedo = Vec3::new(0.8, 0.5, 0.2);
    let bvh = empty_bvh();
    for normal in [Vec3::Y, Vec3::new(0.3, 0.2, -0.9).normalize()] {
        let p = SurfacePoint::new(
            Vec3::ZERO,
            normal,
            normal + Vec3::X * 0.5,
            Material::lambert(albedo),
        );
        for which in ALL {
            let (mean, err) = mean_and_error(which, &p, &bvh, &input, 8, 4000);
            assert_within(&format!("{which:?} n={normal}"), mean, err, albedo, 4.5);
        }
    }
}

#[test]
fn ggx_with_unit_fresnel_conserves_energy_up_to_single_scattering_loss() {
    // Under L = 1 the estimate is the directional albedo ∫ f cos dω, which for F0 = 1 is the
    // fraction of light the microfacets reflect in one bounce: 1 at α → 0, falling with
    // roughness. Compare every estimator with a fine quadrature of the BRDF itself.
    let env = EnvFrame::constant(64, 32, Vec3::ONE);
    let dist = EnvDistribution::new(&env);
    let input = FrameInput {
        env: &env,
        distribution: &dist,
        position: 0,
    };
    let bvh = empty_bvh();
    // Single-scattering albedos of GGX with separable Smith G1·G1 at cos θo = 0.8, from an
    // independent 400×400 midpoint quadrature of D·G/(4 cos θo) (α = roughness²).
    let known = [(0.2f32, 0.99778f32), (0.5, 0.89703), (1.0, 0.34095)];
    for (roughness, known_albedo) in known {
        let m = Material::metal(Vec3::ONE, roughness);
        let wo_local = Vec3::new(0.6, 0.0, 0.8);
        let albedo = quadrature_albedo(&m, wo_local);
        assert!(
            albedo <= 1.0 + 1e-3,
            "roughness {roughness}: albedo {albedo} gains energy"
        );
        assert!(
            (albedo - known_albedo).abs() < 0.005,
            "roughness {roughness}: albedo {albedo}, expected {known_albedo}"
        );
        let p = SurfacePoint {
            origin: Vec3::ZERO,
            geometric_normal: Vec3::Z,
            basis: ShadingBasis::new(Vec3::Z),
            wo: wo_local,
            material: m,
        };
        for which in ALL {
            let (mean, err) = mean_and_error(which, &p, &bvh, &input, 8, 3000);
            assert_within(
                &format!("{which:?} roughness {roughness}"),
                mean,
                err,
                Vec3::splat(albedo),
                4.5,
            );
        }
    }
}

/// ∫ f(wo, wi) cos θi dωi by the midpoint rule in (φ, cos θ), green channel.
fn quadrature_albedo(m: &Material, wo: Vec3) -> f32 {
    let (nphi, nmu) = (720, 720);
    let mut sum = 0.0f64;
    for a in 0..nphi {
        let phi = (a as f32 + 0.5) / nphi as f32 * std::f32::consts::TAU;
        for b in 0..nmu {
            let mu = (b as f32 + 0.5) / nmu as f32;
            let s = (1.0 - mu * mu).sqrt();
            let wi = Vec3::new(s * phi.cos(), s * phi.sin(), mu);
            sum += (m.eval(wo, wi).y * mu) as f64;
        }
    }
    (sum * std::f64::consts::TAU / (nphi * nmu) as f64) as f32
}

/// A UV sphere of `radius` about `centre`, finely tessellated so its silhouette is round.
fn sphere_mesh(centre: Vec3, radius: f32) -> TriangleMesh {
    common::sphere_mesh(centre, radius, 128, 256)
}

#[test]
fn analytic_occlusion_by_a_sphere_above_a_plane() {
    // A point on a plane (normal +Y) under a sphere of radius r centred at height h: the sphere
    // hides the cone of half-angle α = asin(r/h) about the normal, whose cosine-weighted solid
    // angle is π sin²α. Under L = 1 a Lambertian point of albedo a then reflects a (1 − r²/h²).
    let (r, h) = (1.0f32, 2.0f32);
    let bvh = Bvh::new(sphere_mesh(Vec3::new(0.0, h, 0.0), r));
    let env = EnvFrame::constant(64, 32, Vec3::ONE);
    let dist = EnvDistribution::new(&env);
    let input = FrameInput {
        env: &env,
        distribution: &dist,
        position: 0,
    };
    let a = 0.7;
    // The tessellated sphere is slightly smaller than the true one: its silhouette radius
    // lies between r·cos(π/nv) and r, so the expected value has that much slack.
    let expected = a * (1.0 - r * r / (h * h));
    let p = SurfacePoint::new(
        Vec3::ZERO,
        Vec3::Y,
        Vec3::new(1.0, 1.0, 0.0),
        Material::lambert(Vec3::splat(a)),
    );
    for which in ALL {
        let (mean, err) = mean_and_error(which, &p, &bvh, &input, 8, 3000);
        assert_within(&format!("{which:?}"), mean, err, Vec3::splat(expected), 4.5);
    }
}

#[test]
fn estimators_agree_and_are_unbiased_under_a_small_bright_sun() {
    let env = sun_map(Vec2::new(0.3, 0.3), true);
    let dist = EnvDistribution::new(&env);
    let input = FrameInput {
        env: &env,
        distribution: &dist,
        position: 0,
    };
    // A glossy dielectric and a diffuse point, each under a sphere that shadows part of the sky.
    let bvh = Bvh::new(sphere_mesh(Vec3::new(1.5, 1.2, 1.5), 0.8));
    let points = [
        SurfacePoint::new(
            Vec3::ZERO,
            Vec3::Y,
            Vec3::new(-0.5, 1.0, 0.3),
            Material::dielectric(Vec3::new(0.8, 0.4, 0.2), 0.4),
        ),
        SurfacePoint::new(
            Vec3::ZERO,
            Vec3::Y,
            Vec3::new(0.2, 1.0, -0.4),
            Material::lambert(Vec3::splat(0.6)),
        ),
    ];
    for p in &points {
        // Reference: MIS at a high budget over many seeds.
        let (reference, ref_err) = mean_and_error(Which::Mis, p, &bvh, &input, 256, 400);
        for which in ALL {
            let (mean, err) = mean_and_error(which, p, &bvh, &input, 16, 4000);
            let combined = (err * err + ref_err * ref_err).powf(0.5);
            assert_within(&format!("{which:?}"), mean, combined, reference, 5.0);
        }
    }
}

#[test]
fn sobol_nets_are_unbiased_and_cut_the_noise_on_a_real_hdri() {
    // One 16-point "pixel" (the same surface point 16 times, keys 0..16 of a 16-per-pixel
    // image) under `sunset.exr`, MIS at 4 samples per point: over 6000 seeds the pixel mean with
    // the pixel's Sobol' nets must match a 256-spp independent reference (2000 seeds) within
    // 5 combined standard errors — a test that sees a bias of 5σ relative to the mean, which is
    // asserted below 1% — and its variance must be at most half the independent samples'.
    let env = common::spinning_hdri("sunset.exr", 0.0, 1).remove(0);
    // Binary search: the monotone map that keeps a net stratified.
    let dist = EnvDistribution::new(&env);
    let input = FrameInput {
        env: &env,
        distribution: &dist,
        position: 0,
    };
    let bvh = Bvh::new(sphere_mesh(Vec3::new(0.6, 1.0, 0.4), 0.7));
    let points = [
        SurfacePoint::new(
            Vec3::ZERO,
            Vec3::Y,
            Vec3::new(0.2, 1.0, -0.4),
            Material::lambert(Vec3::splat(0.8)),
        ),
        SurfacePoint::new(
            Vec3::new(-0.5, 0.0, 0.2),
            Vec3::Y,
            Vec3::new(-0.5, 1.0, 0.3),
            Material::dielectric(Vec3::new(0.8, 0.4, 0.2), 0.4),
        ),
    ];
    const PER_PIXEL: u32 = 16;
    const SEEDS: u32 = 6000;
    let luminance = |v: Vec3| v.dot(Vec3::new(0.2126, 0.7152, 0.0722));
    for (n, p) in points.iter().enumerate() {
        let (reference, ref_err) = mean_and_error(Which::Mis, p, &bvh, &input, 256, 2000);
        let mut stats = Vec::new();
        for sampler in [LightSampler::Independent, LightSampler::Sobol] {
            let (mean, var) = mean_and_variance(SEEDS, |seed| {
                let config = EstimatorConfig {
                    spp: 4,
                    seed: 1000 + seed,
                    sampler,
                    ..EstimatorConfig::default()
                };
                (0..PER_PIXEL)
                    .map(|k| {
                        per_frame::estimate_point(p, &bvh, &input, &config, (k, PER_PIXEL), (2, 2))
                            .radiance
                    })
                    .sum::<Vec3>()
                    / PER_PIXEL as f32
            });
            let err = (var / SEEDS as f32).powf(0.5);
            let combined = (err * err + ref_err * ref_err).powf(0.5);
            let resolution = 5.0 * luminance(combined) / luminance(reference);
            eprintln!(
                "point {n} {sampler:?}: mean {mean:?} vs reference {reference:?}, variance {:.3e}, \
                 detectable bias {:.2}%",
                luminance(var),
                100.0 * resolution
            );
            assert!(resolution < 0.01, "point {n}: the test cannot see 1%");
            assert_within(&format!("{sampler:?}"), mean, combined, reference, 5.0);
            stats.push(luminance(var));
        }
        assert!(
            stats[1] <= 0.5 * stats[0],
            "point {n}: Sobol' variance {} against independent {}",
            stats[1],
            stats[0]
        );
    }
}

#[test]
fn cosine_tables_are_unbiased_and_cut_the_noise_on_a_real_hdri() {
    // `--env-cosine` under `sunset.exr`, with a sphere shadowing part of the sky: env (64
    // samples) and MIS (32 + 32) from the cosine-bounded tables, over 8000 seeds each, must
    // match a 256-spp MIS reference from the plain distribution (4000 seeds) within 5
    // combined standard errors — the bias that resolution sees is printed and asserted under
    // 1% of the mean — and at a diffuse point env sampling's variance must be at most a third
    // of the plain distribution's.
    let env = common::spinning_hdri("sunset.exr", 0.0, 1).remove(0);
    let plain = EnvDistribution::new(&env);
    let cosine = EnvDistribution::with_options(
        &env,
        EnvDistributionOptions {
            cosine: true,
            ..Default::default()
        },
    );
    let input = |distribution| FrameInput {
        env: &env,
        distribution,
        position: 0,
    };
    let bvh = Bvh::new(sphere_mesh(Vec3::new(0.6, 1.0, 0.4), 0.7));
    let points = [
        // Level and diffuse, in the sphere's penumbra for part of the sky.
        (
            SurfacePoint::new(
                Vec3::ZERO,
                Vec3::Y,
                Vec3::new(0.2, 1.0, -0.4),
                Material::lambert(Vec3::splat(0.8)),
            ),
            true,
        ),
        // Tilted and diffuse: a normal away from the cells' centres.
        (
            SurfacePoint::new(
                Vec3::new(-0.4, 0.3, 0.1),
                Vec3::new(-0.7, 0.5, 0.3),
                Vec3::new(-0.5, 1.0, 0.6),
                Material::lambert(Vec3::new(0.7, 0.5, 0.3)),
            ),
            true,
        ),
        // Glossy: the bound helps less, but the estimate must stay unbiased.
        (
            SurfacePoint::new(
                Vec3::new(-0.5, 0.0, 0.2),
                Vec3::Y,
                Vec3::new(-0.5, 1.0, 0.3),
                Material::dielectric(Vec3::new(0.8, 0.4, 0.2), 0.4),
            ),
            false,
        ),
    ];
    const SEEDS: u32 = 8000;
    let luminance = |v: Vec3| v.dot(Vec3::new(0.2126, 0.7152, 0.0722));
    let run = |p: &SurfacePoint, input: &FrameInput<'_>, split: (u32, u32)| {
        mean_and_variance(SEEDS, |seed| {
            let config = EstimatorConfig {
                spp: split.0 + split.1,
                seed: 5000 + seed,
                ..EstimatorConfig::default()
            };
            per_frame::estimate_point(p, &bvh, input, &config, (0, 1), split).radiance
        })
    };
    for (n, (p, diffuse)) in points.iter().enumerate() {
        let (reference, ref_err) = mean_and_error(Which::Mis, p, &bvh, &input(&plain), 256, 4000);
        let (_, plain_var) = run(p, &input(&plain), (64, 0));
        for (label, split) in [("env", (64, 0)), ("mis", (32, 32))] {
            let (mean, var) = run(p, &input(&cosine), split);
            let err = (var / SEEDS as f32).powf(0.5);
            let combined = (err * err + ref_err * ref_err).powf(0.5);
            let resolution = 5.0 * luminance(combined) / luminance(reference);
            eprintln!(
                "point {n} cosine {label}: mean {mean:?} vs reference {reference:?}, variance \
                 {:.3e} (plain env {:.3e}), detectable bias {:.2}%",
                luminance(var),
                luminance(plain_var),
                100.0 * resolution
            );
            assert!(resolution < 0.01, "point {n}: the test cannot see 1%");
            assert_within(
                &format!("point {n} cosine {label}"),
                mean,
                combined,
                reference,
                5.0,
            );
            if *diffuse && label == "env" {
                assert!(
                    luminance(var) <= luminance(plain_var) / 3.0,
                    "point {n}: cosine variance {} against plain {}",
                    luminance(var),
                    luminance(plain_var)
                );
            }
        }
    }
}

#[test]
fn a_level_lambertian_point_estimates_only_the_blocked_light() {
    // With `--env-cosine`, env sampling at a Lambertian point whose normal is ±Y starts from
    // the exact unshadowed integral and subtracts the samples that are blocked. Nothing
    // blocked: every seed gives the same value, the furnace's albedo under a constant sky and
    // the plain distribution's 256-spp MIS reference under sunset.exr; a sphere overhead: it
    // agrees with that reference within 5 standard errors, the bias it can see printed and
    // asserted under 1%.
    let options = EnvDistributionOptions {
        cosine: true,
        ..Default::default()
    };
    const SEEDS: u32 = 8000;
    // The mean and variance over the seeds (64 samples each), and the spread (largest less smallest) of the
    // values, which is exactly zero where every seed gives the same value.
    let run = |p: &SurfacePoint, bvh: &Bvh, input: &FrameInput<'_>| {
        let (mut lo, mut hi) = (Vec3::INFINITY, Vec3::NEG_INFINITY);
        let (mean, var) = mean_and_variance(SEEDS, |seed| {
            let config = EstimatorConfig {
                spp: 64,
                seed: 77 + seed,
                ..EstimatorConfig::default()
            };
            let v = per_frame::estimate_point(p, bvh, input, &config, (0, 1), (64, 0)).radiance;
            (lo, hi) = (lo.min(v), hi.max(v));
            v
        });
        (mean, var, hi - lo)
    };
    let floor = |n: Vec3| {
        SurfacePoint::new(
            Vec3::ZERO,
            n,
            Vec3::new(0.3, n.y, 0.2),
            Material::lambert(Vec3::new(0.5, 0.6, 0.7)),
        )
    };
    let sky = EnvFrame::constant(64, 32, Vec3::ONE);
    let sky_dist = EnvDistribution::with_options(&sky, options);
    let sky_input = FrameInput {
        env: &sky,
        distribution: &sky_dist,
        position: 0,
    };
    for n in [Vec3::Y, Vec3::NEG_Y] {
        let (mean, _, spread) = run(&floor(n), &empty_bvh(), &sky_input);
        assert_eq!(spread, Vec3::ZERO, "{n}");
        // (The mean of 8000 equal f32 values rounds by about 1e-5.)
        assert!(
            (mean - Vec3::new(0.5, 0.6, 0.7)).abs().max_element() < 1e-4,
            "{n}: {mean}"
        );
    }
    let env = common::spinning_hdri("sunset.exr", 0.0, 1).remove(0);
    let plain = EnvDistribution::new(&env);
    let cosine = EnvDistribution::with_options(&env, options);
    let input = |distribution| FrameInput {
        env: &env,
        distribution,
        position: 0,
    };
    let luminance = |v: Vec3| v.dot(Vec3::new(0.2126, 0.7152, 0.0722));
    let open = empty_bvh();
    let covered = Bvh::new(sphere_mesh(Vec3::new(0.2, 1.2, -0.3), 0.8));
    let p = floor(Vec3::Y);
    for (label, bvh) in [("open", &open), ("under a sphere", &covered)] {
        let (reference, ref_err) = mean_and_error(Which::Mis, &p, bvh, &input(&plain), 256, 4000);
        let (mean, var, spread) = run(&p, bvh, &input(&cosine));
        let err = (var / SEEDS as f32).powf(0.5);
        let combined = (err * err + ref_err * ref_err).powf(0.5);
        let resolution = 5.0 * luminance(combined) / luminance(reference);
        eprintln!(
            "level point {label}: {mean:?} vs reference {reference:?}, variance {:.3e}, \
             detectable bias {:.2}%",
            luminance(var),
            100.0 * resolution
        );
        assert!(resolution < 0.01, "{label}: the test cannot see 1%");
        assert_within(
            &format!("level point {label}"),
            mean,
            combined,
            reference,
            5.0,
        );
        if bvh.mesh().is_empty() {
            assert_eq!(spread, Vec3::ZERO, "nothing blocked, nothing to estimate");
        } else {
            assert!(luminance(spread) > 0.0);
        }
    }
}

#[test]
fn a_frame_is_its_points_estimated_one_by_one() {
    // `PerFrame::render` draws a pixel's environment samples together across its points; the
    // frame must be, bit for bit, every point estimated alone and averaged per pixel: with and
    // without the cosine-bounded tables, with independent samples and nets, env and MIS, over
    // the whole image and over a region (whose keys are not its indices).
    let scene = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some((24, 16)),
            ..Default::default()
        },
    )
    .unwrap();
    let env = common::spinning_hdri("sunset.exr", 0.0, 1).remove(0);
    const PER_PIXEL: u32 = 3;
    for cosine in [false, true] {
        let dist = EnvDistribution::with_options(
            &env,
            EnvDistributionOptions {
                cosine,
                ..Default::default()
            },
        );
        let input = FrameInput {
            env: &env,
            distribution: &dist,
            position: 3,
        };
        for (method, split) in [(Method::Env, (3, 0)), (Method::Mis, (2, 1))] {
            for sampler in [LightSampler::Independent, LightSampler::Sobol] {
                let config = EstimatorConfig {
                    spp: 3,
                    seed: 7,
                    sampler,
                    ..EstimatorConfig::default()
                };
                for region in [
                    Region::full(24, 16),
                    Region {
                        x0: 5,
                        y0: 3,
                        x1: 17,
                        y1: 11,
                    },
                ] {
                    let points = ShadingPoints::build_region(&scene, PER_PIXEL, region).unwrap();
                    let (frame, _) =
                        PerFrame::new(method, config).render(&points, scene.bvh(), &input);
                    let w = points.width() as usize;
                    let mut surfaces = 0;
                    for (pixel, value) in frame.pixels.iter().enumerate() {
                        let (x, y) = (pixel % w, pixel / w);
                        let mut sum = Vec3::ZERO;
                        for k in 0..PER_PIXEL as usize {
                            sum += match &points.points()[pixel * PER_PIXEL as usize + k] {
                                ShadingPoint::Background(dir) => env.radiance(*dir),
                                ShadingPoint::Surface(p) => {
                                    surfaces += 1;
                                    let key = (points.pixel_key(x, y, k), PER_PIXEL);
                                    per_frame::estimate_point(
                                        p,
                                        scene.bvh(),
                                        &input,
                                        &config,
                                        key,
                                        split,
                                    )
                                    .radiance
                                }
                            };
                        }
                        assert_eq!(
                            *value,
                            sum / PER_PIXEL as f32,
                            "cosine {cosine}, {method:?}, {sampler:?}, region {region}, pixel ({x}, {y})"
                        );
                    }
                    assert!(surfaces > 0);
                }
            }
        }
    }
}
