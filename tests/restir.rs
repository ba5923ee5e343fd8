//! Tests of the temporal reservoir estimator (`restir`, `restir-unbiased`): unbiasedness of the
//! unbiased variant over many independent replicas (white furnace; a small sun moving behind
//! an occluder; a sun moving over a black sky), the measured and predicted bias of the biased
//! variant, the history clamp, the gain of temporal reuse over per-frame BIR at equal budget,
//! and the `Estimator` contract (budget, determinism, reinitialisation).
//!
//! Independent replicas are copies of one surface point at different point indices: each has
//! its own random streams and its own reservoirs, so at any frame their estimates are i.i.d.

use dynibl::brdf::Material;
use dynibl::estimator::bir::{self, CandidateSource};
use dynibl::estimator::restir::{Restir, RestirOptions};
use dynibl::estimator::{
    Estimator, FrameInput, Method, PointEstimate, ShadingPoint, ShadingPoints, SurfacePoint,
    per_frame,
};
use dynibl::frame::{EnvFrame, luminance};
use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use dynibl::sampling::latlong;
use dynibl::scene::bvh::Bvh;
use dynibl::scene::mesh::TriangleMesh;
use dynibl::scene::{LoadOptions, Scene};
use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};
use glam::{Vec2, Vec3};

mod common;

use common::{config, sun_map};

/// A UV sphere of `radius` about `centre`.
fn sphere_mesh(centre: Vec3, radius: f32) -> TriangleMesh {
    common::sphere_mesh(centre, radius, 64, 128)
}

/// The frames of a sequence with their distributions.
fn sequence(frames: usize, env_at: impl Fn(usize) -> EnvFrame) -> Vec<(EnvFrame, EnvDistribution)> {
    (0..frames)
        .map(|t| {
            let env = env_at(t);
            let dist = EnvDistribution::new(&env);
            (env, dist)
        })
        .collect()
}

fn input(frames: &[(EnvFrame, EnvDistribution)], t: usize) -> FrameInput<'_> {
    FrameInput {
        env: &frames[t].0,
        distribution: &frames[t].1,
        position: t as u32,
    }
}

/// Mean and standard error of the mean, per channel.
fn mean_and_error(values: impl Iterator<Item = Vec3>) -> (Vec3, Vec3) {
    let (mut n, mut sum, mut sum2) = (0.0f64, [0.0f64; 3], [0.0f64; 3]);
    for v in values {
        n += 1.0;
        for c in 0..3 {
            sum[c] += v[c] as f64;
            sum2[c] += (v[c] as f64) * (v[c] as f64);
        }
    }
    let mut mean = Vec3::ZERO;
    let mut err = Vec3::ZERO;
    for c in 0..3 {
        let m = sum[c] / n;
        let var = (sum2[c] / n - m * m).max(0.0) * n / (n - 1.0);
        mean[c] = m as f32;
        err[c] = (var / n).sqrt() as f32;
    }
    (mean, err)
}

