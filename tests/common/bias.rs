//! The bias harness of `tests/pf_bias.rs` and `tests/smoother.rs`: an estimator's mean over
//! [`SEEDS`] seeds against a [`REFERENCE_SPP`]-spp per-frame MIS reference (in 16 independent
//! parts, so that its own standard error is known) over the built-in sphere-plane scene at 48²,
//! per checked frame and region (plane pixels, sphere pixels, all geometry). A check fails when
//! `|b| > ALLOWED + z·se`, `z` Šidák-corrected over the case's checks (family level 0.01), and
//! the harness first asserts that `ALLOWED + z·se` is below [`DETECT`] (1.5 × on the sphere,
//! which covers few pixels), so that a bias of that size cannot pass.

use dynibl::estimator::{self, EstimatorConfig, FrameInput, Method, ShadingPoint, ShadingPoints};
use dynibl::frame::{EnvFrame, luminance};
use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use dynibl::scene::{LoadOptions, Scene};
use glam::Vec3;
use rayon::prelude::*;
use statrs::distribution::{ContinuousCDF, Normal};

/// Particles per point, seeds, and the reference's samples per point.
pub const SPP: u32 = 16;
pub const SEEDS: u32 = 32;
pub const REFERENCE_SPP: u32 = 4096;
/// The bias an estimator is allowed, relative.
pub const ALLOWED: f64 = 0.005;
/// The bias the test must be able to detect, relative.
pub const DETECT: f64 = 0.01;

pub fn scene() -> (Scene, ShadingPoints) {
    let scene = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some((48, 48)),
            ..Default::default()
        },
    )
    .expect("built-in scene");
    let points = ShadingPoints::build(&scene, 1);
    (scene, points)
}

/// The region of each pixel: 0 plane (Lambertian), 1 sphere (glossy), `None` background.
pub fn regions(points: &ShadingPoints) -> Vec<Option<usize>> {
    points
        .points()
        .iter()
        .map(|p| match p {
            ShadingPoint::Surface(s) => Some(if s.material.is_lambertian() { 0 } else { 1 }),
            ShadingPoint::Background(_) => None,
        })
        .collect()
}

/// Luminance sums per region: plane, sphere, all geometry.
pub fn region_sums(image: &[Vec3], regions: &[Option<usize>]) -> [f64; 3] {
    let mut sums = [0.0; 3];
    for (v, r) in image.iter().zip(regions) {
        if let Some(r) = r {
            sums[*r] += luminance(*v) as f64;
            sums[2] += luminance(*v) as f64;
        }
    }
    sums
}

pub fn input<'a>(env: &'a EnvFrame, dist: &'a EnvDistribution, t: u32) -> FrameInput<'a> {
    FrameInput {
        env,
        distribution: dist,
        position: t,
    }
}

pub fn distribution(env: &EnvFrame) -> EnvDistribution {
    EnvDistribution::with_options(
        env,
        EnvDistributionOptions {
            sampler: SamplerKind::Alias,
            compensated: false,
            cosine: false,
        },
    )
}

