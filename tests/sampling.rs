//! Statistical tests of the importance samplers in `dynibl::sampling`: chi-square goodness of fit
//! of every sampler against its own pdf (Šidák-corrected over the whole file), normalisation,
//! round trips, pdf/radiance consistency and exact small cases.

use dynibl::frame::{EnvFrame, luminance};
use dynibl::sampling::alias::{AliasTable, AliasTable2D};
use dynibl::sampling::cosine::NormalCell;
use dynibl::sampling::distribution::{Distribution1D, Distribution2D, Sample2D};
use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use dynibl::sampling::latlong::{direction_to_texel, direction_to_uv, uv_to_direction};
use dynibl::sampling::rng::SampleRng;
use glam::{Vec2, Vec3};
use statrs::distribution::{ChiSquared, ContinuousCDF};
use std::f64::consts::PI;

mod common;

/// Every chi-square test in this file: 8 environment fits (2 maps × 2 samplers × plain and
/// compensated), 9 of the cosine-bounded tables (3 maps × 3 normals), Distribution2D,
/// AliasTable2D, AliasTable and Distribution1D.
const CHI2_TESTS: u32 = 27;
/// The false-alarm probability of the whole file.
const ALPHA_TOTAL: f64 = 0.01;

/// The significance level of one test, Šidák-corrected: `1 − (1 − α)^(1/m)`.
fn alpha_per_test() -> f64 {
    1.0 - (1.0 - ALPHA_TOTAL).powf(1.0 / CHI2_TESTS as f64)
}

/// Pearson's chi-square test of observed counts against expected probabilities. Cells expected
/// to get fewer than 5 samples are pooled (and the pool merged into the next-smallest cell if it
/// is still under 5); a sample in a cell of probability 0 fails at once.
fn chi_square(name: &str, observed: &[u64], expected_prob: &[f64]) {
    assert_eq!(observed.len(), expected_prob.len());
    let n: u64 = observed.iter().sum();
    let (mut counts, mut expected) = (Vec::new(), Vec::new());
    for (&o, &p) in observed.iter().zip(expected_prob) {
        let e = p * n as f64;
        if e <= 0.0 {
            assert_eq!(o, 0, "{name}: {o} samples in a cell of probability 0");
        } else {
            counts.push(o as f64);
            expected.push(e);
        }
    }
    let (chi2, dof) = common::chi_square(&counts, &expected);
    assert!(dof >= 1, "{name}: fewer than two cells to compare");
    let dof = dof as f64;
    let p_value = 1.0 - ChiSquared::new(dof).unwrap().cdf(chi2);
    assert!(
        p_value >= alpha_per_test(),
        "{name}: chi2 = {chi2:.1} with {dof} dof, p = {p_value:.2e} < {:.2e}",
        alpha_per_test()
    );
}

/// Sorted, deduplicated breakpoints: the interval ends plus every grid line strictly inside.
fn breakpoints(a: f64, b: f64, grid: impl Iterator<Item = f64>) -> Vec<f64> {
    let mut v = vec![a, b];
    v.extend(grid.filter(|&x| x > a && x < b));
    v.sort_by(f64::total_cmp);
    v.dedup();
    v
}

/// Midpoint quadrature of `f` over the rectangle `[x0,x1]×[y0,y1]`, on a partition refined to
/// the lines of the grid (where a piecewise-constant `f` may jump) and then `refine`×`refine`
/// finer, so it is exact for functions constant on the grid's cells.
fn integrate_rect(
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
    x_lines: &[f64],
    y_lines: &[f64],
    refine: usize,
    f: &dyn Fn(f64, f64) -> f64,
) -> f64 {
    let xs = breakpoints(x0, x1, x_lines.iter().copied());
    let ys = breakpoints(y0, y1, y_lines.iter().copied());
    let mut sum = 0.0;
    for yw in ys.windows(2) {
        for xw in xs.windows(2) {
            let (dx, dy) = (
                (xw[1] - xw[0]) / refine as f64,
                (yw[1] - yw[0]) / refine as f64,
            );
            for b in 0..refine {
                for a in 0..refine {
                    let x = xw[0] + (a as f64 + 0.5) * dx;
                    let y = yw[0] + (b as f64 + 0.5) * dy;
                    sum += f(x, y) * dx * dy;
                }
            }
        }
    }
    sum
}

// ---------------------------------------------------------------------------------------------
// Environment maps and the sphere binning
// ---------------------------------------------------------------------------------------------

/// Texel centre direction angles of a `w × h` map.
fn texel_angles(i: u32, j: u32, w: u32, h: u32) -> (f32, f32) {
    let phi = 2.0 * std::f32::consts::PI * (i as f32 + 0.5) / w as f32;
    let theta = std::f32::consts::PI * (j as f32 + 0.5) / h as f32;
    (phi, theta)
}

