//! The particle filter's normaliser `Ẑ_c` (the unshadowed integral, no rays): unbiased per
//! channel on real HDRIs, for Lambertian and glossy points, against a deterministic quadrature
//! over the map's texels.

mod common;

use dynibl::brdf::Material;
use dynibl::estimator::particle_filter::normaliser::{
    Carry, CosineCache, FrameNormaliser, NormaliserOptions, SharedDirections,
};
use dynibl::estimator::{FrameInput, SurfacePoint};
use dynibl::frame::EnvFrame;
use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use dynibl::sampling::latlong;
use glam::{DVec3, Vec3};
use rayon::prelude::*;

fn hdri(name: &str) -> EnvFrame {
    let mut f = dynibl::io::exr::read_exr(format!(
        "{}/fixtures/hdri/{name}",
        env!("CARGO_MANIFEST_DIR")
    ))
    .expect("fixture");
    dynibl::filter::sanitise(&mut f);
    f
}

/// `∫ f cos L dω` over both horizons by a `sub × sub` midpoint rule inside every texel.
fn quadrature(p: &SurfacePoint, env: &EnvFrame, sub: u32) -> DVec3 {
    let (w, h) = (env.width(), env.height());
    (0..h)
        .into_par_iter()
        .map(|j| {
            let mut row = DVec3::ZERO;
            for i in 0..w {
                let l = env.texel(i, j).as_dvec3();
                if l == DVec3::ZERO {
                    continue;
                }
                let mut sum = DVec3::ZERO;
                for a in 0..sub {
                    for b in 0..sub {
                        let u = (i as f32 + (a as f32 + 0.5) / sub as f32) / w as f32;
                        let v = (j as f32 + (b as f32 + 0.5) / sub as f32) / h as f32;
                        let d = latlong::uv_to_direction(glam::Vec2::new(u, v));
                        let fc = dynibl::estimator::particle_filter::kernel::f_cos(p, d);
                        sum += fc.as_dvec3() * (std::f64::consts::PI * v as f64).sin();
                    }
                }
                // dω = 2π² sin θ du dv.
                let cell = 2.0 * std::f64::consts::PI.powi(2) / (w as f64 * h as f64);
                row += sum * l * cell / (sub * sub) as f64;
            }
            row
        })
        .sum()
}

/// A glossy dielectric and a rough metal, the points whose residual is estimated.
fn glossy_points() -> [SurfacePoint; 2] {
    [
        SurfacePoint::new(
            Vec3::ZERO,
            Vec3::new(0.3, 0.5, -0.8),
            Vec3::new(0.2, 0.8, -0.4),
            Material::dielectric(Vec3::new(0.8, 0.3, 0.2), 0.3),
        ),
        SurfacePoint::new(
            Vec3::ZERO,
            Vec3::new(-0.7, 0.6, 0.2),
            Vec3::new(-0.2, 0.9, 0.4),
            Material::metal(Vec3::new(0.9, 0.7, 0.5), 0.4),
        ),
    ]
}