/// Checks `method`'s relative bias (its configuration `options` of the harness's: [`SPP`]
/// particles, `8 · SPP` candidates, seeds from 500) at `checks` (frame indices) of `frames`,
/// returning the largest `|b|` seen.
pub fn check_bias(
    label: &str,
    frames: &[EnvFrame],
    checks: &[u32],
    method: Method,
    options: impl Fn(EstimatorConfig) -> EstimatorConfig + Sync,
) -> f64 {
    let (scene, points) = scene();
    let regions = regions(&points);
    let dists: Vec<EnvDistribution> = frames.iter().map(distribution).collect();
    // The reference: independent per-frame MIS, split into 16 independent parts so that its own
    // standard error is known.
    let parts = 16u32;
    let reference: Vec<Vec<[f64; 3]>> = checks
        .iter()
        .map(|&t| {
            (0..parts)
                .into_par_iter()
                .map(|k| {
                    let mut mis = estimator::estimator(
                        Method::Mis,
                        EstimatorConfig {
                            spp: REFERENCE_SPP / parts,
                            seed: 0xfeed + k,
                            ..EstimatorConfig::default()
                        },
                    );
                    let t_ = t as usize;
                    let image = mis
                        .render(&points, scene.bvh(), &input(&frames[t_], &dists[t_], t))
                        .0;
                    region_sums(&image.pixels, &regions)
                })
                .collect()
        })
        .collect();
    // The estimator, every seed over every frame in order, its frames through `submit` and
    // `drain` (an estimator that looks ahead returns them later).
    let per_seed: Vec<Vec<[f64; 3]>> = (0..SEEDS)
        .into_par_iter()
        .map(|s| {
            let mut e = estimator::estimator(
                method,
                options(EstimatorConfig {
                    spp: SPP,
                    candidates: 8 * SPP,
                    seed: 500 + s,
                    ..EstimatorConfig::default()
                }),
            );
            let mut images = Vec::new();
            for (t, (env, dist)) in frames.iter().zip(&dists).enumerate() {
                images.extend(e.submit(&points, scene.bvh(), &input(env, dist, t as u32)));
            }
            images.extend(e.drain(&points, scene.bvh()));
            assert_eq!(images.len(), frames.len(), "{label}: one image per frame");
            checks
                .iter()
                .map(|&t| {
                    let (image, _) = &images[t as usize];
                    assert_eq!(image.number, frames[t as usize].number);
                    region_sums(&image.pixels, &regions)
                })
                .collect()
        })
        .collect();
    let z = {
        let tests = (checks.len() * 3) as f64;
        let per = 1.0 - (1.0 - 0.01f64).powf(1.0 / tests);
        Normal::new(0.0, 1.0).unwrap().inverse_cdf(1.0 - per / 2.0)
    };
    let mut worst = 0.0f64;
    let mut failures = Vec::new();
    for (c, &t) in checks.iter().enumerate() {
        for region in 0..3 {
            let mean_sd = |xs: &[f64]| {
                let n = xs.len() as f64;
                let m = xs.iter().sum::<f64>() / n;
                let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
                (m, (v / n).sqrt())
            };
            let est: Vec<f64> = per_seed.iter().map(|s| s[c][region]).collect();
            let rf: Vec<f64> = reference[c].iter().map(|p| p[region]).collect();
            let (m_pf, se_pf) = mean_sd(&est);
            let (m_ref, se_ref) = mean_sd(&rf);
            let bias = m_pf / m_ref - 1.0;
            let se = ((se_pf / m_ref).powi(2) + (se_ref * m_pf / (m_ref * m_ref)).powi(2)).sqrt();
            let name = ["plane", "sphere", "all"][region];
            eprintln!(
                "{label}: frame {t:>2} {name:<6} bias {:+.4}% ± {:.3}% (se: estimate {:.3}%, \
                 reference {:.3}%; limit ±{:.3}%)",
                100.0 * bias,
                100.0 * se,
                100.0 * se_pf / m_ref,
                100.0 * se_ref / m_ref,
                100.0 * (ALLOWED + z * se)
            );
            // The sphere covers few pixels; its own check detects 1.5%, the others 1%.
            let detect = if region == 1 { 1.5 * DETECT } else { DETECT };
            if ALLOWED + z * se >= detect {
                failures.push(format!(
                    "frame {t} {name}: se {se:.4} too large to detect a {detect} bias"
                ));
            }
            worst = worst.max(bias.abs());
            if bias.abs() > ALLOWED + z * se {
                failures.push(format!("frame {t} {name}: {:+.3}%", 100.0 * bias));
            }
        }
    }
    assert!(failures.is_empty(), "{label}: biased at {failures:?}");
    worst
}

/// Fixture `name` with the texels brighter than 1% of its peak (the sun) scaled by
/// `before` for frames 0–14 and by `after` from frame 15 on.
pub fn switching(name: &str, before: f32, after: f32) -> Vec<EnvFrame> {
    let base = super::spinning_hdri(name, 0.0, 1).remove(0);
    let peak = base
        .texels()
        .iter()
        .map(|&c| luminance(c))
        .fold(0.0f32, f32::max);
    (0..30)
        .map(|t| {
            let scale = if t < 15 { before } else { after };
            let mut f = base.clone();
            f.number = t;
            for c in f.texels_mut() {
                if luminance(*c) > 0.01 * peak {
                    *c *= scale;
                }
            }
            f
        })
        .collect()
}

/// `lights` at 512×256 from frame 0 through `after` frames past its first area light
/// switching after at least 12 frames of history (as the filter runs in a stream), with the
/// switch frame.
pub fn lights_switch(after: usize) -> (Vec<EnvFrame>, u32) {
    use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};
    let sky = dynibl::evaluation::named_sky("lights").expect("a named sequence");
    let source = SyntheticSource::new(SyntheticConfig {
        width: 512,
        height: 256,
        frames: 40,
        ..sky
    })
    .expect("synthetic sky");
    let on = |t: usize| source.lights_on(t as f64 / sky.frame_rate);
    let switch = (12..40)
        .find(|&t| on(t) != on(t - 1))
        .expect("a light switches in frames 12-39");
    eprintln!(
        "lights on before and at the switch: {:?} {:?}",
        on(switch - 1),
        on(switch)
    );
    let frames = (0..=(switch + after) as i64)
        .map(|t| source.frame_at(t))
        .collect();
    (frames, switch as u32)
}