/// A smooth sky: brighter towards +Y and one side, with different colour channels.
fn smooth_map(w: u32, h: u32) -> EnvFrame {
    let mut texels = Vec::with_capacity((w * h) as usize);
    for j in 0..h {
        for i in 0..w {
            let (phi, theta) = texel_angles(i, j, w, h);
            let base = 0.4 + 0.5 * theta.cos().max(0.0) + 0.25 * (phi.sin() * theta.sin());
            texels.push(Vec3::new(
                base * 1.2,
                base,
                base * (0.8 + 0.3 * (2.0 * phi).cos()),
            ));
        }
    }
    EnvFrame::new(0, 0.0, w, h, texels)
}

/// Sky of radiance about 1 with a one-texel sun 10⁵ times brighter at `sun`.
fn sun_map(w: u32, h: u32, sun: (u32, u32)) -> EnvFrame {
    let mut texels = Vec::with_capacity((w * h) as usize);
    for j in 0..h {
        for i in 0..w {
            let (phi, theta) = texel_angles(i, j, w, h);
            let sky = Vec3::new(0.8, 1.0, 1.3) * (0.9 + 0.1 * (3.0 * phi).sin() * theta.sin());
            texels.push(if (i, j) == sun { sky * 1.0e5 } else { sky });
        }
    }
    EnvFrame::new(0, 0.0, w, h, texels)
}

/// Chi-square map size: texel edges do not line up with every bin edge, so bins cut texels.
const MAP_W: u32 = 80;
const MAP_H: u32 = 40;
/// Straddles the φ-bin edge 11/32 and the cos θ-bin edge 0.5.
const SUN: (u32, u32) = (27, 13);
/// The sphere's bins: uniform in φ and in cos θ, so equal in solid angle.
const BINS_PHI: usize = 32;
const BINS_Z: usize = 16;

fn sphere_bin(d: Vec3) -> usize {
    let u = direction_to_uv(d).x as f64;
    let bu = ((u * BINS_PHI as f64) as usize).min(BINS_PHI - 1);
    let z = (1.0 - d.y as f64) / 2.0;
    let bz = ((z * BINS_Z as f64) as usize).min(BINS_Z - 1);
    bz * BINS_PHI + bu
}

/// The direction at azimuth fraction `u = φ/2π` and `z = cos θ`.
fn direction_from_u_z(u: f64, z: f64) -> Vec3 {
    let s = (1.0 - z * z).max(0.0).sqrt();
    let phi = 2.0 * PI * u;
    Vec3::new((phi.sin() * s) as f32, z as f32, (-phi.cos() * s) as f32)
}

/// Probability of every sphere bin under `pdf` (in solid angle, dω = dφ dz), by quadrature on
/// partitions refined to the map's texel edges.
fn sphere_bin_probabilities(pdf: &dyn Fn(Vec3) -> f32, w: u32, h: u32) -> Vec<f64> {
    let u_lines: Vec<f64> = (0..=w).map(|i| i as f64 / w as f64).collect();
    let z_lines: Vec<f64> = (0..=h).map(|j| (PI * j as f64 / h as f64).cos()).collect();
    let mut p = vec![0.0; BINS_PHI * BINS_Z];
    for bz in 0..BINS_Z {
        // Bin bz covers z = cos θ from 1 − 2bz/B down to 1 − 2(bz+1)/B.
        let z_hi = 1.0 - 2.0 * bz as f64 / BINS_Z as f64;
        let z_lo = 1.0 - 2.0 * (bz + 1) as f64 / BINS_Z as f64;
        for bu in 0..BINS_PHI {
            let u0 = bu as f64 / BINS_PHI as f64;
            let u1 = (bu + 1) as f64 / BINS_PHI as f64;
            let f = |u: f64, z: f64| pdf(direction_from_u_z(u, z)) as f64 * 2.0 * PI;
            p[bz * BINS_PHI + bu] =
                integrate_rect((u0, u1), (z_lo, z_hi), &u_lines, &z_lines, 2, &f);
        }
    }
    p
}

fn all_options() -> Vec<EnvDistributionOptions> {
    let mut v = Vec::new();
    for sampler in [SamplerKind::BinarySearch, SamplerKind::Alias] {
        for compensated in [false, true] {
            v.push(EnvDistributionOptions {
                sampler,
                compensated,
                cosine: false,
            });
        }
    }
    v
}