/// The balance-heuristic MIS value at a high budget over many seeds: (mean, standard error).
fn mis_reference(p: &SurfacePoint, bvh: &Bvh, input: &FrameInput<'_>) -> (Vec3, Vec3) {
    mean_and_error((0..400).map(|seed| {
        per_frame::estimate_point(
            p,
            bvh,
            input,
            &config(256, 0, 1000 + seed),
            (0, 1),
            (128, 128),
        )
        .radiance
    }))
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

/// Runs `restir` on `replicas` copies of `p` through every frame, handing `at` each frame's
/// estimates.
fn run(
    restir: &mut Restir,
    p: &SurfacePoint,
    bvh: &Bvh,
    replicas: usize,
    frames: &[(EnvFrame, EnvDistribution)],
    mut at: impl FnMut(usize, &[PointEstimate], &Restir),
) {
    let points = vec![*p; replicas];
    for t in 0..frames.len() {
        let (estimates, stats) = restir.render_surface_points(&points, bvh, &input(frames, t));
        assert_eq!(
            stats.shadow_rays,
            estimates.iter().map(|e| e.shadow_rays as u64).sum::<u64>()
        );
        at(t, &estimates, restir);
    }
}

#[test]
fn both_variants_are_unbiased_in_a_white_furnace() {
    // A constant environment L = 1: a Lambertian point reflects its albedo at every frame.
    let frames = sequence(51, |_| EnvFrame::constant(64, 32, Vec3::ONE));
    let albedo = Vec3::new(0.8, 0.5, 0.2);
    let bvh = Bvh::new(TriangleMesh::new());
    for normal in [Vec3::Y, Vec3::new(0.3, 0.2, -0.9).normalize()] {
        let p = SurfacePoint::new(
            Vec3::ZERO,
            normal,
            normal + Vec3::X * 0.5,
            Material::lambert(albedo),
        );
        for unbiased in [true, false] {
            let mut restir = Restir::new(unbiased, config(2, 8, 7));
            run(&mut restir, &p, &bvh, 2000, &frames, |t, e, _| {
                if [1, 10, 50].contains(&t) {
                    let (mean, err) = mean_and_error(e.iter().map(|e| e.radiance));
                    let label = format!("unbiased={unbiased} n={normal} frame {t}");
                    assert_within(&label, mean, err, albedo, 4.5);
                }
            });
        }
    }
}

#[test]
fn unbiased_variant_matches_mis_under_a_sun_moving_behind_an_occluder() {
    // The sun moves one texel (1.4°) per frame in azimuth at 60° from the zenith and passes
    // behind a sphere (centred at u ≈ 0.375) around frame 25.
    let sun_uv = |t: usize| Vec2::new(0.28 + t as f32 / 256.0, 0.33);
    let frames = sequence(51, |t| sun_map(sun_uv(t), true));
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
    let checked = [1usize, 10, 25, 50];
    for (pi, p) in points.iter().enumerate() {
        let refs: Vec<(Vec3, Vec3)> = checked
            .iter()
            .map(|&t| mis_reference(p, &bvh, &input(&frames, t)))
            .collect();
        // The occluder must matter: the sun is hidden at frame 25 and not at frame 1.
        assert!(
            luminance(refs[2].0) < 0.2 * luminance(refs[0].0),
            "{refs:?}"
        );
        for unbiased in [true, false] {
            let mut restir = Restir::new(unbiased, config(2, 8, 11));
            run(&mut restir, p, &bvh, 2000, &frames, |t, e, _| {
                let Some(i) = checked.iter().position(|&c| c == t) else {
                    return;
                };
                let (mean, err) = mean_and_error(e.iter().map(|e| e.radiance));
                let (reference, ref_err) = refs[i];
                let combined = (err * err + ref_err * ref_err).powf(0.5);
                let rel_bias = (luminance(mean) - luminance(reference)) / luminance(reference);
                println!(
                    "sun over sky, point {pi}, unbiased={unbiased}, frame {t}: relative bias \
                     {:+.4} (σ {:.4})",
                    rel_bias,
                    luminance(combined) / luminance(reference)
                );
                if unbiased {
                    let label = format!("point {pi} frame {t}");
                    assert_within(&label, mean, combined, reference, 5.0);
                }
            });
        }
    }
}

#[test]
fn over_a_black_sky_only_the_biased_variant_darkens_and_by_the_predicted_factor() {
    // The sun jumps 3 texels per frame over black: the previous reservoir's sample is never lit
    // now. The unbiased weights give it m_p = 0 and the estimate stays unbiased; the constant
    // weights of the biased variant scale the current candidates by M/(M+H), where the history
    // H = min(t·M, cap·M) at frame t.
    let sun_uv = |t: usize| Vec2::new(0.1 + 3.0 * t as f32 / 256.0, 0.3);
    let frames = sequence(51, |t| sun_map(sun_uv(t), false));
    let bvh = Bvh::new(TriangleMesh::new());
    let p = SurfacePoint::new(
        Vec3::ZERO,
        Vec3::Y,
        Vec3::new(0.2, 1.0, -0.4),
        Material::dielectric(Vec3::new(0.7, 0.6, 0.5), 0.5),
    );
    let m = 8u32;
    let cap = RestirOptions::default().history_cap;
    let checked = [1usize, 10, 50];
    let refs: Vec<(Vec3, Vec3)> = checked
        .iter()
        .map(|&t| mis_reference(&p, &bvh, &input(&frames, t)))
        .collect();
    for unbiased in [true, false] {
        let mut restir = Restir::new(unbiased, config(2, m, 5));
        run(&mut restir, &p, &bvh, 2000, &frames, |t, e, _| {
            let Some(i) = checked.iter().position(|&c| c == t) else {
                return;
            };
            let (mean, err) = mean_and_error(e.iter().map(|e| e.radiance));
            let (reference, ref_err) = refs[i];
            let history = (t as u32 * m).min(cap * m) as f32;
            let factor = if unbiased {
                1.0
            } else {
                m as f32 / (m as f32 + history)
            };
            println!(
                "sun over black, unbiased={unbiased}, frame {t}: mean/reference {:.4} \
                 (predicted {factor:.4})",
                luminance(mean) / luminance(reference)
            );
            let expected = reference * factor;
            let combined = (err * err + ref_err * ref_err * factor * factor).powf(0.5);
            let label = format!("unbiased={unbiased} frame {t}");
            assert_within(&label, mean, combined, expected, 5.0);
        });
    }
}

#[test]
fn history_is_capped_and_grows_by_the_candidate_count() {
    let frames = sequence(12, |t| {
        sun_map(Vec2::new(0.3 + t as f32 * 0.002, 0.3), true)
    });
    let bvh = Bvh::new(sphere_mesh(Vec3::new(1.5, 1.2, 1.5), 0.8));
    let p = SurfacePoint::new(
        Vec3::ZERO,
        Vec3::Y,
        Vec3::new(0.2, 1.0, -0.4),
        Material::lambert(Vec3::splat(0.6)),
    );
    let (spp, m) = (3u32, 4u32);
    for cap in [0u32, 3, 20] {
        for unbiased in [false, true] {
            let options = RestirOptions {
                history_cap: cap,
                ..Default::default()
            };
            let mut restir = Restir::with_options(unbiased, config(spp, m, 3), options);
            run(&mut restir, &p, &bvh, 64, &frames, |t, e, r| {
                assert_eq!(r.reservoirs().len(), 64 * spp as usize);
                let expected = ((t as u32 + 1) * m).min(cap * m);
                for res in r.reservoirs() {
                    assert!(res.confidence <= cap * m);
                    assert_eq!(res.confidence, expected, "cap {cap} frame {t}");
                }
                for est in e {
                    assert!(est.shadow_rays <= spp);
                    assert!(est.shading_samples >= spp);
                }
            });
        }
    }
    // Without history every frame is the per-frame RIS estimate: identical to a fresh
    // estimator that renders that frame alone.
    let no_history = RestirOptions {
        history_cap: 0,
        ..Default::default()
    };
    let points = vec![p; 16];
    let mut carried = Restir::with_options(true, config(spp, m, 3), no_history);
    for t in 0..frames.len() {
        let (a, _) = carried.render_surface_points(&points, &bvh, &input(&frames, t));
        let mut fresh = Restir::with_options(true, config(spp, m, 3), no_history);
        let (b, _) = fresh.render_surface_points(&points, &bvh, &input(&frames, t));
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.radiance, y.radiance, "frame {t}");
        }
    }
}

