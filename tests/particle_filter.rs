//! Tests of the SMC particle filter (`--method pf`): unbiased resampling, invariance of every
//! Metropolis-Hastings kernel, convergence with the particle count, agreement with exact
//! references over a moving environment (frames 1, 10, 100 and a 1000-frame run), recovery after
//! a light switches on, and determinism.
//!
//! References are deterministic quadratures of `∫ f_r L cos θ V dω` over the texels of the
//! piecewise-constant maps (with shadow rays), so every tolerance is the filter's own spread.

use dynibl::brdf::Material;
use dynibl::estimator::particle_filter::kernel::{self, MoveContext, MoveKind, Particle};
use dynibl::estimator::particle_filter::resample::{self, ResamplingScheme};
use dynibl::estimator::particle_filter::{ParticleFilter, PfOptions};
use dynibl::estimator::{Estimator, FrameInput, ShadingPoints, SurfacePoint, visible};
use dynibl::frame::{EnvFrame, luminance};
use dynibl::sampling::env::EnvDistribution;
use dynibl::sampling::latlong;
use dynibl::sampling::rng::SampleRng;
use dynibl::scene::bvh::Bvh;
use dynibl::scene::mesh::TriangleMesh;
use dynibl::scene::{LoadOptions, Scene};
use glam::{Vec2, Vec3};
use rayon::prelude::*;

mod common;
use statrs::distribution::{ChiSquared, ContinuousCDF, Normal};

// ---------------------------------------------------------------------------------------------
// Scenes and references

/// A UV sphere of `radius` about `centre`.
fn sphere_mesh(centre: Vec3, radius: f32) -> TriangleMesh {
    common::sphere_mesh(centre, radius, 48, 96)
}

/// A sky (blue, darker towards the horizon, dim ground) with a sun of `sun` in a 2×2-texel
/// patch at `sun_uv`, and optionally a coloured area light of `light` in a `6×3`-texel patch at
/// `light_uv`.
fn sky_map(w: u32, h: u32, sun_uv: Vec2, sun: f32, light: Option<(Vec2, Vec3)>) -> EnvFrame {
    let (si, sj) = latlong::uv_to_texel(sun_uv, w, h);
    let mut texels = Vec::with_capacity((w * h) as usize);
    for j in 0..h {
        for i in 0..w {
            let v = (j as f32 + 0.5) / h as f32;
            let mut c = if v < 0.5 {
                Vec3::new(0.4, 0.6, 1.0) * (1.0 - v)
            } else {
                Vec3::new(0.12, 0.1, 0.08)
            };
            let (di, dj) = (i.wrapping_sub(si) % w, j.wrapping_sub(sj));
            if di < 2 && dj < 2 {
                c = Vec3::new(1.0, 0.95, 0.85) * sun;
            }
            if let Some((luv, lc)) = light {
                let (li, lj) = latlong::uv_to_texel(luv, w, h);
                if (i.wrapping_sub(li) % w) < 6 && j.wrapping_sub(lj) < 3 {
                    c = lc;
                }
            }
            texels.push(c);
        }
    }
    EnvFrame::new(0, 0.0, w, h, texels)
}