fn env_chi_square(map_name: &str, frame: &EnvFrame, seed: u32) {
    const N: u32 = 1 << 20;
    for opts in all_options() {
        let dist = EnvDistribution::with_options(frame, opts);
        let name = format!("{map_name} {opts:?}");
        assert_eq!(dist.is_compensated(), opts.compensated, "{name}");
        let expected = sphere_bin_probabilities(&|d| dist.pdf(d), frame.width(), frame.height());
        let total: f64 = expected.iter().sum();
        assert!(
            (total - 1.0).abs() < 1e-4,
            "{name}: pdf integrates to {total}"
        );
        let mut observed = vec![0u64; expected.len()];
        for k in 0..N {
            let s = dist.sample(SampleRng::new(seed, 0, k, 0).next_vec2());
            observed[sphere_bin(s.direction)] += 1;
        }
        chi_square(&name, &observed, &expected);
    }
}

/// The cosine-bounded tables (`--env-cosine`) for three shading normals: their samples follow
/// their own pdf, which integrates to one, and few land below the normal's horizon.
fn cosine_chi_square(map_name: &str, frame: &EnvFrame, seed: u32) {
    const N: u32 = 1 << 20;
    let dist = EnvDistribution::with_options(
        frame,
        EnvDistributionOptions {
            cosine: true,
            ..Default::default()
        },
    );
    // ±Y in the level cells (the exact cosine by rows) and +Y in its grid cell too.
    for (normal, cell) in [
        (Vec3::Y, NormalCell::of(Vec3::Y)),
        (Vec3::Y, NormalCell::level_or_grid(Vec3::Y)),
        (Vec3::NEG_Y, NormalCell::level_or_grid(Vec3::NEG_Y)),
        (
            Vec3::new(0.6, 0.5, -0.62).normalize(),
            NormalCell::of(Vec3::new(0.6, 0.5, -0.62).normalize()),
        ),
        (
            Vec3::new(-0.3, -0.8, 0.5).normalize(),
            NormalCell::of(Vec3::new(-0.3, -0.8, 0.5).normalize()),
        ),
    ] {
        let name = format!("{map_name} cosine, normal {normal}, cell {}", cell.index());
        let expected =
            sphere_bin_probabilities(&|d| dist.cosine_pdf(cell, d), frame.width(), frame.height());
        let total: f64 = expected.iter().sum();
        assert!(
            (total - 1.0).abs() < 1e-4,
            "{name}: pdf integrates to {total}"
        );
        let mut observed = vec![0u64; expected.len()];
        let mut below = 0;
        for k in 0..N {
            let u = SampleRng::new(seed, 0, k, 0).next_vec2();
            let s = dist.sample_cosine(cell, u).expect("the map has radiance");
            assert_eq!(s.pdf, dist.cosine_pdf(cell, s.direction), "{name}");
            below += u32::from(s.direction.dot(normal) < 0.0);
            observed[sphere_bin(s.direction)] += 1;
        }
        // The bounds leave only the sliver within a cell's and a block's width (up to about
        // 20°) of the horizon, where the plain distribution spends a share of its samples in
        // proportion to the light below.
        let plain_below = (0..N)
            .filter(|&k| {
                let u = SampleRng::new(seed, 0, k, 0).next_vec2();
                dist.sample(u).direction.dot(normal) < 0.0
            })
            .count() as u32;
        eprintln!("{name}: {below} of {N} below the horizon, {plain_below} without the bounds");
        assert!(
            below < plain_below / 5,
            "{name}: {below} of {N} below the horizon, {plain_below} without the bounds"
        );
        chi_square(&name, &observed, &expected);
    }
}