/// The carried residual over a sequence of a real HDRI: six frames brightening by 1% each
/// (carried over), a quarter turn (too large a change: fresh), and one more 1% step. Every
/// frame's `Ẑ_c` must stay unbiased against the quadrature, per channel, and five carried
/// frames must be quieter than a fresh estimate.
///
/// Power: 800 seeds; the tolerance `4.5 se + 0.1%` is printed per frame relative to `Z`
/// (about 0.5% at the dielectric, 2–4% at the rough metal), below the bias a carry that mixed up the frames would
/// show (the 1% steps accumulate to 5% by frame 5).
#[test]
fn carried_residual_is_unbiased_and_quieter_than_a_fresh_one() {
    let base = hdri("sunset.exr");
    let (w, h) = (base.width(), base.height());
    let mut frames: Vec<EnvFrame> = (0..6)
        .map(|t| {
            let mut f = base.clone();
            for c in f.texels_mut() {
                *c *= 1.0 + 0.01 * t as f32;
            }
            f
        })
        .collect();
    let mut turned = frames[5].clone();
    for j in 0..h {
        for i in 0..w {
            turned.texels_mut()[(j * w + i) as usize] = frames[5].texel((i + w / 4) % w, j);
        }
    }
    let mut last = turned.clone();
    for c in last.texels_mut() {
        *c *= 1.01;
    }
    frames.push(turned);
    frames.push(last);
    let distributions: Vec<EnvDistribution> = frames
        .iter()
        .map(|f| {
            EnvDistribution::with_options(
                f,
                EnvDistributionOptions {
                    sampler: SamplerKind::Alias,
                    compensated: false,
                    cosine: false,
                },
            )
        })
        .collect();
    let seeds = 800u32;
    for (k, p) in glossy_points().iter().enumerate() {
        let exact: Vec<DVec3> = frames.iter().map(|f| quadrature(p, f, 2)).collect();
        // Every seed's sequence of estimates, with the default memory and with none.
        let run = |memory: f32| -> Vec<Vec<DVec3>> {
            (0..seeds)
                .into_par_iter()
                .map(|s| {
                    let options = NormaliserOptions {
                        memory,
                        ..NormaliserOptions::default()
                    };
                    let (mut shared, mut previous) =
                        (SharedDirections::default(), SharedDirections::default());
                    let mut carried = Vec3::ZERO;
                    let mut out = Vec::new();
                    for (t, (env, dist)) in frames.iter().zip(&distributions).enumerate() {
                        std::mem::swap(&mut shared, &mut previous);
                        shared.rebuild(env, s, &options, SamplerKind::BinarySearch);
                        let carry = (t > 0)
                            .then(|| Carry::between(&shared, &previous, &frames[t - 1], memory))
                            .flatten();
                        let input = FrameInput {
                            env,
                            distribution: dist,
                            position: t as u32,
                        };
                        let normaliser = FrameNormaliser {
                            input: &input,
                            shared: &shared,
                            seed: s,
                            frame_key: options.residual_frame(t as u32),
                            residual: options.residual_samples(carry.is_some()),
                            include_bright: true,
                            carry,
                        };
                        let e =
                            normaliser.estimate(p, k as u32, &mut CosineCache::default(), carried);
                        carried = e.rest_residual;
                        out.push(e.z.as_dvec3());
                    }
                    out
                })
                .collect()
        };
        let stats = |runs: &[Vec<DVec3>], t: usize| {
            let n = runs.len() as f64;
            let mean = runs.iter().map(|r| r[t]).sum::<DVec3>() / n;
            let var = runs
                .iter()
                .map(|r| (r[t] - mean) * (r[t] - mean))
                .sum::<DVec3>()
                / (n - 1.0);
            (mean, var)
        };
        let carried = run(NormaliserOptions::default().memory);
        let fresh = run(0.0);
        for (t, &exact) in exact.iter().enumerate() {
            let (mean, var) = stats(&carried, t);
            let se = (var / seeds as f64).map(f64::sqrt);
            let tolerance = se * 4.5 + exact * 1e-3;
            eprintln!(
                "point {k} frame {t}: rel error {:.4}, tolerance {:.4}",
                (mean - exact) / exact,
                tolerance / exact
            );
            for c in 0..3 {
                assert!(
                    (mean[c] - exact[c]).abs() < tolerance[c],
                    "point {k} frame {t} channel {c}: mean {} vs exact {} (se {})",
                    mean[c],
                    exact[c],
                    se[c]
                );
            }
        }
        let sd = |v: DVec3| luminance_d(v).sqrt();
        let ratio = sd(stats(&carried, 5).1) / sd(stats(&fresh, 5).1);
        eprintln!("point {k}: sd carried / fresh at frame 5 = {ratio:.3}");
        assert!(
            ratio < 0.7,
            "point {k}: carrying left the sd at {ratio:.3}× a fresh estimate's"
        );
    }
}

/// The luminance weights applied to a vector of variances (an upper bound's shape is enough).
fn luminance_d(v: DVec3) -> f64 {
    0.2126 * v.x + 0.7152 * v.y + 0.0722 * v.z
}