/// MSE (of luminance, against a high-budget MIS reference) over frames `first..` of `frames`
/// of per-frame BIR with `spp` shadow rays and `spp·m` candidates, and of both ReSTIR variants
/// with `spp` reservoirs of `m` candidates: `(bir, [unbiased, biased])`.
fn equal_budget_mse(
    frames: &[(EnvFrame, EnvDistribution)],
    first: usize,
    p: &SurfacePoint,
    bvh: &Bvh,
    (spp, m): (u32, u32),
    replicas: usize,
) -> (f64, [f64; 2]) {
    let refs: Vec<f64> = (first..frames.len())
        .map(|t| luminance(mis_reference(p, bvh, &input(frames, t)).0) as f64)
        .collect();
    let count = (replicas * (frames.len() - first)) as f64;
    let mut bir_mse = 0.0f64;
    let mut scratch = Vec::new();
    for t in first..frames.len() {
        let inp = input(frames, t);
        for r in 0..replicas {
            let cfg = config(spp, spp * m, r as u32);
            let e = bir::estimate_point(CandidateSource::Both, p, bvh, &inp, &cfg, 0, &mut scratch);
            assert!(e.shadow_rays <= spp);
            bir_mse += (luminance(e.radiance) as f64 - refs[t - first]).powi(2);
        }
    }
    let mut restir_mse = [0.0f64; 2];
    for (v, unbiased) in [true, false].into_iter().enumerate() {
        let mut restir = Restir::new(unbiased, config(spp, m, 2));
        run(&mut restir, p, bvh, replicas, frames, |t, e, _| {
            if t >= first {
                restir_mse[v] += e
                    .iter()
                    .map(|e| (luminance(e.radiance) as f64 - refs[t - first]).powi(2))
                    .sum::<f64>();
                assert!(e.iter().all(|e| e.shadow_rays <= spp));
            }
        });
    }
    (bir_mse / count, restir_mse.map(|x| x / count))
}