/// A level cell's unshadowed integral `∫ L max(0, ±ω_y) dω`, against a midpoint rule on a
/// grid 8 × 8 times finer than the map's texels (exact for this map, which is constant over a
/// texel, up to the cosine's curvature across a sub-cell), and `π L` under a constant sky.
#[test]
fn level_integral_matches_quadrature() {
    let options = EnvDistributionOptions {
        cosine: true,
        ..Default::default()
    };
    let sky = EnvFrame::constant(64, 32, Vec3::new(1.0, 2.0, 0.5));
    let dist = EnvDistribution::with_options(&sky, options);
    for n in [Vec3::Y, Vec3::NEG_Y] {
        let got = dist
            .cosine_level_integral(NormalCell::level_or_grid(n))
            .unwrap();
        let want = Vec3::new(1.0, 2.0, 0.5) * std::f32::consts::PI;
        assert!(
            (got - want).abs().max_element() < 1e-5 * want.max_element(),
            "{n}: {got} vs {want}"
        );
    }
    assert_eq!(
        dist.cosine_level_integral(NormalCell::level_or_grid(Vec3::X)),
        None
    );
    assert_eq!(dist.cosine_level_integral(NormalCell::of(Vec3::Y)), None);
    for frame in [smooth_map(MAP_W, MAP_H), sun_map(MAP_W, MAP_H, SUN)] {
        let dist = EnvDistribution::with_options(&frame, options);
        let (w, h) = (frame.width(), frame.height());
        let sub = 8;
        for (n, sign) in [(Vec3::Y, 1.0f64), (Vec3::NEG_Y, -1.0)] {
            let mut sum = [0.0f64; 3];
            for j in 0..h {
                // The row's edges in cos θ, as the sampler has them.
                let edge = |j: u32| f64::from((PI * f64::from(j) / f64::from(h)).cos() as f32);
                let (top, bottom) = (edge(j), edge(j + 1));
                for i in 0..w {
                    let l = frame.texel(i, j);
                    for a in 0..sub {
                        let z = bottom + (top - bottom) * (a as f64 + 0.5) / sub as f64;
                        let d_omega = 2.0 * PI / f64::from(w) * (top - bottom) / sub as f64;
                        let c = (sign * z).max(0.0) * d_omega;
                        for (s, lc) in sum.iter_mut().zip([l.x, l.y, l.z]) {
                            *s += f64::from(lc) * c;
                        }
                    }
                }
            }
            let got = dist
                .cosine_level_integral(NormalCell::level_or_grid(n))
                .unwrap();
            for (c, (&g, &e)) in [got.x, got.y, got.z].iter().zip(&sum).enumerate() {
                assert!(
                    (f64::from(g) - e).abs() <= 1e-5 * e.abs().max(1e-12),
                    "{n} channel {c}: {g} vs quadrature {e}"
                );
            }
        }
    }
}

#[test]
fn cosine_tables_chi_square() {
    cosine_chi_square("smooth 200x100", &smooth_map(200, 100), 5);
    cosine_chi_square("sun", &sun_map(MAP_W, MAP_H, SUN), 6);
    // All zero, on fewer texels than blocks: weights by solid angle within the bounds.
    cosine_chi_square("zero 40x20", &EnvFrame::constant(40, 20, Vec3::ZERO), 7);
}

#[test]
fn env_chi_square_smooth_map() {
    env_chi_square("smooth", &smooth_map(MAP_W, MAP_H), 1);
}

#[test]
fn env_chi_square_sun_map() {
    let frame = sun_map(MAP_W, MAP_H, SUN);
    // The sun's texel must straddle bin edges for the test to see its interior.
    let c = |j: u32| (PI * j as f64 / MAP_H as f64).cos();
    assert!(c(SUN.1) > 0.5 && c(SUN.1 + 1) < 0.5);
    assert!(
        (SUN.0 as f64 / MAP_W as f64) < 11.0 / 32.0
            && ((SUN.0 + 1) as f64 / MAP_W as f64) > 11.0 / 32.0
    );
    env_chi_square("sun", &frame, 2);
}

#[test]
fn env_pdf_integrates_to_one_on_an_unaligned_grid() {
    // Plain midpoint rule on a fine (φ, cos θ) grid that knows nothing of the texels.
    for frame in [smooth_map(MAP_W, MAP_H), smooth_map(123, 61)] {
        for opts in all_options() {
            let dist = EnvDistribution::with_options(&frame, opts);
            let (nu, nz) = (512, 256);
            let mut sum = 0.0f64;
            for b in 0..nz {
                for a in 0..nu {
                    let u = (a as f64 + 0.5) / nu as f64;
                    let z = 1.0 - 2.0 * (b as f64 + 0.5) / nz as f64;
                    sum += dist.pdf(direction_from_u_z(u, z)) as f64;
                }
            }
            let integral = sum * 4.0 * PI / (nu * nz) as f64;
            assert!(
                (integral - 1.0).abs() < 3e-3,
                "{opts:?}: ∫pdf dω = {integral}"
            );
        }
    }
}

#[test]
fn env_sample_agrees_with_pdf_texel_and_radiance() {
    for frame in [
        smooth_map(MAP_W, MAP_H),
        sun_map(MAP_W, MAP_H, SUN),
        sun_map(256, 128, (10, 0)),
    ] {
        let (w, h) = (frame.width(), frame.height());
        for opts in all_options() {
            let dist = EnvDistribution::with_options(&frame, opts);
            for k in 0..20_000 {
                let s = dist.sample(SampleRng::new(3, 0, k, 0).next_vec2());
                assert!((s.direction.length() - 1.0).abs() < 1e-5);
                assert_eq!(direction_to_texel(s.direction, w, h), s.texel, "{opts:?}");
                assert_eq!(frame.radiance(s.direction), s.radiance, "{opts:?}");
                let pdf = dist.pdf(s.direction);
                assert!(
                    s.pdf > 0.0 && (pdf - s.pdf).abs() <= 1e-6 * s.pdf,
                    "{opts:?}: {pdf} vs {}",
                    s.pdf
                );
            }
        }
    }
}