/// `∫ f_r L cos θ V dω` at `p` by quadrature over the texels of `env`: `s×s` stratified
/// directions per texel (uniform in φ and cos θ, i.e. in solid angle), `4s×4s` in texels
/// brighter than 50.
fn reference(p: &SurfacePoint, bvh: &Bvh, env: &EnvFrame, s: u32) -> Vec3 {
    let (w, h) = (env.width(), env.height());
    (0..h)
        .into_par_iter()
        .map(|j| {
            let (c0, c1) = (
                (std::f64::consts::PI * j as f64 / h as f64).cos(),
                (std::f64::consts::PI * (j + 1) as f64 / h as f64).cos(),
            );
            let solid_angle = std::f64::consts::TAU / w as f64 * (c0 - c1);
            let mut row = glam::DVec3::ZERO;
            for i in 0..w {
                let l = env.texel(i, j);
                if l == Vec3::ZERO {
                    continue;
                }
                let sub = if luminance(l) > 50.0 { 4 * s } else { s };
                let mut sum = Vec3::ZERO;
                for a in 0..sub {
                    for b in 0..sub {
                        let phi = std::f64::consts::TAU
                            * (i as f64 + (a as f64 + 0.5) / sub as f64)
                            / w as f64;
                        let ct = c0 + (c1 - c0) * (b as f64 + 0.5) / sub as f64;
                        let st = (1.0 - ct * ct).max(0.0).sqrt();
                        let d =
                            Vec3::new((phi.sin() * st) as f32, ct as f32, (-phi.cos() * st) as f32);
                        let f = kernel::f_cos(p, d);
                        if f != Vec3::ZERO && visible(p, bvh, d) {
                            sum += f;
                        }
                    }
                }
                row += (sum * l).as_dvec3() * (solid_angle / (sub * sub) as f64);
            }
            row
        })
        .sum::<glam::DVec3>()
        .as_vec3()
}

use common::config;

/// Šidák-corrected two-sided normal quantile for `tests` simultaneous tests at family level α.
fn sidak_z(alpha: f64, tests: usize) -> f64 {
    let per = 1.0 - (1.0 - alpha).powf(1.0 / tests as f64);
    Normal::new(0.0, 1.0).unwrap().inverse_cdf(1.0 - per / 2.0)
}

/// How `run_filters` runs: frames, seeds, particles and options.
#[derive(Clone, Copy, Debug)]
struct Run {
    frames: u32,
    seeds: u32,
    spp: u32,
    options: PfOptions,
}

/// Runs `seeds` filters over the frames `env_at(0..frames)` at `points`, calling
/// `observe(frame, seed, estimates, filter)` after every frame.
fn run_filters(
    points: &[SurfacePoint],
    bvh: &Bvh,
    Run {
        frames,
        seeds,
        spp,
        options,
    }: Run,
    env_at: impl Fn(u32) -> EnvFrame + Sync,
    mut observe: impl FnMut(u32, u32, &[Vec3], &ParticleFilter),
) {
    let mut filters: Vec<ParticleFilter> = (0..seeds)
        .map(|s| ParticleFilter::with_options(config(spp, 4 * spp, 1000 + s), options))
        .collect();
    for t in 0..frames {
        let env = env_at(t);
        let dist = EnvDistribution::new(&env);
        let input = FrameInput {
            env: &env,
            distribution: &dist,
            position: t,
        };
        let outputs: Vec<Vec<Vec3>> = filters
            .par_iter_mut()
            .map(|f| f.render_surface_points(points, bvh, &input).0)
            .collect();
        for (s, (out, f)) in outputs.iter().zip(&filters).enumerate() {
            observe(t, s as u32, out, f);
        }
    }
}

/// Mean and standard error of the mean over seeds, per point and channel.
#[derive(Clone, Debug, Default)]
struct SeedStats {
    sum: Vec<glam::DVec3>,
    sum2: Vec<glam::DVec3>,
    n: u32,
}

impl SeedStats {
    fn push(&mut self, values: &[Vec3]) {
        if self.sum.is_empty() {
            self.sum = vec![glam::DVec3::ZERO; values.len()];
            self.sum2 = vec![glam::DVec3::ZERO; values.len()];
        }
        for (k, v) in values.iter().enumerate() {
            let v = v.as_dvec3();
            self.sum[k] += v;
            self.sum2[k] += v * v;
        }
        self.n += 1;
    }

    fn mean(&self, k: usize) -> glam::DVec3 {
        self.sum[k] / self.n as f64
    }

    fn std_error(&self, k: usize) -> glam::DVec3 {
        let n = self.n as f64;
        let m = self.mean(k);
        ((self.sum2[k] / n - m * m).max(glam::DVec3::ZERO) * (n / (n - 1.0)) / n).map(f64::sqrt)
    }
}