#[test]
fn normaliser_is_unbiased_per_channel_on_real_hdris() {
    let [dielectric, metal] = glossy_points();
    let points = [
        SurfacePoint::new(
            Vec3::ZERO,
            Vec3::Y,
            Vec3::new(-0.5, 1.0, 0.3),
            Material::lambert(Vec3::new(0.8, 0.6, 0.4)),
        ),
        dielectric,
        metal,
    ];
    // The last at 2048×1024: its rest distribution is built over blocks of 2×2 texels.
    for name in [
        "sunset.exr",
        "city.exr",
        "sunset.exr with a wide sun",
        "city.exr at 2048x1024",
    ] {
        let env = if name.ends_with("wide sun") {
            wide_sun(&hdri("sunset.exr"))
        } else if name.ends_with("2048x1024") {
            hdri("city.exr").upsampled(2)
        } else {
            hdri(name)
        };
        if name.ends_with("2048x1024") {
            let mut shared = SharedDirections::default();
            shared.rebuild(&env, 0, &NormaliserOptions::default(), SamplerKind::Alias);
            assert_eq!(shared.rest_block(), 2, "{name}: blocks of 2×2 texels");
        }
        let dist = EnvDistribution::with_options(
            &env,
            EnvDistributionOptions {
                sampler: SamplerKind::Alias,
                compensated: false,
                cosine: false,
            },
        );
        let input = FrameInput {
            env: &env,
            distribution: &dist,
            position: 0,
        };
        for ((k, p), include_bright) in points
            .iter()
            .enumerate()
            .flat_map(|kp| [(kp, true), (kp, false)])
        {
            let exact = quadrature(p, &env, 4);
            let seeds = 1500u32;
            if name.ends_with("wide sun") {
                let mut shared = SharedDirections::default();
                shared.rebuild(&env, 0, &NormaliserOptions::default(), SamplerKind::Alias);
                assert!(
                    shared.bright_count() > 4 * SharedDirections::MAX_BRIGHT_DIRECTIONS
                        && shared.bright_direction_count()
                            <= SharedDirections::MAX_BRIGHT_DIRECTIONS,
                    "the wide sun's {} bright texels are stood for by at most {} directions ({})",
                    shared.bright_count(),
                    SharedDirections::MAX_BRIGHT_DIRECTIONS,
                    shared.bright_direction_count()
                );
            }
            let values: Vec<DVec3> = (0..seeds)
                .into_par_iter()
                .map(|s| {
                    let mut shared = SharedDirections::default();
                    let options = NormaliserOptions::default();
                    shared.rebuild(&env, s, &options, SamplerKind::BinarySearch);
                    let mut cache = CosineCache::default();
                    let normaliser = FrameNormaliser {
                        input: &input,
                        shared: &shared,
                        seed: s,
                        frame_key: FrameNormaliser::CRN_FRAME,
                        residual: options.residual,
                        include_bright,
                        carry: None,
                    };
                    let mut z = normaliser.estimate(p, k as u32, &mut cache, Vec3::ZERO).z;
                    if !include_bright {
                        // The rest of the map, plus the bright texels' own terms.
                        z += shared.bright_terms(p, &mut Vec::new());
                    }
                    z.as_dvec3()
                })
                .collect();
            let n = seeds as f64;
            let mean = values.iter().sum::<DVec3>() / n;
            let var = values
                .iter()
                .map(|v| (*v - mean) * (*v - mean))
                .sum::<DVec3>()
                / (n - 1.0);
            let se = (var / n).map(f64::sqrt);
            let rel = (mean - exact) / exact;
            eprintln!(
                "{name} point {k} (bright texels in Ẑ: {include_bright}): exact {exact:.4} mean {mean:.4} rel {rel:.4} rel sd/sample {:.4}",
                var.map(f64::sqrt) / exact
            );
            for c in 0..3 {
                assert!(
                    (mean[c] - exact[c]).abs() < 4.5 * se[c] + 1e-3 * exact[c],
                    "{name} point {k} channel {c} (bright in Ẑ: {include_bright}): mean {} vs exact {} (se {})",
                    mean[c],
                    exact[c],
                    se[c]
                );
            }
        }
    }
}