#[test]
fn env_pdf_is_proportional_to_the_looked_up_radiance() {
    for frame in [smooth_map(MAP_W, MAP_H), sun_map(MAP_W, MAP_H, SUN)] {
        for sampler in [SamplerKind::BinarySearch, SamplerKind::Alias] {
            let plain = EnvDistribution::with_options(
                &frame,
                EnvDistributionOptions {
                    sampler,
                    compensated: false,
                    cosine: false,
                },
            );
            let comp = EnvDistribution::with_options(
                &frame,
                EnvDistributionOptions {
                    sampler,
                    compensated: true,
                    cosine: false,
                },
            );
            // The frame's luminance integral, summed independently over texels.
            let mut integral = 0.0f64;
            for j in 0..frame.height() {
                let dz = (PI * j as f64 / frame.height() as f64).cos()
                    - (PI * (j + 1) as f64 / frame.height() as f64).cos();
                let row: f64 = frame.row(j).iter().map(|&c| luminance(c) as f64).sum();
                integral += row * 2.0 * PI * dz / frame.width() as f64;
            }
            assert!((plain.integral() as f64 / integral - 1.0).abs() < 1e-5);
            assert!((comp.integral() as f64 / integral - 1.0).abs() < 1e-5);
            let mean = integral / (4.0 * PI);
            let mut comp_ratio: Option<f64> = None;
            for k in 0..20_000 {
                let d = uniform_sphere(SampleRng::new(4, 0, k, 0).next_vec2());
                let lum = luminance(frame.radiance(d)) as f64;
                // Plain: pdf = L̄(texel(d)) / ∫L̄ dω.
                let ratio = plain.pdf(d) as f64 * integral / lum;
                assert!(
                    (ratio - 1.0).abs() < 1e-5,
                    "{sampler:?}: pdf/L̄ off by {ratio}"
                );
                // Compensated: pdf ∝ max(0, L̄ − mean), zero below the mean.
                let excess = lum - mean;
                let pdf_c = comp.pdf(d) as f64;
                if excess < -1e-3 * mean {
                    assert_eq!(pdf_c, 0.0, "{sampler:?}: compensated pdf below the mean");
                } else if excess > 1e-3 * mean {
                    let r = pdf_c / excess;
                    let r0 = *comp_ratio.get_or_insert(r);
                    assert!(
                        (r / r0 - 1.0).abs() < 1e-3,
                        "{sampler:?}: compensated pdf/(L̄ − mean) varies"
                    );
                }
            }
            // The sun map's compensated distribution keeps the sun only; the smooth one keeps
            // the bright part of the sky, which random directions do hit.
            if frame.texel(SUN.0, SUN.1).x < 1e3 {
                assert!(comp_ratio.is_some());
            }
        }
    }
}

/// A uniform direction on the sphere.
fn uniform_sphere(u: Vec2) -> Vec3 {
    let z = 1.0 - 2.0 * u.y;
    let r = (1.0 - z * z).max(0.0).sqrt();
    let phi = 2.0 * std::f32::consts::PI * u.x;
    Vec3::new(r * phi.cos(), z, r * phi.sin())
}

#[test]
fn env_invert_round_trips() {
    for frame in [
        smooth_map(MAP_W, MAP_H),
        sun_map(MAP_W, MAP_H, SUN),
        smooth_map(1024, 512),
    ] {
        for compensated in [false, true] {
            let opts = EnvDistributionOptions {
                sampler: SamplerKind::BinarySearch,
                compensated,
                cosine: false,
            };
            let dist = EnvDistribution::with_options(&frame, opts);
            let mut worst = 0.0f32;
            for k in 0..20_000 {
                let u = SampleRng::new(5, 0, k, 0).next_vec2();
                let s = dist.sample(u);
                let back = dist
                    .invert(s.direction)
                    .expect("binary search has an inverse");
                worst = worst.max((back - u).abs().max_element());
                // And the other way: sampling the inverse gives the direction back.
                let again = dist.sample(back);
                assert!(
                    again.direction.dot(s.direction) > 1.0 - 1e-6,
                    "{compensated}"
                );
            }
            assert!(
                worst < 1e-4,
                "{}x{} compensated {compensated}: |invert(sample(u)) − u| = {worst}",
                frame.width(),
                frame.height()
            );
            let alias = EnvDistribution::with_options(
                &frame,
                EnvDistributionOptions {
                    sampler: SamplerKind::Alias,
                    compensated,
                    cosine: false,
                },
            );
            assert_eq!(alias.invert(Vec3::Y), None);
        }
    }
}