#[test]
fn temporal_reuse_beats_per_frame_bir_at_equal_budget_on_a_slowly_moving_light() {
    // A soft bright light (σ = 8°) moving 0.6° per frame, partly behind an occluder: from
    // frame 4 on, ReSTIR's MSE (both variants) must be well below per-frame BIR's with the
    // same shadow rays and as many candidates per point.
    let frames = sequence(17, |t| blob_map(0.6 * t as f32));
    let bvh = Bvh::new(sphere_mesh(Vec3::new(1.5, 1.2, 1.5), 0.8));
    let points = [
        SurfacePoint::new(
            Vec3::ZERO,
            Vec3::Y,
            Vec3::new(-0.5, 1.0, 0.3),
            Material::dielectric(Vec3::new(0.8, 0.4, 0.2), 0.3),
        ),
        SurfacePoint::new(
            Vec3::new(0.5, 0.0, 0.5),
            Vec3::Y,
            Vec3::new(0.2, 1.0, -0.4),
            Material::lambert(Vec3::splat(0.6)),
        ),
    ];
    for budget in [(1u32, 8u32), (4, 8)] {
        for (pi, p) in points.iter().enumerate() {
            let (bir, restir) = equal_budget_mse(&frames, 4, p, &bvh, budget, 1000);
            for (v, mse) in restir.iter().enumerate() {
                let ratio = mse / bir;
                println!(
                    "(spp, M) {budget:?}, point {pi}, {}: MSE restir / bir = {ratio:.3} \
                     ({mse:.4e} / {bir:.4e})",
                    ["unbiased", "biased"][v]
                );
                assert!(ratio < 0.7, "temporal reuse does not help: {ratio}");
            }
        }
    }
}

fn small_scene(size: u32) -> Scene {
    Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some((size, size)),
            ..Default::default()
        },
    )
    .expect("built-in scene")
}

#[test]
fn renders_through_the_estimator_contract_deterministically_and_reinitialises() {
    let scene = small_scene(20);
    let sky = SyntheticSource::new(SyntheticConfig {
        width: 64,
        height: 32,
        frames: 4,
        ..Default::default()
    })
    .expect("synthetic sky");
    let frames = sequence(4, |t| sky.frame_at(t as i64));
    let one = ShadingPoints::build(&scene, 1);
    let two = ShadingPoints::build(&scene, 2);
    for unbiased in [false, true] {
        let cfg = config(3, 6, 9);
        let mut a = Restir::new(unbiased, cfg);
        let mut b = Restir::new(unbiased, cfg);
        assert_eq!(
            a.name(),
            if unbiased {
                "restir-unbiased"
            } else {
                "restir"
            }
        );
        let mut last = None;
        for t in 0..3 {
            let (fa, sa) = a.render(&one, scene.bvh(), &input(&frames, t));
            let (fb, sb) = b.render(&one, scene.bvh(), &input(&frames, t));
            assert_eq!(fa.pixels, fb.pixels, "frame {t} is not deterministic");
            assert_eq!(sa, sb);
            assert_eq!(sa.surface_points, one.surface_count() as u64);
            // One shadow ray per reservoir that holds a sample (the budget), plus, unbiased
            // with spatial reuse, at most one visibility check per neighbour for its sample.
            let k = RestirOptions::default().spatial_neighbours as u64;
            let per_reservoir = if unbiased { 1 + k } else { 1 };
            assert!(sa.shadow_rays <= 3 * per_reservoir * sa.surface_points);
            assert!(sa.shadow_rays >= 3 * sa.surface_points * 9 / 10);
            assert!(fa.pixels.iter().all(|p| p.is_finite()));
            last = Some(fa);
        }
        // History changes the image (it is not a per-frame estimator) ...
        let mut fresh = Restir::new(unbiased, cfg);
        let (f2, _) = fresh.render(&one, scene.bvh(), &input(&frames, 2));
        assert_ne!(f2.pixels, last.expect("rendered").pixels);
        // ... and a change of the shading points, or a position that does not advance,
        // starts afresh: the frame equals a fresh estimator's.
        let (f3, _) = a.render(&two, scene.bvh(), &input(&frames, 3));
        let (g3, _) = Restir::new(unbiased, cfg).render(&two, scene.bvh(), &input(&frames, 3));
        assert_eq!(f3.pixels, g3.pixels);
        let (f0, _) = a.render(&two, scene.bvh(), &input(&frames, 0));
        let (g0, _) = Restir::new(unbiased, cfg).render(&two, scene.bvh(), &input(&frames, 0));
        assert_eq!(f0.pixels, g0.pixels);
    }
}