/// The per-bin bias harness of `tests/pf_bin_bias.rs`: the bias a bin of shading points may
/// show, relative ([`check_bin_bias`]).
pub const BIN_LIMIT: f64 = 0.005;
/// The bias each bin's check must see: a true bias of this size exceeds [`BIN_LIMIT`] with
/// probability at least [`BIN_POWER`].
pub const BIN_DETECT: f64 = 0.01;
/// The power each bin's check asserts it has against a bias of [`BIN_DETECT`].
pub const BIN_POWER: f64 = 0.95;
/// The least share of the image's light a bin must hold to be checked.
pub const BIN_MIN_LIGHT: f64 = 0.05;

/// A checked frame's bins and its reference parts' luminance sums per bin.
type BinnedReference = (Vec<Option<dynibl::metrics::ShadowBin>>, Vec<[f64; 3]>);

/// One bin's measurement.
#[derive(Clone, Copy, Debug)]
pub struct BinBias {
    pub particles: u32,
    pub frame: u32,
    pub bin: dynibl::metrics::ShadowBin,
    pub share: f64,
    pub bias: f64,
    pub se: f64,
    pub checked: bool,
}

/// Checks `method`'s relative bias per bin of shading points by shadowing
/// ([`dynibl::metrics::ShadowBin`]: umbra, penumbra, open, from the reference's visibility
/// fraction) at each particle count of `particles` (`8 N` candidates), at frames `checks`
/// of `frames`, over `seeds` seeds on the built-in sphere-plane scene at `size`². The frames
/// are rendered up to the last checked one, or all of them for [`Method::Smoother`], whose
/// window reaches past it.
///
/// The reference is per-frame MIS on Sobol' nets at [`REFERENCE_SPP`] × 4 samples per point in
/// 16 independent parts (its own standard error known); the bins come from a 17th part and its
/// unshadowed twin, so that their noise is not the reference's. A bin holding at least
/// [`BIN_MIN_LIGHT`] of the light fails when `|b| > BIN_LIMIT`, with no allowance for its
/// standard error; the harness first asserts that each such check has the power to see a true
/// bias of [`BIN_DETECT`]: `Φ((BIN_DETECT − BIN_LIMIT) / se) ≥ BIN_POWER`, i.e. `se ≤ 0.30%`.
pub fn check_bin_bias(
    label: &str,
    frames: &[EnvFrame],
    checks: &[u32],
    method: Method,
    particles: &[u32],
    seeds: u32,
    size: u32,
) -> Vec<BinBias> {
    use dynibl::metrics::{ShadowBin, shadow_bins};
    use dynibl::scene::Bvh;
    use dynibl::scene::mesh::TriangleMesh;
    let scene = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some((size, size)),
            ..Default::default()
        },
    )
    .expect("built-in scene");
    let points = ShadingPoints::build(&scene, 1);
    let mask: Vec<bool> = points
        .points()
        .iter()
        .map(|p| matches!(p, ShadingPoint::Surface(_)))
        .collect();
    let dists: Vec<EnvDistribution> = frames.iter().map(distribution).collect();
    let open = Bvh::new(TriangleMesh::new());
    let parts = 16u32;
    let reference_spp = 4 * REFERENCE_SPP;
    let sobol = |seed: u32| {
        estimator::estimator(
            Method::Mis,
            EstimatorConfig {
                spp: reference_spp / parts,
                seed,
                sampler: dynibl::estimator::LightSampler::Sobol,
                ..EstimatorConfig::default()
            },
        )
    };
    let bin_sums = |image: &[Vec3], bins: &[Option<ShadowBin>]| {
        let mut s = [0.0f64; 3];
        for (v, b) in image.iter().zip(bins) {
            if let Some(b) = b {
                s[b.index()] += luminance(*v) as f64;
            }
        }
        s
    };
    // Per checked frame: the bins, and the reference parts' sums per bin.
    let references: Vec<BinnedReference> = checks
        .iter()
        .map(|&t| {
            let env = &frames[t as usize];
            let dist = EnvDistribution::with_options(
                env,
                EnvDistributionOptions {
                    sampler: SamplerKind::BinarySearch,
                    compensated: false,
                    cosine: false,
                },
            );
            let frame_input = input(env, &dist, t);
            let binning = sobol(0xb1_0000 + t);
            let unshadowed = sobol(0xb1_0000 + t);
            let (shadowed, open_image) = rayon::join(
                || {
                    let mut e = binning;
                    e.render(&points, scene.bvh(), &frame_input).0.pixels
                },
                || {
                    let mut e = unshadowed;
                    e.render(&points, &open, &frame_input).0.pixels
                },
            );
            let bins = shadow_bins(&shadowed, &open_image, &mask);
            let sums: Vec<[f64; 3]> = (0..parts)
                .into_par_iter()
                .map(|k| {
                    let mut e = sobol(0xfeed_0000 + 64 * t + k);
                    bin_sums(
                        &e.render(&points, scene.bvh(), &frame_input).0.pixels,
                        &bins,
                    )
                })
                .collect();
            (bins, sums)
        })
        .collect();
    // Frames after the last checked one matter only to a smoother, whose window reaches them.
    let last = *checks.iter().max().expect("a checked frame") as usize;
    let last = if method == Method::Smoother {
        frames.len() - 1
    } else {
        last
    };
    let mean_se = |xs: &[f64]| {
        let n = xs.len() as f64;
        let m = xs.iter().sum::<f64>() / n;
        let v = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0);
        (m, (v / n).sqrt())
    };
    let normal = Normal::new(0.0, 1.0).unwrap();
    let mut out = Vec::new();
    let mut failures = Vec::new();
    for &n in particles {
        let per_seed: Vec<Vec<[f64; 3]>> = (0..seeds)
            .into_par_iter()
            .map(|s| {
                let mut e = estimator::estimator(
                    method,
                    EstimatorConfig {
                        spp: n,
                        candidates: 8 * n,
                        seed: 9000 + s,
                        ..EstimatorConfig::default()
                    },
                );
                let mut images = Vec::new();
                for (t, (env, dist)) in frames[..=last].iter().zip(&dists).enumerate() {
                    images.extend(e.submit(&points, scene.bvh(), &input(env, dist, t as u32)));
                }
                images.extend(e.drain(&points, scene.bvh()));
                assert_eq!(images.len(), last + 1, "{label}: one image per frame");
                checks
                    .iter()
                    .zip(&references)
                    .map(|(&t, (bins, _))| bin_sums(&images[t as usize].0.pixels, bins))
                    .collect()
            })
            .collect();
        for (c, &t) in checks.iter().enumerate() {
            let ref_sums = &references[c].1;
            let light: f64 = (0..3)
                .map(|b| mean_se(&ref_sums.iter().map(|s| s[b]).collect::<Vec<_>>()).0)
                .sum();
            for bin in ShadowBin::ALL {
                let b = bin.index();
                let est: Vec<f64> = per_seed.iter().map(|s| s[c][b]).collect();
                let rf: Vec<f64> = ref_sums.iter().map(|s| s[b]).collect();
                let (m_ref, se_ref) = mean_se(&rf);
                if m_ref <= 0.0 {
                    continue;
                }
                let (m_est, se_est) = mean_se(&est);
                let bias = m_est / m_ref - 1.0;
                let se =
                    ((se_est / m_ref).powi(2) + (se_ref * m_est / (m_ref * m_ref)).powi(2)).sqrt();
                let share = m_ref / light;
                let checked = share >= BIN_MIN_LIGHT;
                let power = normal.cdf((BIN_DETECT - BIN_LIMIT) / se);
                eprintln!(
                    "{label}: N {n:>2} frame {t:>2} {:<8} light {:>5.1}%  bias {:+.3}% ± {:.3}% \
                     (estimate {:.3}%, reference {:.3}%){}",
                    bin.name(),
                    100.0 * share,
                    100.0 * bias,
                    100.0 * se,
                    100.0 * se_est / m_ref,
                    100.0 * se_ref / m_ref,
                    if checked {
                        format!("  power vs 1%: {:.3}", power)
                    } else {
                        "  (not checked)".to_string()
                    }
                );
                if checked {
                    if power < BIN_POWER {
                        failures.push(format!(
                            "N {n} frame {t} {}: se {:.3}% cannot see a 1% bias",
                            bin.name(),
                            100.0 * se
                        ));
                    }
                    if bias.abs() > BIN_LIMIT {
                        failures.push(format!(
                            "N {n} frame {t} {}: {:+.3}% ± {:.3}%",
                            bin.name(),
                            100.0 * bias,
                            100.0 * se
                        ));
                    }
                }
                out.push(BinBias {
                    particles: n,
                    frame: t,
                    bin,
                    share,
                    bias,
                    se,
                    checked,
                });
            }
        }
    }
    assert!(failures.is_empty(), "{label}: {failures:?}");
    out
}