#[test]
fn all_zero_map_is_uniform_on_the_sphere() {
    let zero = EnvFrame::constant(32, 16, Vec3::ZERO);
    let mut junk = EnvFrame::constant(32, 16, Vec3::new(-1.0, -2.0, -3.0));
    junk.texels_mut()[7] = Vec3::splat(f32::NAN);
    junk.texels_mut()[9] = Vec3::splat(f32::INFINITY);
    let inv_4pi = (1.0 / (4.0 * PI)) as f32;
    for frame in [zero, junk] {
        for opts in all_options() {
            let dist = EnvDistribution::with_options(&frame, opts);
            assert_eq!(dist.integral(), 0.0);
            assert!(!dist.is_compensated());
            let (mut sum_y, mut sum_y2) = (0.0f64, 0.0f64);
            let n = 100_000;
            for k in 0..n {
                let u = SampleRng::new(6, 0, k, 0).next_vec2();
                let s = dist.sample(u);
                assert!((s.pdf / inv_4pi - 1.0).abs() < 1e-5, "{opts:?}: {}", s.pdf);
                let d = uniform_sphere(u);
                assert!((dist.pdf(d) / inv_4pi - 1.0).abs() < 1e-5);
                sum_y += s.direction.y as f64;
                sum_y2 += (s.direction.y as f64).powi(2);
            }
            // Uniform on the sphere: E[cos θ] = 0, E[cos²θ] = 1/3 (uniform in θ would give 1/2).
            let (m1, m2) = (sum_y / n as f64, sum_y2 / n as f64);
            assert!(
                m1.abs() < 0.01 && (m2 - 1.0 / 3.0).abs() < 0.01,
                "{opts:?}: {m1} {m2}"
            );
        }
    }
}

#[test]
fn constant_map_falls_back_from_compensation() {
    let frame = EnvFrame::constant(64, 32, Vec3::splat(2.0));
    let dist = EnvDistribution::with_options(
        &frame,
        EnvDistributionOptions {
            sampler: SamplerKind::Alias,
            compensated: true,
            cosine: false,
        },
    );
    assert!(!dist.is_compensated());
    assert!((dist.integral() / (8.0 * std::f32::consts::PI) - 1.0).abs() < 1e-5);
    assert!((dist.pdf(Vec3::X) * 4.0 * std::f32::consts::PI - 1.0).abs() < 1e-5);
}

// ---------------------------------------------------------------------------------------------
// Generic 1-D / 2-D distributions and alias tables
// ---------------------------------------------------------------------------------------------

#[test]
fn distribution_1d_exact_cases() {
    let d = Distribution1D::new(&[1.0, 3.0]);
    assert_eq!(d.integral(), 2.0);
    assert_eq!(d.len(), 2);
    assert_eq!(d.cdf(), &[0.0, 0.25, 1.0]);
    let (x, pdf, i) = d.sample(0.125);
    assert!((x - 0.25).abs() < 1e-7 && pdf == 0.5 && i == 0);
    let (x, pdf, i) = d.sample(0.625);
    assert!((x - 0.75).abs() < 1e-7 && pdf == 1.5 && i == 1);
    assert_eq!(d.sample_discrete(0.1), (0, 0.25, 0.4));
    assert_eq!((d.pdf(0.2), d.pdf(0.9)), (0.5, 1.5));
    assert!((d.invert(0.75) - 0.625).abs() < 1e-7);
    // Negative and non-finite values are zero; all-zero is uniform.
    let d = Distribution1D::new(&[-1.0, f32::NAN, 2.0, f32::INFINITY]);
    assert_eq!(d.func(), &[0.0, 0.0, 2.0, 0.0]);
    assert_eq!(d.sample(0.3).2, 2);
    assert_eq!(d.pdf(0.6), 4.0);
    let z = Distribution1D::new(&[0.0; 5]);
    let (x, pdf, _) = z.sample(0.37);
    assert!((x - 0.37).abs() < 1e-6 && pdf == 1.0 && z.integral() == 0.0);
}

#[test]
fn distribution_2d_exact_cases() {
    // Rows [1, 3] and [2, 2]: row means 2 and 2, ∫∫f = 2.
    let d = Distribution2D::new(&[1.0, 3.0, 2.0, 2.0], 2, 2);
    assert_eq!(d.integral(), 2.0);
    assert_eq!(d.marginal().func(), &[2.0, 2.0]);
    let s = d.sample(Vec2::new(0.625, 0.25));
    assert_eq!(s.texel, (1, 0));
    assert!((s.uv - Vec2::new(0.75, 0.25)).abs().max_element() < 1e-7);
    assert!((s.frac - Vec2::new(0.5, 0.5)).abs().max_element() < 1e-7);
    assert_eq!(s.pdf_uv, 1.5);
    assert_eq!(d.pdf(Vec2::new(0.1, 0.1)), 0.5);
    assert_eq!(d.pdf(Vec2::new(0.1, 0.9)), 1.0);
    assert!(
        (d.invert(Vec2::new(0.75, 0.25)) - Vec2::new(0.625, 0.25))
            .abs()
            .max_element()
            < 1e-7
    );
    let a = AliasTable2D::new(&[1.0, 3.0, 2.0, 2.0], 2, 2);
    assert_eq!(a.integral(), 2.0);
    assert_eq!(
        (a.pdf(Vec2::new(0.9, 0.1)), a.pdf(Vec2::new(0.3, 0.7))),
        (1.5, 1.0)
    );
}