/// Timing of one 256×256 frame of `builtin:sphere-plane` against MIS at equal spp (run with
/// `cargo test --release --test restir -- --ignored --nocapture`).
#[test]
#[ignore]
fn timing_against_mis_at_256() {
    use std::time::Instant;
    let scene = small_scene(256);
    let points = ShadingPoints::build(&scene, 1);
    let sky = SyntheticSource::new(SyntheticConfig {
        frames: 8,
        ..Default::default()
    })
    .expect("synthetic sky");
    // The alias sampler, as `dynibl render` uses by default.
    let options = EnvDistributionOptions {
        sampler: SamplerKind::Alias,
        ..Default::default()
    };
    let frames: Vec<(EnvFrame, EnvDistribution)> = (0..8)
        .map(|t| {
            let env = sky.frame_at(t);
            let dist = EnvDistribution::with_options(&env, options);
            (env, dist)
        })
        .collect();
    let spp = 4;
    for (name, m) in [("mis", 0u32), ("bir", 32), ("restir", 8), ("restir", 32)] {
        for unbiased in [false, true] {
            if name != "restir" && unbiased {
                continue;
            }
            let cfg = config(spp, m, 1);
            let mut est: Box<dyn Estimator> = match name {
                "mis" => Box::new(per_frame::PerFrame::new(Method::Mis, cfg)),
                "bir" => Box::new(bir::Bir::new(CandidateSource::Both, cfg)),
                _ => Box::new(Restir::new(unbiased, cfg)),
            };
            let mut best = f64::MAX;
            let mut stats = Default::default();
            for t in 0..frames.len() {
                let start = Instant::now();
                let (_, s) = est.render(&points, scene.bvh(), &input(&frames, t));
                if t >= 2 {
                    best = best.min(start.elapsed().as_secs_f64());
                }
                stats = s;
            }
            let sp = stats.surface_points.max(1) as f64;
            println!(
                "{:<16} spp {spp} M {m:>2}: {:>7.1} ms/frame, {:.2} rays/pt, {:.1} evals/pt",
                est.name(),
                best * 1e3,
                stats.shadow_rays as f64 / sp,
                stats.shading_samples as f64 / sp
            );
            assert!(stats.shadow_rays as f64 <= spp as f64 * sp);
        }
    }
}

/// A 128×64 sky with a soft bright blob (Gaussian, σ = 8°, peak 40) at azimuth `azimuth_deg`,
/// 40° above the horizon.
fn blob_map(azimuth_deg: f32) -> EnvFrame {
    let (w, h) = (128u32, 64u32);
    let (phi, elev) = ((90.0 + azimuth_deg).to_radians(), 40f32.to_radians());
    let centre = Vec3::new(phi.sin() * elev.cos(), elev.sin(), -phi.cos() * elev.cos());
    let sigma = 8f32.to_radians();
    let mut texels = Vec::with_capacity((w * h) as usize);
    for j in 0..h {
        for i in 0..w {
            let d = latlong::uv_to_direction(Vec2::new(
                (i as f32 + 0.5) / w as f32,
                (j as f32 + 0.5) / h as f32,
            ));
            let angle = d.dot(centre).clamp(-1.0, 1.0).acos();
            let sky = Vec3::new(0.4, 0.6, 1.0) * (1.0 - j as f32 / h as f32 * 0.7);
            texels.push(sky + Vec3::new(40.0, 36.0, 30.0) * (-0.5 * (angle / sigma).powi(2)).exp());
        }
    }
    EnvFrame::new(0, 0.0, w, h, texels)
}

/// Measurements for the report (run with `cargo test --release --test restir -- --ignored
/// --nocapture`): equal-budget MSE against BIR where reuse cannot follow the light (a 2×2-texel
/// sun moving a quarter texel per frame), and the mean error of both variants there.
#[test]
#[ignore]
fn measurements_on_a_small_moving_sun() {
    let frames = sequence(21, |t| {
        sun_map(Vec2::new(0.3 + t as f32 / 1024.0, 0.3), true)
    });
    let bvh = Bvh::new(sphere_mesh(Vec3::new(1.5, 1.2, 1.5), 0.8));
    let p = SurfacePoint::new(
        Vec3::ZERO,
        Vec3::Y,
        Vec3::new(-0.5, 1.0, 0.3),
        Material::dielectric(Vec3::new(0.8, 0.4, 0.2), 0.4),
    );
    for budget in [(1u32, 8u32), (4, 8)] {
        let (bir, restir) = equal_budget_mse(&frames, 4, &p, &bvh, budget, 2000);
        println!(
            "small sun, (spp, M) {budget:?}: MSE restir/bir unbiased {:.3}, biased {:.3}",
            restir[0] / bir,
            restir[1] / bir
        );
    }
    let refs: Vec<Vec3> = (0..frames.len())
        .map(|t| mis_reference(&p, &bvh, &input(&frames, t)).0)
        .collect();
    for unbiased in [true, false] {
        let mut restir = Restir::new(unbiased, config(1, 8, 2));
        let mut line = String::new();
        run(&mut restir, &p, &bvh, 4000, &frames, |t, e, _| {
            let (mean, err) = mean_and_error(e.iter().map(|e| e.radiance));
            if t % 4 == 0 {
                let r = luminance(refs[t]);
                line += &format!(
                    " f{t}: {:+.3}±{:.3}",
                    luminance(mean) / r - 1.0,
                    luminance(err) / r
                );
            }
        });
        println!("small sun, unbiased={unbiased}, mean/ref - 1:{line}");
    }
}