/// The rest of the map's independent draws ([`SharedDirections::sample_rest`]) follow the
/// density `rest_pdf` reports, through the CDFs and through the alias tables alike: a
/// chi-square test over cells of 16 × 16 texels of a real HDRI with its sun taken apart, at
/// 1024×512 and upsampled to 2048×1024 (where the distribution is over blocks of 2×2 texels
/// and a draw on a bright texel's share of its block is refused: one more cell), Šidák over
/// the two samplers and two sizes (family level 0.01); never on a bright texel.
#[test]
fn rest_draws_follow_their_density_with_either_sampler() {
    use statrs::distribution::{ChiSquared, ContinuousCDF};
    let per = 1.0 - (1.0 - 0.01f64).powf(0.25);
    // At 1024×512 a texel a cell of the distribution; at 2048×1024 a block of 2×2 texels.
    let envs = [(hdri("city.exr"), 1u32), (hdri("city.exr").upsampled(2), 2)];
    let cases = envs.iter().flat_map(|(env, block)| {
        [SamplerKind::BinarySearch, SamplerKind::Alias].map(move |s| (env, *block, s))
    });
    for (env, block, sampler) in cases {
        let (w, h) = (env.width(), env.height());
        let cell = 16u32;
        let (cw, ch) = (w / cell, h / cell);
        let mut shared = SharedDirections::default();
        shared.rebuild(env, 7, &NormaliserOptions::default(), sampler);
        assert_eq!(shared.rest_block(), block, "{w}x{h}: the rest's blocks");
        assert!(shared.bright_count() > 0, "city.exr's sun is taken apart");
        // Expected mass per cell: Σ rest_pdf · Ω over its texels; and, last, the mass of the
        // bright texels' share of their blocks, where a draw is refused (`None`: the rest's
        // radiance is 0 there, so a refused draw counts 0, as it must).
        let cells = (cw * ch) as usize;
        let mut expected = vec![0.0f64; cells + 1];
        for j in 0..h {
            let omega = latlong::row_solid_angle(j, h) as f64 / w as f64;
            for i in 0..w {
                let t = j * w + i;
                let pdf = if shared.is_bright(t) {
                    let bw = w / block;
                    expected[cells] +=
                        shared.rest_densities()[((j / block) * bw + i / block) as usize] as f64
                            * omega;
                    0.0
                } else {
                    shared.rest_pdf(t) as f64
                };
                expected[((j / cell) * cw + i / cell) as usize] += pdf * omega;
            }
        }
        let total: f64 = expected.iter().sum();
        assert!(
            (total - 1.0).abs() < 1e-3,
            "{w}x{h} {sampler:?}: the density integrates to {total}"
        );
        if block == 1 {
            assert_eq!(expected[cells], 0.0, "a texel a block: no draw is refused");
        }
        let n = 400_000u32;
        let counts = (0..n)
            .into_par_iter()
            .fold(
                || vec![0.0f64; cells + 1],
                |mut c, k| {
                    let u = dynibl::sampling::rng::SampleRng::new(11, 0, k, 0).next_vec2();
                    let Some((d, t, pdf)) = shared.sample_rest(u) else {
                        c[cells] += 1.0;
                        return c;
                    };
                    assert!(!shared.is_bright(t), "a draw on a bright texel");
                    assert_eq!(pdf, shared.rest_pdf(t));
                    let (i, j) = latlong::direction_to_texel(d, w, h);
                    assert_eq!(j * w + i, t);
                    c[((j / cell) * cw + i / cell) as usize] += 1.0;
                    c
                },
            )
            .reduce(
                || vec![0.0f64; cells + 1],
                |mut a, b| {
                    for (x, y) in a.iter_mut().zip(b) {
                        *x += y;
                    }
                    a
                },
            );
        let expected: Vec<f64> = expected.iter().map(|e| e / total * n as f64).collect();
        let (stat, dof) = common::chi_square(&counts, &expected);
        let p = 1.0 - ChiSquared::new(dof as f64).unwrap().cdf(stat);
        eprintln!(
            "{w}x{h} {sampler:?}: chi-square {stat:.1} on {dof} dof, p = {p:.3}; refused {}",
            counts[cells]
        );
        assert!(
            p > per,
            "{w}x{h} {sampler:?}: rest draws do not follow rest_pdf (p = {p})"
        );
    }
}

/// `env` with a sun of about 200 texels (a disc of radius 8 texels at 3·10⁴, 40° above the
/// horizon) painted in: more bright texels than the normaliser's shared directions for them,
/// as a sun covers at 4K.
fn wide_sun(env: &EnvFrame) -> EnvFrame {
    let mut out = env.clone();
    let (w, h) = (env.width(), env.height());
    let (ci, cj) = (w as i64 / 3, h as i64 * 50 / 180);
    for j in (cj - 8)..=(cj + 8) {
        for i in (ci - 8)..=(ci + 8) {
            if (i - ci).pow(2) + (j - cj).pow(2) <= 64 {
                out.texels_mut()[(j as u32 * w + i as u32) as usize] =
                    Vec3::new(3.2e4, 3.0e4, 2.6e4);
            }
        }
    }
    out
}

/// The same radiance is bright at every resolution: a real HDRI's sun upsampled 4× (every texel
/// repeated 4×4, so each holds 1/16 of its mass) keeps its share of the map apart, in 16× the
/// texels, and so the filter takes it apart at 4096×2048 as at 1024×512. Per texel, a sun of
/// 4096×2048 never reached the bright texels' threshold of 1/(2 K_e) of the map's mass, and
/// the particles and the lattice took it as part of the sky.
#[test]
fn bright_texels_are_the_same_radiance_at_every_resolution() {
    for name in ["city.exr", "sunset.exr"] {
        let env = hdri(name);
        let options = NormaliserOptions::default();
        let mut at_1k = SharedDirections::default();
        at_1k.rebuild(&env, 7, &options, SamplerKind::Alias);
        let mut at_4k = SharedDirections::default();
        at_4k.rebuild(&env.upsampled(4), 7, &options, SamplerKind::Alias);
        assert!(
            at_1k.bright_count() > 0 && at_1k.bright_share() > 0.01,
            "{name}: the test needs a sun taken apart at 1K (share {})",
            at_1k.bright_share()
        );
        assert_eq!(
            at_4k.bright_count(),
            16 * at_1k.bright_count(),
            "{name}: bright texels at 4096x2048 against 1024x512"
        );
        let (s1, s4) = (at_1k.bright_share(), at_4k.bright_share());
        assert!(
            (s4 - s1).abs() <= 1e-4 * s1,
            "{name}: bright share {s4} at 4096x2048 against {s1} at 1024x512"
        );
        // The shared directions standing for the sun stay capped, whatever the map's size.
        assert!(at_4k.bright_direction_count() <= SharedDirections::MAX_BRIGHT_DIRECTIONS);
    }
}