/// Three test points at the origin of a ground plane (normal +Y) with a sphere to one side:
/// a diffuse point, a glossy one, and a diffuse point on a tilted surface.
fn test_points() -> (Vec<SurfacePoint>, Bvh) {
    let bvh = Bvh::new(sphere_mesh(Vec3::new(1.2, 1.0, 0.3), 0.8));
    let points = vec![
        SurfacePoint::new(
            Vec3::ZERO,
            Vec3::Y,
            Vec3::new(-0.5, 1.0, 0.3),
            Material::lambert(Vec3::new(0.8, 0.6, 0.4)),
        ),
        SurfacePoint::new(
            Vec3::ZERO,
            Vec3::Y,
            Vec3::new(-0.6, 0.8, 0.2),
            Material::dielectric(Vec3::new(0.7, 0.5, 0.3), 0.35),
        ),
        SurfacePoint::new(
            Vec3::new(0.0, 0.0, -0.5),
            Vec3::new(0.4, 1.0, 0.0),
            Vec3::new(0.0, 1.0, 0.8),
            Material::lambert(Vec3::splat(0.6)),
        ),
    ];
    (points, bvh)
}

// ---------------------------------------------------------------------------------------------
// Resampling

#[test]
fn resampling_schemes_are_unbiased() {
    // E[offspring of i] = N W_i for every scheme: z-tests of the mean counts over R draws.
    let vectors: [&[f32]; 3] = [
        &[0.1, 2.0, 0.3, 0.0, 1.7, 0.05, 0.9, 3.2],
        &[5.0, 0.0, 0.01, 0.2, 0.0],
        &[
            1.0, 1.1, 0.9, 1.05, 0.95, 1.0, 1.2, 0.8, 1.0, 1.0, 0.7, 1.3, 1.0, 1.0, 0.9, 1.1,
        ],
    ];
    let schemes = [
        ResamplingScheme::Systematic,
        ResamplingScheme::Stratified,
        ResamplingScheme::Residual,
    ];
    let reps = 40_000u32;
    let tests: usize = schemes.len() * vectors.iter().map(|v| v.len()).sum::<usize>();
    let z_crit = sidak_z(1e-3, tests);
    for scheme in schemes {
        for (vi, w) in vectors.iter().enumerate() {
            let n = w.len();
            let total: f64 = w.iter().map(|&x| x as f64).sum();
            let mut sum = vec![0f64; n];
            let mut sum2 = vec![0f64; n];
            let mut ancestors = vec![0u32; n];
            for r in 0..reps {
                let mut rng = SampleRng::new(7, vi as u32, r, 0);
                assert!(resample::resample(scheme, w, &mut rng, &mut ancestors));
                let mut counts = vec![0u32; n];
                for &a in &ancestors {
                    counts[a as usize] += 1;
                }
                assert_eq!(counts.iter().sum::<u32>() as usize, n);
                for i in 0..n {
                    sum[i] += counts[i] as f64;
                    sum2[i] += (counts[i] as f64).powi(2);
                }
            }
            for i in 0..n {
                let expected = n as f64 * w[i] as f64 / total;
                let mean = sum[i] / reps as f64;
                let var = (sum2[i] / reps as f64 - mean * mean).max(0.0);
                if var < 1e-12 {
                    // Deterministic count (an integer share, or zero weight): exactly N W_i.
                    assert!(
                        (mean - expected).abs() < 1e-4,
                        "{scheme:?} vector {vi} index {i}: always {mean}, expected {expected}"
                    );
                    continue;
                }
                let z = (mean - expected) / (var / reps as f64).sqrt();
                assert!(
                    z.abs() < z_crit,
                    "{scheme:?} vector {vi} index {i}: mean count {mean} vs N·W = {expected} \
                     (z = {z:.2}, limit {z_crit:.2})"
                );
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Metropolis-Hastings invariance

/// Exact samples of π ∝ lum(f cos L)·[V] for a grey BRDF, by rejection from the environment
/// distribution: accept with probability f̄ cos(ω)·V(ω) / bound.
fn exact_target_samples(
    p: &SurfacePoint,
    bvh: &Bvh,
    input: &FrameInput<'_>,
    aware: bool,
    bound: f32,
    count: usize,
    key: u32,
) -> Vec<Vec3> {
    (0..count)
        .into_par_iter()
        .map(|k| {
            let mut rng = SampleRng::new(key, 0, k as u32, 0);
            loop {
                let s = input.distribution.sample(rng.next_vec2());
                let f = kernel::f_cos(p, s.direction).x;
                assert!(f <= bound, "rejection bound {bound} exceeded by {f}");
                if rng.next_f32() * bound < f && (!aware || visible(p, bvh, s.direction)) {
                    return s.direction;
                }
            }
        })
        .collect()
}

/// Two-sample chi-square statistic and degrees of freedom of two equal-size sets of texel
/// indices (bins with fewer than 10 expected entries pooled).
fn two_sample_chi2(a: &[u32], b: &[u32], bins: usize) -> (f64, f64) {
    let mut ca = vec![0f64; bins];
    let mut cb = vec![0f64; bins];
    for &x in a {
        ca[x as usize] += 1.0;
    }
    for &x in b {
        cb[x as usize] += 1.0;
    }
    let (mut chi2, mut df) = (0.0, -1.0);
    let (mut pool_a, mut pool_b) = (0.0, 0.0);
    for k in 0..bins {
        if ca[k] + cb[k] < 20.0 {
            pool_a += ca[k];
            pool_b += cb[k];
            continue;
        }
        chi2 += (ca[k] - cb[k]).powi(2) / (ca[k] + cb[k]);
        df += 1.0;
    }
    if pool_a + pool_b >= 20.0 {
        chi2 += (pool_a - pool_b).powi(2) / (pool_a + pool_b);
        df += 1.0;
    }
    (chi2, df)
}

#[test]
fn every_mh_kernel_leaves_its_target_invariant() {
    // Start from exact samples of π (unshadowed, or with V behind a sphere), apply three moves
    // of one kernel, and compare the texel histogram with independent exact samples.
    let (w, h) = (16u32, 8u32);
    let env = EnvFrame::new(
        0,
        0.0,
        w,
        h,
        (0..w * h)
            .map(|k| {
                let (i, j) = (k % w, k / w);
                let bright = (i == 3 && j == 2) || (i == 10 && j == 3);
                Vec3::splat(if bright {
                    20.0
                } else {
                    0.5 + 0.3 * ((i * 7 + j * 3) % 5) as f32
                })
            })
            .collect(),
    );
    let dist = EnvDistribution::new(&env);
    let input = FrameInput {
        env: &env,
        distribution: &dist,
        position: 0,
    };
    let occluder = Bvh::new(sphere_mesh(Vec3::new(0.8, 1.2, 0.0), 0.7));
    let lambert = SurfacePoint::new(
        Vec3::ZERO,
        Vec3::Y,
        Vec3::new(0.3, 1.0, 0.2),
        Material::lambert(Vec3::splat(0.7)),
    );
    let glossy = SurfacePoint::new(
        Vec3::ZERO,
        Vec3::new(0.2, 1.0, 0.1),
        Vec3::new(-0.7, 0.6, 0.2),
        Material::dielectric(Vec3::splat(0.5), 0.45),
    );
    // Rejection bounds: max of f̄ cos over a dense grid, with margin (checked on every draw).
    let bound = |p: &SurfacePoint| {
        let mut m = 0.0f32;
        for a in 0..400 {
            for b in 0..200 {
                let d = latlong::uv_to_direction(Vec2::new(a as f32 / 400.0, b as f32 / 200.0));
                m = m.max(kernel::f_cos(p, d).x);
            }
        }
        1.5 * m
    };
    let kernels = [
        (MoveKind::RandomWalk, 25.0f32),
        (MoveKind::RandomWalk, 4.0),
        (MoveKind::Environment, 0.0),
        (MoveKind::Brdf, 0.0),
    ];
    let count = 60_000usize;
    let cases = 2 * 2 * kernels.len();
    let alpha = 1.0 - (1.0 - 1e-3f64).powf(1.0 / cases as f64);
    let mut case = 0u32;
    let empty = Bvh::new(TriangleMesh::new());
    for (name, p) in [("lambert", &lambert), ("glossy", &glossy)] {
        let b = bound(p);
        for aware in [false, true] {
            let bvh = if aware { &occluder } else { &empty };
            let texel = |d: &Vec3| {
                let (i, j) = latlong::direction_to_texel(*d, w, h);
                j * w + i
            };
            let reference: Vec<u32> = exact_target_samples(p, bvh, &input, aware, b, count, 1)
                .iter()
                .map(texel)
                .collect();
            let start = exact_target_samples(p, bvh, &input, aware, b, count, 2);
            // Power check: π differs clearly from the environment distribution alone.
            let env_only: Vec<u32> = (0..count)
                .map(|k| {
                    let s = dist.sample(SampleRng::new(3, 0, k as u32, 0).next_vec2());
                    texel(&s.direction)
                })
                .collect();
            let (chi_env, df_env) = two_sample_chi2(&reference, &env_only, (w * h) as usize);
            assert!(
                chi_env > 10.0 * df_env,
                "{name}: the test would not see a wrong target"
            );
            for &(kind, walk_deg) in &kernels {
                case += 1;
                let ctx = MoveContext::new(p, &input, bvh, aware, walk_deg.to_radians(), 0.25);
                let (moved, accepted): (Vec<u32>, Vec<u32>) = start
                    .par_iter()
                    .enumerate()
                    .map(|(k, &d)| {
                        let mut x = Particle::at(p, &input, d);
                        x.visibility = kernel::Visibility::from_visible(visible(p, bvh, d));
                        let mut rng = SampleRng::new(4, case, k as u32, 0);
                        let mut acc = 0;
                        for _ in 0..3 {
                            acc += kernel::mh_move(kind, &ctx, &mut x, &mut rng).accepted as u32;
                        }
                        (texel(&x.wi), acc)
                    })
                    .unzip();
                let rate = accepted.iter().sum::<u32>() as f64 / (3 * count) as f64;
                assert!(
                    rate > 0.05,
                    "{name} aware={aware} {kind:?} {walk_deg}°: acceptance {rate} too low to test"
                );
                let (chi2, df) = two_sample_chi2(&reference, &moved, (w * h) as usize);
                let limit = ChiSquared::new(df).unwrap().inverse_cdf(1.0 - alpha);
                assert!(
                    chi2 < limit,
                    "{name} aware={aware} {kind:?} {walk_deg}°: chi2 = {chi2:.1} > {limit:.1} \
                     (df {df}, acceptance {rate:.2})"
                );
            }
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Consistency

#[test]
fn static_environment_error_shrinks_as_particles_grow() {
    let (points, bvh) = test_points();
    let env = sky_map(128, 64, Vec2::new(0.62, 0.3), 2000.0, None);
    let truth: Vec<Vec3> = points.iter().map(|p| reference(p, &bvh, &env, 4)).collect();
    let frames = 8;
    let mut errors = Vec::new();
    for spp in [4u32, 16, 64] {
        let mut sq = 0.0f64;
        let seeds = 16;
        run_filters(
            &points,
            &bvh,
            Run {
                frames,
                seeds,
                spp,
                options: PfOptions::default(),
            },
            |_| env.clone(),
            |t, _, out, _| {
                if t == frames - 1 {
                    for (v, r) in out.iter().zip(&truth) {
                        sq += ((*v - *r) / *r).length_squared() as f64 / 3.0;
                    }
                }
            },
        );
        errors.push((sq / (seeds as f64 * points.len() as f64)).sqrt());
    }
    println!("relative RMSE at N = 4, 16, 64: {errors:?}");
    assert!(
        errors[1] < 0.75 * errors[0] && errors[2] < 0.75 * errors[1],
        "error does not shrink with N: {errors:?}"
    );
    assert!(errors[2] < 0.05, "relative RMSE at N = 64: {}", errors[2]);
}

/// A sun moving along `u` by `speed` per frame (starting at u = 0.55, v = 0.3).
fn moving_sun(t: u32, speed: f32) -> EnvFrame {
    sky_map(
        128,
        64,
        Vec2::new((0.55 + speed * t as f32).fract(), 0.3),
        2000.0,
        None,
    )
}

/// Checks the seed mean at the frames in `checks` against the quadrature reference within
/// `k σ` (Šidák over frames, points and channels); returns the worst |bias| / σ.
fn check_unbiased(
    label: &str,
    checks: &[u32],
    frames: u32,
    speed: f32,
    seeds: u32,
    options: PfOptions,
) -> f64 {
    let (points, bvh) = test_points();
    let mut stats: Vec<SeedStats> = vec![SeedStats::default(); checks.len()];
    run_filters(
        &points,
        &bvh,
        Run {
            frames,
            seeds,
            spp: 16,
            options,
        },
        |t| moving_sun(t, speed),
        |t, _, out, _| {
            if let Some(c) = checks.iter().position(|&f| f == t) {
                stats[c].push(out);
            }
        },
    );
    let z = sidak_z(1e-3, checks.len() * points.len() * 3);
    let mut worst = 0.0f64;
    for (c, &t) in checks.iter().enumerate() {
        let env = moving_sun(t, speed);
        let (mut frame_worst, mut rel_bias, mut rel_sd) = (0.0f64, 0.0f64, 0.0f64);
        for (k, p) in points.iter().enumerate() {
            let truth = reference(p, &bvh, &env, 4).as_dvec3();
            let (mean, se) = (stats[c].mean(k), stats[c].std_error(k));
            rel_bias += (mean.y - truth.y) / truth.y / points.len() as f64;
            rel_sd += se.y * (seeds as f64).sqrt() / truth.y / points.len() as f64;
            for ch in 0..3 {
                let tol = z * se[ch] + 2e-3 * truth[ch];
                let ratio = (mean[ch] - truth[ch]).abs() / se[ch].max(1e-12);
                worst = worst.max(ratio);
                frame_worst = frame_worst.max(ratio);
                assert!(
                    (mean[ch] - truth[ch]).abs() <= tol,
                    "{label}: frame {t} point {k} channel {ch}: mean {:.5} vs reference {:.5} \
                     (σ of the mean {:.5}, limit {tol:.5})",
                    mean[ch],
                    truth[ch],
                    se[ch]
                );
            }
        }
        println!(
            "{label}: frame {t}: worst |mean − reference| {frame_worst:.2} σ of the mean \
             (limit {z:.2}); mean relative bias (green) {:+.2} %, relative σ of one run {:.1} %",
            100.0 * rel_bias,
            100.0 * rel_sd
        );
    }
    worst
}

#[test]
fn moving_environment_matches_the_reference_at_frames_1_10_100() {
    let d = PfOptions::default();
    let variants = [
        ("default", d),
        (
            "few births",
            PfOptions {
                birth_fraction: 0.375,
                ..d
            },
        ),
        (
            "residual resampling",
            PfOptions {
                resampling: ResamplingScheme::Residual,
                ..d
            },
        ),
        (
            "stratified, K = 2",
            PfOptions {
                resampling: ResamplingScheme::Stratified,
                moves: 2,
                ..d
            },
        ),
    ];
    for (label, options) in variants {
        let worst = check_unbiased(label, &[1, 10, 100], 101, 0.002, 16, options);
        println!("{label}: worst |mean − reference| = {worst:.2} σ");
    }
}

#[test]
fn no_drift_over_1000_frames_of_a_slowly_moving_sun() {
    // 64 seeds: the blocked part of these points is a small patch of sky behind the sphere that
    // few particles visit, so its spread across seeds is heavy-tailed and 16 seeds understate
    // it. (Measured at the glossy point: +0.9 % ± 0.3 % at frames 500 and 750, within the
    // limit; the particles under-visit that patch.)
    let worst = check_unbiased(
        "1000 frames",
        &[250, 500, 750, 999],
        1000,
        0.0004,
        64,
        PfOptions::default(),
    );
    println!("worst |mean − reference| over frames 250…999 = {worst:.2} σ");
}

// ---------------------------------------------------------------------------------------------
// Abrupt change

#[test]
fn error_recovers_within_a_few_frames_after_a_light_switches_on() {
    // A steady sun; at frame 20 a bright orange area light switches on far from the sun. A
    // sphere hides the light from some points and not from others, so the particles must reach
    // the light (its colour and visibility) for the estimate to be right. The relative RMSE over
    // seeds and points must come back, and stay, within 1.5× its post-switch steady level
    // (frames 40–59) from frame 20 + RECOVERY_FRAMES on. (Measured: 4 frames with the defaults,
    // which move a quarter of the particles per frame and give half as many births as
    // particles — more where the last frame's new light asks for them; 2 frames with every
    // particle moving and 3N/8 births; 5 without births.)
    const RECOVERY_FRAMES: u32 = 4;
    let on_at = 20;
    let sun_uv = Vec2::new(0.62, 0.3);
    let light_uv = Vec2::new(0.12, 0.38);
    let light = (light_uv, Vec3::new(1000.0, 400.0, 100.0));
    let env_at = |t: u32| sky_map(128, 64, sun_uv, 2000.0, (t >= on_at).then_some(light));
    // The light's centre direction; the sphere sits 1.5 units along it from the middle point.
    let light_dir = latlong::uv_to_direction(light_uv + Vec2::new(3.0 / 128.0, 1.5 / 64.0));
    let bvh = Bvh::new(sphere_mesh(
        Vec3::new(0.35, 0.0, 0.0) + 1.5 * light_dir,
        0.2,
    ));
    let points: Vec<SurfacePoint> = (0..8)
        .map(|k| {
            let a = k as f32 * 0.8;
            let n = Vec3::new(0.5 * a.cos(), 1.0, 0.5 * a.sin());
            let material = if k % 2 == 0 {
                Material::lambert(Vec3::new(0.7, 0.6, 0.5))
            } else {
                Material::dielectric(Vec3::new(0.6, 0.6, 0.6), 0.5)
            };
            SurfacePoint::new(
                Vec3::new(0.1 * k as f32, 0.0, 0.0),
                n,
                Vec3::new(0.2, 1.0, 0.5),
                material,
            )
        })
        .collect();
    let before: Vec<Vec3> = points
        .iter()
        .map(|p| reference(p, &bvh, &env_at(0), 4))
        .collect();
    let after: Vec<Vec3> = points
        .iter()
        .map(|p| reference(p, &bvh, &env_at(on_at), 4))
        .collect();
    // Per point: the share of the final value the light adds, and the fraction of the light's
    // unshadowed contribution that the sphere hides.
    let empty = Bvh::new(TriangleMesh::new());
    let (mut share, mut hidden) = (Vec::new(), Vec::new());
    for (k, p) in points.iter().enumerate() {
        let lit = luminance(after[k]) - luminance(before[k]);
        let unshadowed = luminance(
            reference(p, &empty, &env_at(on_at), 4) - reference(p, &empty, &env_at(0), 4),
        );
        share.push(lit / luminance(after[k]));
        hidden.push(1.0 - lit / unshadowed);
    }
    println!("light's share per point {share:.2?}; fraction of it hidden {hidden:.2?}");
    // The light matters, and the sphere hides most of it from some points but not from others.
    assert!(
        (0..points.len()).any(|k| share[k] > 0.5 && hidden[k] < 0.35),
        "{share:?} {hidden:?}"
    );
    assert!(
        hidden.iter().filter(|&&h| h > 0.6).count() >= 2,
        "{hidden:?}"
    );
    let frames = 60;
    let seeds = 32;
    let mut sq = vec![0.0f64; frames as usize];
    run_filters(
        &points,
        &bvh,
        Run {
            frames,
            seeds,
            spp: 8,
            options: PfOptions::default(),
        },
        env_at,
        |t, _, out, _| {
            let truth = if t >= on_at { &after } else { &before };
            for (v, r) in out.iter().zip(truth) {
                sq[t as usize] += ((*v - *r) / *r).length_squared() as f64 / 3.0;
            }
        },
    );
    let rel: Vec<f64> = sq
        .iter()
        .map(|s| (s / (seeds as f64 * points.len() as f64)).sqrt())
        .collect();
    let steady = rel[40..60].iter().sum::<f64>() / 20.0;
    // The first frame from which the error stays within 1.5× the steady level.
    let recovered = (on_at..frames)
        .find(|&t| rel[t as usize..].iter().all(|&e| e <= 1.5 * steady))
        .expect("never recovers");
    println!(
        "relative RMSE: before {:.4}, steady after {:.4}; recovered {} frames after the switch; \
         frames 18..30: {:.3?}",
        rel[10..20].iter().sum::<f64>() / 10.0,
        steady,
        recovered - on_at,
        &rel[18..30]
    );
    assert!(
        recovered - on_at <= RECOVERY_FRAMES,
        "took {} frames to recover (limit {RECOVERY_FRAMES}); {:.3?}",
        recovered - on_at,
        &rel[on_at as usize..]
    );
}

// ---------------------------------------------------------------------------------------------
// The Estimator contract

#[test]
fn images_are_deterministic_across_thread_counts_and_reinitialise_on_resize() {
    let load = |size| {
        Scene::load(
            "builtin:sphere-plane",
            &LoadOptions {
                size: Some((size, size)),
                ..Default::default()
            },
        )
        .expect("built-in scene")
    };
    let (scene, small) = (load(24), load(16));
    let points = ShadingPoints::build(&scene, 2);
    let small_points = ShadingPoints::build(&small, 1);
    let envs: Vec<EnvFrame> = (0..4).map(|t| moving_sun(t, 0.01)).collect();
    let dists: Vec<EnvDistribution> = envs.iter().map(EnvDistribution::new).collect();
    let input = |t: usize| FrameInput {
        env: &envs[t],
        distribution: &dists[t],
        position: t as u32,
    };
    for moves in [1, 3] {
        let options = PfOptions {
            moves,
            ..PfOptions::default()
        };
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                let mut pf = ParticleFilter::with_options(config(8, 32, 5), options);
                let images: Vec<Vec<Vec3>> = (0..3)
                    .map(|t| pf.render(&points, scene.bvh(), &input(t)).0.pixels)
                    .collect();
                // A different set of points: the state starts afresh at this frame.
                let resized = pf.render(&small_points, small.bvh(), &input(3)).0.pixels;
                (images, resized, pf.last_stats())
            })
        };
        let (one, resized_one, stats_one) = run(1);
        let (two, resized_two, stats_two) = run(2);
        assert_eq!(one, two, "moves={moves}");
        assert_eq!(resized_one, resized_two);
        assert_eq!(stats_one, stats_two);
        assert_eq!(
            stats_one.initialised_points, stats_one.surface_points,
            "a resize reinitialises every point"
        );
        let mut fresh = ParticleFilter::with_options(config(8, 32, 5), options);
        assert_eq!(
            fresh.render(&small_points, small.bvh(), &input(3)).0.pixels,
            resized_one
        );
        assert!(
            one[2]
                .iter()
                .all(|v| v.is_finite() && v.min_element() >= 0.0)
        );
        assert!(one[1] != one[2], "the filter moves on between frames");
        assert_eq!(fresh.name(), "pf");
    }
}