#[test]
fn alias_table_exact_case() {
    let t = AliasTable::new(&[1.0, 3.0]);
    assert_eq!((t.pmf(0), t.pmf(1), t.pmf(2)), (0.25, 0.75, 0.0));
    assert_eq!(t.sample(0.1), (0, 0.25, 0.4));
    assert_eq!(t.sample(0.9).0, 1);
}

/// A 7×5 test function with a zero texel, a bright texel and a zero row.
fn test_grid() -> (Vec<f32>, u32, u32) {
    let (w, h) = (7u32, 5u32);
    let mut f: Vec<f32> = (0..w * h)
        .map(|k| 0.5 + ((k * 7919) % 13) as f32 / 4.0)
        .collect();
    f[3] = 0.0;
    f[17] = 40.0;
    for x in &mut f[(3 * w) as usize..(4 * w) as usize] {
        *x = 0.0;
    }
    (f, w, h)
}

fn uv_chi_square(
    name: &str,
    w: u32,
    h: u32,
    pdf: &dyn Fn(Vec2) -> f32,
    sample: &dyn Fn(Vec2) -> Sample2D,
) {
    const B: usize = 16;
    const N: u32 = 1 << 20;
    let u_lines: Vec<f64> = (0..=w).map(|i| i as f64 / w as f64).collect();
    let v_lines: Vec<f64> = (0..=h).map(|j| j as f64 / h as f64).collect();
    let mut expected = vec![0.0; B * B];
    for b in 0..B {
        for a in 0..B {
            let f = |x: f64, y: f64| pdf(Vec2::new(x as f32, y as f32)) as f64;
            let (x0, x1) = (a as f64 / B as f64, (a + 1) as f64 / B as f64);
            let (y0, y1) = (b as f64 / B as f64, (b + 1) as f64 / B as f64);
            expected[b * B + a] = integrate_rect((x0, x1), (y0, y1), &u_lines, &v_lines, 2, &f);
        }
    }
    let total: f64 = expected.iter().sum();
    assert!((total - 1.0).abs() < 1e-5, "{name}: ∫pdf = {total}");
    let mut observed = vec![0u64; B * B];
    for k in 0..N {
        let s = sample(SampleRng::new(7, 0, k, 0).next_vec2());
        assert_eq!(pdf(s.uv), s.pdf_uv, "{name}");
        assert!(s.frac.cmpge(Vec2::ZERO).all() && s.frac.cmplt(Vec2::ONE).all());
        let cell = ((s.uv * B as f32).as_uvec2()).min(glam::UVec2::splat(B as u32 - 1));
        observed[cell.y as usize * B + cell.x as usize] += 1;
    }
    chi_square(name, &observed, &expected);
}

#[test]
fn distribution_2d_chi_square_and_round_trip() {
    let (f, w, h) = test_grid();
    let d = Distribution2D::new(&f, w, h);
    uv_chi_square("Distribution2D", w, h, &|uv| d.pdf(uv), &|u| d.sample(u));
    for k in 0..10_000 {
        let u = SampleRng::new(8, 0, k, 0).next_vec2();
        let s = d.sample(u);
        assert!((d.invert(s.uv) - u).abs().max_element() < 1e-5);
        assert_eq!(
            s.texel,
            ((s.uv.x * w as f32) as u32, (s.uv.y * h as f32) as u32)
        );
    }
}

#[test]
fn alias_table_2d_chi_square() {
    let (f, w, h) = test_grid();
    let a = AliasTable2D::new(&f, w, h);
    uv_chi_square("AliasTable2D", w, h, &|uv| a.pdf(uv), &|u| a.sample(u));
}

#[test]
fn alias_table_frequencies_match_pmf() {
    // 1000 outcomes: random weights, some zero, one spike.
    let mut weights: Vec<f32> = (0..1000u32)
        .map(|k| SampleRng::new(9, 0, k, 0).next_f32() * 3.0)
        .collect();
    for k in (0..1000).step_by(17) {
        weights[k] = 0.0;
    }
    weights[500] = 2000.0;
    let t = AliasTable::new(&weights);
    let sum: f64 = weights.iter().map(|&w| w as f64).sum();
    let expected: Vec<f64> = weights.iter().map(|&w| w as f64 / sum).collect();
    let mut observed = vec![0u64; weights.len()];
    for k in 0..(1u32 << 20) {
        let (i, pmf, r) = t.sample(SampleRng::new(10, 0, k, 0).next_f32());
        assert_eq!(pmf, t.pmf(i));
        assert!((0.0..1.0).contains(&r));
        observed[i] += 1;
    }
    chi_square("AliasTable", &observed, &expected);
}