/// The surface points of `points` with their indices.
fn surfaces(points: &ShadingPoints) -> Vec<(usize, SurfacePoint)> {
    points
        .points()
        .iter()
        .enumerate()
        .filter_map(|(i, p)| match p {
            ShadingPoint::Surface(s) => Some((i, *s)),
            ShadingPoint::Background(_) => None,
        })
        .collect()
}

/// Per surface point: the MIS reference luminance over `seeds` seeds of `spp` samples (mean,
/// standard error), and the fraction of its unshadowed environment-sampled integrand that is
/// visible (1 lit, 0 umbra, between: partial shadow).
fn grid_reference(
    surface: &[(usize, SurfacePoint)],
    bvh: &Bvh,
    input: &FrameInput<'_>,
    (seeds, spp): (u32, u32),
) -> Vec<(f64, f64, f64)> {
    use rayon::prelude::*;
    let empty = Bvh::new(TriangleMesh::new());
    surface
        .par_iter()
        .map(|(i, p)| {
            let (mean, err) = mean_and_error((0..seeds).map(|seed| {
                let cfg = config(spp, 0, 5000 + seed);
                per_frame::estimate_point(p, bvh, input, &cfg, (*i as u32, 1), (spp / 2, spp / 2))
                    .radiance
            }));
            let cfg = config(512, 0, 77);
            let lit = per_frame::estimate_point(p, bvh, input, &cfg, (*i as u32, 1), (512, 0));
            let all = per_frame::estimate_point(p, &empty, input, &cfg, (*i as u32, 1), (512, 0));
            let fraction =
                luminance(lit.radiance) as f64 / (luminance(all.radiance) as f64).max(1e-12);
            (luminance(mean) as f64, luminance(err) as f64, fraction)
        })
        .collect()
}

/// Renders `frames` with a fresh estimator per seed; returns, per seed, the luminance of the
/// surface points (in `surface` order) at frame `at`.
#[allow(clippy::too_many_arguments)] // a test helper: the set-up travels as is.
fn grid_runs(
    unbiased: bool,
    options: RestirOptions,
    (spp, m): (u32, u32),
    seeds: std::ops::Range<u32>,
    scene: &Scene,
    points: &ShadingPoints,
    surface: &[(usize, SurfacePoint)],
    frames: &[(EnvFrame, EnvDistribution)],
    at: &[usize],
) -> Vec<Vec<Vec<f64>>> {
    let per_pixel = points.per_pixel() as usize;
    assert_eq!(per_pixel, 1);
    seeds
        .map(|seed| {
            let mut restir = Restir::with_options(unbiased, config(spp, m, seed), options);
            let mut out = Vec::new();
            for t in 0..frames.len() {
                let (frame, stats) = restir.render(points, scene.bvh(), &input(frames, t));
                let k = options
                    .spatial_neighbours
                    .min(dynibl::estimator::restir::MAX_SPATIAL_NEIGHBOURS as u32)
                    as u64;
                let extra = if unbiased && options.visibility_reuse {
                    k
                } else {
                    0
                };
                assert!(stats.shadow_rays <= spp as u64 * (1 + extra) * stats.surface_points);
                if at.contains(&t) {
                    out.push(
                        surface
                            .iter()
                            .map(|(i, _)| luminance(frame.pixels[*i]) as f64)
                            .collect(),
                    );
                }
            }
            out
        })
        .collect()
}