#[test]
fn distribution_1d_chi_square() {
    let func: Vec<f32> = (0..10)
        .map(|k| [0.2, 1.0, 0.0, 5.0, 2.5, 0.7, 0.0, 3.0, 1.1, 9.0][k])
        .collect();
    let d = Distribution1D::new(&func);
    const B: usize = 64;
    let lines: Vec<f64> = (0..=func.len())
        .map(|i| i as f64 / func.len() as f64)
        .collect();
    let expected: Vec<f64> = (0..B)
        .map(|b| {
            let f = |x: f64, _: f64| d.pdf(x as f32) as f64;
            integrate_rect(
                (b as f64 / B as f64, (b + 1) as f64 / B as f64),
                (0.0, 1.0),
                &lines,
                &[],
                2,
                &f,
            )
        })
        .collect();
    let mut observed = vec![0u64; B];
    for k in 0..(1u32 << 20) {
        let u = SampleRng::new(11, 0, k, 0).next_f32();
        let (x, pdf, _) = d.sample(u);
        assert_eq!(pdf, d.pdf(x));
        assert!((d.invert(x) - u).abs() < 1e-5);
        observed[((x * B as f32) as usize).min(B - 1)] += 1;
    }
    chi_square("Distribution1D", &observed, &expected);
}

#[test]
fn uv_direction_helpers_agree_with_bins() {
    // The sphere binning's own conventions: +Y is the first z-bin, -Z is φ-bin 0.
    assert_eq!(sphere_bin(Vec3::Y) / BINS_PHI, 0);
    assert_eq!(
        sphere_bin(uv_to_direction(Vec2::new(0.01, 0.5))) % BINS_PHI,
        0
    );
    assert_eq!(sphere_bin(Vec3::NEG_Y) / BINS_PHI, BINS_Z - 1);
}

#[test]
fn rebuild_and_replace_frame_match_a_fresh_build() {
    let a = smooth_map(MAP_W, MAP_H);
    let b = sun_map(MAP_W, MAP_H, SUN);
    let c = smooth_map(64, 20);
    for opts in all_options() {
        let mut dist = EnvDistribution::with_options(&a, opts);
        // Same size (in place, copying), another size, then without a copy.
        for (frame, how) in [
            (&b, "rebuild"),
            (&c, "rebuild to a new size"),
            (&a, "replace_frame"),
        ] {
            if how == "replace_frame" {
                let old = dist.replace_frame(frame.clone());
                assert_eq!(
                    old.width(),
                    c.width(),
                    "{opts:?}: replace_frame returns the previous frame"
                );
            } else {
                dist.rebuild(frame);
            }
            let fresh = EnvDistribution::with_options(frame, opts);
            assert_eq!(dist.frame(), frame, "{opts:?} {how}");
            assert_eq!(
                (dist.width(), dist.height()),
                (frame.width(), frame.height())
            );
            assert_eq!(dist.integral(), fresh.integral(), "{opts:?} {how}");
            assert_eq!(
                dist.is_compensated(),
                fresh.is_compensated(),
                "{opts:?} {how}"
            );
            for k in 0..2000 {
                let u = SampleRng::new(12, 0, k, 0).next_vec2();
                assert_eq!(dist.sample(u), fresh.sample(u), "{opts:?} {how}");
                let d = uniform_sphere(u);
                assert_eq!(dist.pdf(d), fresh.pdf(d), "{opts:?} {how}");
            }
        }
        assert_eq!(dist.into_frame(), a);
    }
}

#[test]
fn distribution_2d_rebuild_reuses_and_matches() {
    let (f, w, h) = test_grid();
    let mut d = Distribution2D::new(&[1.0; 6], 3, 2);
    d.rebuild_from_row_fn(w, h, |j, row| {
        row.copy_from_slice(&f[(j * w) as usize..((j + 1) * w) as usize])
    });
    let fresh = Distribution2D::new(&f, w, h);
    assert_eq!(d, fresh);
    let mut a = AliasTable2D::new(&[1.0; 6], 3, 2);
    a.rebuild_from_row_fn(w, h, |j, row| {
        row.copy_from_slice(&f[(j * w) as usize..((j + 1) * w) as usize])
    });
    assert_eq!(a, AliasTable2D::new(&f, w, h));
}