/// Mean and standard error over seeds of `f(run)`.
/// The RMSE of `runs` (seed × frame × surface point) against `reference` over the surface
/// points `at`.
fn runs_rmse(runs: &[Vec<Vec<f64>>], reference: &[(f64, f64, f64)], at: &[usize]) -> f64 {
    let (mut sum, mut n) = (0.0f64, 0.0f64);
    for frame in runs.iter().flatten() {
        for &j in at {
            sum += (frame[j] - reference[j].0).powi(2);
            n += 1.0;
        }
    }
    (sum / n).sqrt()
}

fn over_seeds(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let v: Vec<f64> = values.collect();
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

/// The sphere-plane scene at `size`², one shading point per pixel, under a soft light from +X
/// 40° up whose shadow (umbra and a wide penumbra) falls on the ground in view.
fn shadow_setup(
    size: u32,
    frames: usize,
    degrees_per_frame: f32,
) -> (Scene, ShadingPoints, Vec<(EnvFrame, EnvDistribution)>) {
    let scene = small_scene(size);
    let points = ShadingPoints::build(&scene, 1);
    let frames = sequence(frames, |t| {
        blob_map(-90.0 + 30.0 + degrees_per_frame * t as f32)
    });
    (scene, points, frames)
}

#[test]
fn unbiased_spatiotemporal_matches_mis_in_and_around_a_shadow() {
    // 24×24 pixels of sphere-plane, a soft light moving 1° per frame; frame 3 (after three
    // temporal and four spatial passes) of 256 independent seeds against a per-point MIS
    // reference (64 seeds × 256 samples). Checked: (a) every pixel, |z| < 5 (Bonferroni over
    // ~400 points: a false failure about 2·10⁻⁴); (b) the mean over the partial-shadow points
    // (visible fraction of the light in (0.05, 0.95)) and over the lit and umbra points, each
    // within 4.5 combined standard errors. The standard errors are printed: with 256 seeds
    // the partial-shadow mean is known to about 0.3 %, so a relative bias of about 1.5 % there
    // fails (b), and a bias of ~20 % of one pixel's value fails (a).
    let (scene, points, frames) = shadow_setup(24, 4, 1.0);
    let surface = surfaces(&points);
    let checked = 3usize;
    let reference = grid_reference(&surface, scene.bvh(), &input(&frames, checked), (64, 256));
    let partial: Vec<usize> = (0..surface.len())
        .filter(|&j| (0.05..0.95).contains(&reference[j].2))
        .collect();
    let umbra: Vec<usize> = (0..surface.len())
        .filter(|&j| reference[j].2 <= 0.05)
        .collect();
    let lit: Vec<usize> = (0..surface.len())
        .filter(|&j| reference[j].2 >= 0.95)
        .collect();
    println!(
        "{} surface points: {} partial shadow, {} umbra, {} lit",
        surface.len(),
        partial.len(),
        umbra.len(),
        lit.len()
    );
    assert!(
        partial.len() >= 30 && lit.len() >= 30,
        "the shadow must be in view"
    );
    for (unbiased, label) in [(true, "unbiased"), (false, "biased")] {
        let runs = grid_runs(
            unbiased,
            RestirOptions::default(),
            (2, 8),
            0..256,
            &scene,
            &points,
            &surface,
            &frames,
            &[checked],
        );
        let mut worst = 0.0f64;
        for j in 0..surface.len() {
            let (mean, err) = over_seeds(runs.iter().map(|r| r[0][j]));
            let z = (mean - reference[j].0) / (err * err + reference[j].1.powi(2)).sqrt().max(1e-9);
            worst = worst.max(z.abs());
        }
        let mut region_z = Vec::new();
        for (name, region) in [("partial", &partial), ("umbra", &umbra), ("lit", &lit)] {
            if region.len() < 10 {
                continue;
            }
            let (mean, err) = over_seeds(
                runs.iter()
                    .map(|r| region.iter().map(|&j| r[0][j]).sum::<f64>() / region.len() as f64),
            );
            let expected =
                region.iter().map(|&j| reference[j].0).sum::<f64>() / region.len() as f64;
            let ref_err = region
                .iter()
                .map(|&j| reference[j].1.powi(2))
                .sum::<f64>()
                .sqrt()
                / region.len() as f64;
            let combined = (err * err + ref_err * ref_err).sqrt();
            let z = (mean - expected) / combined;
            println!(
                "{label}: {name}: mean/reference - 1 = {:+.4} (σ {:.4}), z = {z:+.2}",
                mean / expected - 1.0,
                combined / expected
            );
            region_z.push((name, z));
        }
        println!("{label}: worst per-point |z| = {worst:.2}");
        if unbiased {
            assert!(
                worst < 5.0,
                "a point deviates from the reference: |z| = {worst}"
            );
            for (name, z) in region_z {
                assert!(z.abs() < 4.5, "{name}: mean deviates, z = {z}");
            }
        }
    }
}

#[test]
fn spatial_reuse_reduces_error_against_temporal_only_at_equal_spp() {
    // A smooth environment (the soft light over the sky, static) over sphere-plane at 32²: from
    // frame 2 on, the RMSE over the lit ground plane
    // against a MIS reference with spatial reuse (default options) must be well below
    // temporal-only reuse's (spatial_neighbours = 0), both with spp = 1 reservoir of M = 8
    // candidates, for both variants. (The unbiased variant spends up to k extra visibility
    // rays per reservoir on the MIS weights; the biased one none.)
    let scene = small_scene(32);
    let points = ShadingPoints::build(&scene, 1);
    let frames = sequence(8, |_| blob_map(-60.0));
    let surface = surfaces(&points);
    let reference = grid_reference(&surface, scene.bvh(), &input(&frames, 0), (32, 256));
    // The lit ground plane in view (the sphere's glossy, curved points have few similar
    // neighbours at this resolution, and in the penumbra the unbiased variant's visibility
    // MIS gives back most of what it gains).
    let ground: Vec<usize> = (0..surface.len())
        .filter(|&j| surface[j].1.basis.normal.y > 0.99 && reference[j].2 >= 0.95)
        .collect();
    assert!(ground.len() > 150, "{}", ground.len());
    let at: Vec<usize> = (2..frames.len()).collect();
    for unbiased in [true, false] {
        let mut rmse = [0.0f64; 2];
        for (v, k) in [RestirOptions::default().spatial_neighbours, 0]
            .into_iter()
            .enumerate()
        {
            let options = RestirOptions {
                spatial_neighbours: k,
                ..Default::default()
            };
            let runs = grid_runs(
                unbiased,
                options,
                (1, 8),
                0..16,
                &scene,
                &points,
                &surface,
                &frames,
                &at,
            );
            rmse[v] = runs_rmse(&runs, &reference, &ground);
        }
        let ratio = rmse[0] / rmse[1];
        println!(
            "unbiased={unbiased}: RMSE spatiotemporal {:.4}, temporal only {:.4}, ratio {ratio:.3}",
            rmse[0], rmse[1]
        );
        // Measured (16 seeds): about 0.87 unbiased, see the report for the biased value.
        let bound = if unbiased { 0.93 } else { 0.8 };
        assert!(ratio < bound, "spatial reuse does not help: {ratio}");
    }
}

/// Measurements behind the option defaults (run with `cargo test --release --test restir --
/// measurements_of_the_spatial_options --ignored --nocapture`): surface RMSE of sphere-plane at
/// 32² under a static sky for history caps, neighbour counts and radii, spp 1, M 8.
#[test]
#[ignore]
fn measurements_of_the_spatial_options() {
    let scene = small_scene(32);
    let points = ShadingPoints::build(&scene, 1);
    let frames = sequence(8, |_| sky_map());
    let surface = surfaces(&points);
    let reference = grid_reference(&surface, scene.bvh(), &input(&frames, 0), (32, 256));
    let at: Vec<usize> = (2..frames.len()).collect();
    for unbiased in [true, false] {
        for cap in [1u32, 4, 20] {
            for (k, r) in [(0u32, 5.0f32), (3, 3.0), (3, 6.0), (3, 10.0), (5, 6.0)] {
                let options = RestirOptions {
                    history_cap: cap,
                    spatial_neighbours: k,
                    spatial_radius: r,
                    ..Default::default()
                };
                let runs = grid_runs(
                    unbiased,
                    options,
                    (1, 8),
                    0..6,
                    &scene,
                    &points,
                    &surface,
                    &frames,
                    &at,
                );
                let all: Vec<usize> = (0..reference.len()).collect();
                println!(
                    "unbiased={unbiased} cap {cap} k {k} r {r}: rmse {:.4}",
                    runs_rmse(&runs, &reference, &all)
                );
            }
        }
    }
}

/// A 128×64 sky gradient from blue-white at the zenith to darker at the nadir: smooth, low
/// dynamic range.
fn sky_map() -> EnvFrame {
    let (w, h) = (128u32, 64u32);
    let texels = (0..w * h)
        .map(|p| Vec3::new(0.4, 0.6, 1.0) * (1.0 - (p / w) as f32 / h as f32 * 0.7))
        .collect();
    EnvFrame::new(0, 0.0, w, h, texels)
}
