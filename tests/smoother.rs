//! Bias of the two-filter smoother (`--method smoother`) on real HDR environments, to the
//! particle filter's standard (`tests/pf_bias.rs`): the mean over 32 seeds against a 4096-spp
//! per-frame MIS reference over the built-in sphere-plane scene, on a real HDRI spinning and
//! across an abrupt change of the light, where the backward filter's light must not leak into
//! the frames before the change (nor the vanished light be lost from them).
//!
//! ## What is measured and the power of the test
//! Per checked frame and region (plane pixels, sphere pixels, all geometry): the relative bias
//! `b = mean_seeds(region mean of the smoother) / region mean of the reference − 1`, with its
//! standard error `se` from the spread of the per-seed region means and the reference's own
//! noise. The test fails when `|b| > 0.5% + z·se`, `z` Šidák-corrected over every check of the
//! case (family level 0.01), and it first asserts that `0.5% + z·se` is below 1% (1.5% on the
//! sphere, which covers few pixels): a bias of that size cannot pass. Each run prints `se`.
//!
//! A smoother that dropped the transition (merging the backward estimate of frame `t + 1` as if
//! it were frame `t`'s) fails the switching cases: at frame 14 the backward filter already sees
//! the sun of frame 15, tens of percent of the frame's light.

use dynibl::estimator::smoother::SmootherOptions;
use dynibl::estimator::{self, EstimatorConfig, FrameInput, Method, ShadingPoint, ShadingPoints};
use dynibl::frame::{EnvFrame, luminance};
use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use dynibl::scene::{LoadOptions, Scene};
use dynibl::source::{self, SourceOptions};
use glam::Vec3;
use rayon::prelude::*;
use statrs::distribution::{ContinuousCDF, Normal};

/// Particles per point (shared by the two filters), seeds, and the reference's samples per
/// point.
const SPP: u32 = 16;
const SEEDS: u32 = 32;
const REFERENCE_SPP: u32 = 4096;
/// The bias the smoother is allowed, relative.
const ALLOWED: f64 = 0.005;
/// The bias the test must be able to detect, relative.
const DETECT: f64 = 0.01;

fn fixture(name: &str) -> String {
    format!("{}/fixtures/hdri/{name}", env!("CARGO_MANIFEST_DIR"))
}

fn scene() -> (Scene, ShadingPoints) {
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
fn regions(points: &ShadingPoints) -> Vec<Option<usize>> {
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
fn region_sums(image: &[Vec3], regions: &[Option<usize>]) -> [f64; 3] {
    let mut sums = [0.0; 3];
    for (v, r) in image.iter().zip(regions) {
        if let Some(r) = r {
            sums[*r] += luminance(*v) as f64;
            sums[2] += luminance(*v) as f64;
        }
    }
    sums
}

fn input<'a>(env: &'a EnvFrame, dist: &'a EnvDistribution, t: u32) -> FrameInput<'a> {
    FrameInput {
        env,
        distribution: dist,
        position: t,
    }
}

fn distribution(env: &EnvFrame) -> EnvDistribution {
    EnvDistribution::with_options(
        env,
        EnvDistributionOptions {
            sampler: SamplerKind::Alias,
            compensated: false,
        },
    )
}

/// Checks the smoother's relative bias (with lookahead `window`) at `checks` (frame indices) of `frames`, returning the
/// largest `|b|` seen.
fn check_bias(label: &str, frames: &[EnvFrame], window: Option<u32>, checks: &[u32]) -> f64 {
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
    // The smoother, every seed over the frames up to the last check (the frames after the
    // last check would not change the earlier ones only where the window ends there).
    let last = frames.len() as u32 - 1;
    let per_seed: Vec<Vec<[f64; 3]>> = (0..SEEDS)
        .into_par_iter()
        .map(|s| {
            let mut smoother = estimator::estimator(
                Method::Smoother,
                EstimatorConfig {
                    spp: SPP,
                    candidates: 8 * SPP,
                    seed: 500 + s,
                    smoother: SmootherOptions {
                        window,
                        ..SmootherOptions::default()
                    },
                    ..EstimatorConfig::default()
                },
            );
            let mut images = Vec::new();
            for t in 0..=last {
                let t_ = t as usize;
                images.extend(smoother.submit(
                    &points,
                    scene.bvh(),
                    &input(&frames[t_], &dists[t_], t),
                ));
            }
            images.extend(smoother.drain(&points, scene.bvh()));
            assert_eq!(images.len(), frames.len(), "one image per frame");
            checks
                .iter()
                .map(|&t| {
                    assert_eq!(images[t as usize].0.number, frames[t as usize].number);
                    region_sums(&images[t as usize].0.pixels, &regions)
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
            let sm: Vec<f64> = per_seed.iter().map(|s| s[c][region]).collect();
            let rf: Vec<f64> = reference[c].iter().map(|p| p[region]).collect();
            let (m_pf, se_pf) = mean_sd(&sm);
            let (m_ref, se_ref) = mean_sd(&rf);
            let bias = m_pf / m_ref - 1.0;
            let se = ((se_pf / m_ref).powi(2) + (se_ref * m_pf / (m_ref * m_ref)).powi(2)).sqrt();
            let name = ["plane", "sphere", "all"][region];
            eprintln!(
                "{label}: frame {t:>2} {name:<6} bias {:+.4}% ± {:.3}% (se: filter {:.3}%, \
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

/// `frames` frames of fixture `name` spinning at `deg_per_s` (30 frames per second).
fn spinning(name: &str, deg_per_s: f64, frames: usize) -> Vec<EnvFrame> {
    let mut src = source::open(
        &fixture(name),
        &SourceOptions {
            frame_count: frames,
            rotation_deg_per_s: deg_per_s,
            ..Default::default()
        },
    )
    .expect("fixture opens");
    let mut out = Vec::new();
    while let Some(mut f) = src.next_frame().expect("fixture frame") {
        dynibl::filter::sanitise(&mut f);
        out.push(f);
    }
    out
}

/// Fixture `name` with the texels brighter than 1% of its peak (the sun) scaled by
/// `before` for frames 0–14 and by `after` from frame 15 on.
fn switching(name: &str, before: f32, after: f32) -> Vec<EnvFrame> {
    let base = spinning(name, 0.0, 1).remove(0);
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

#[test]
fn unbiased_on_a_real_hdri_spinning_at_10_degrees_per_second() {
    // A window of 9: blocks of frames 0–9, 10–19, 20–29; frame 9 is a block's last (forward
    // only), 10 a block's first (the longest backward run).
    let frames = spinning("sunset.exr", 10.0, 30);
    let worst = check_bias(
        "sunset 10°/s, window 9",
        &frames,
        Some(9),
        &[1, 5, 9, 10, 20, 28],
    );
    eprintln!("worst |bias| {:.3}%", 100.0 * worst);
}

#[test]
fn unbiased_before_and_after_the_sun_switches_on() {
    // Offline (the whole sequence one block): frames 12–14 come before the sun returns at 15.
    let frames = switching("sunset.exr", 0.01, 1.0);
    let worst = check_bias(
        "sunset, sun on at 15",
        &frames,
        None,
        &[12, 14, 15, 16, 20, 29],
    );
    eprintln!("worst |bias| {:.3}%", 100.0 * worst);
}

#[test]
fn unbiased_before_and_after_the_sun_switches_off() {
    let frames = switching("city.exr", 1.0, 0.01);
    let worst = check_bias(
        "city, sun off at 15",
        &frames,
        Some(19),
        &[12, 14, 15, 16, 20, 29],
    );
    eprintln!("worst |bias| {:.3}%", 100.0 * worst);
}

/// With a window of 0 the smoother is the forward filter: the particle filter's images, bit for
/// bit, and no frame held back.
#[test]
fn a_window_of_zero_is_the_particle_filter() {
    let (scene, points) = scene();
    let frames = spinning("sunset.exr", 30.0, 6);
    let dists: Vec<EnvDistribution> = frames.iter().map(distribution).collect();
    let config = EstimatorConfig {
        spp: 8,
        candidates: 64,
        seed: 3,
        ..EstimatorConfig::default()
    };
    let mut pf = estimator::estimator(Method::ParticleFilter, config);
    let mut smoother = estimator::estimator(
        Method::Smoother,
        EstimatorConfig {
            smoother: SmootherOptions {
                window: Some(0),
                ..SmootherOptions::default()
            },
            ..config
        },
    );
    assert_eq!(smoother.latency(), Some(0));
    for (t, (env, dist)) in frames.iter().zip(&dists).enumerate() {
        let input = input(env, dist, t as u32);
        let (a, stats_a) = pf.render(&points, scene.bvh(), &input);
        let out = smoother.submit(&points, scene.bvh(), &input);
        assert_eq!(out.len(), 1, "frame {t} comes out at once");
        let (b, stats_b) = &out[0];
        assert_eq!(stats_a, *stats_b, "frame {t}: the same work");
        assert!(
            a.pixels
                .iter()
                .zip(&b.pixels)
                .all(|(x, y)| x.to_array().map(f32::to_bits) == y.to_array().map(f32::to_bits)),
            "frame {t}: the same image bit for bit"
        );
    }
    assert!(smoother.drain(&points, scene.bvh()).is_empty());
}

/// With a window of `L`, frame `t` comes out once frame `t + L` has been seen (or earlier: the
/// frames of a block come out together), every frame once and in order, the last ones at the
/// end; the smoothed images differ from the filter's; and the causal `render` of the smoother is
/// the filter's image.
#[test]
fn a_window_holds_each_frame_until_its_lookahead_and_emits_every_frame_once_in_order() {
    let (scene, points) = scene();
    let frames = spinning("sunset.exr", 30.0, 10);
    let dists: Vec<EnvDistribution> = frames.iter().map(distribution).collect();
    let window = 3u32;
    let config = EstimatorConfig {
        spp: 4,
        candidates: 32,
        seed: 5,
        smoother: SmootherOptions {
            window: Some(window),
            ..SmootherOptions::default()
        },
        ..EstimatorConfig::default()
    };
    let mut smoother = estimator::estimator(Method::Smoother, config);
    let mut causal = estimator::estimator(Method::Smoother, config);
    let mut pf = estimator::estimator(Method::ParticleFilter, config);
    assert_eq!(smoother.latency(), Some(window));
    let (mut out, mut filtered) = (Vec::new(), Vec::new());
    for (t, (env, dist)) in frames.iter().zip(&dists).enumerate() {
        let input = input(env, dist, t as u32);
        let filter = pf.render(&points, scene.bvh(), &input).0;
        assert_eq!(
            causal.render(&points, scene.bvh(), &input).0.pixels,
            filter.pixels,
            "frame {t}: the causal image is the filter's"
        );
        filtered.push(filter);
        for (frame, stats) in smoother.submit(&points, scene.bvh(), &input) {
            let k = out.len() as u32;
            assert!(
                k + window >= t as u32,
                "frame {k} written {t} frames in, late"
            );
            assert!(k <= t as u32, "frame {k} written before it was seen");
            assert!(stats.surface_points > 0);
            out.push(frame);
        }
    }
    assert_eq!(out.len(), 8, "two full blocks of 4");
    out.extend(
        smoother
            .drain(&points, scene.bvh())
            .into_iter()
            .map(|(f, _)| f),
    );
    assert_eq!(out.len(), 10, "the last two frames at the end");
    for (k, frame) in out.iter().enumerate() {
        assert_eq!(frame.number, frames[k].number, "in order");
        assert_ne!(frame.pixels, filtered[k].pixels, "frame {k} is smoothed");
    }
    assert!(smoother.drain(&points, scene.bvh()).is_empty());
}

/// `stream --method smoother --window L` writes the images `render` writes with the same
/// options — every frame, the held ones at the end included — and both print the memory held.
#[test]
fn stream_runs_the_smoother_with_its_lookahead_as_render_does() {
    let dir = std::env::temp_dir().join(format!("dynibl-smoother-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let run = |command: &str, name: &str| {
        let out = std::process::Command::new(env!("CARGO_BIN_EXE_dynibl"))
            .args([
                command,
                "--method",
                "smoother",
                "--window",
                "2",
                "--spp",
                "4",
                "--size",
                "24x24",
                "--env-size",
                "128x64",
                "--frame-count",
                "5",
                "-o",
            ])
            .arg(dir.join(format!("{name}.####.exr")))
            .output()
            .expect("dynibl runs");
        let stderr = String::from_utf8_lossy(&out.stderr).to_string();
        assert!(out.status.success(), "{command}: {stderr}");
        assert!(
            stderr.contains("window 2: latency 2 frames")
                && stderr.contains("bytes per shading point"),
            "{command} reports the held memory: {stderr}"
        );
    };
    run("render", "render");
    run("stream", "stream");
    for t in 0..5 {
        let read = |name: &str| {
            dynibl::io::read_image(dir.join(format!("{name}.{t:04}.exr")))
                .unwrap_or_else(|e| panic!("{name} frame {t}: {e}"))
        };
        assert_eq!(
            read("render").texels(),
            read("stream").texels(),
            "frame {t}"
        );
    }
    assert!(!dir.join("stream.0005.exr").exists());
    let _ = std::fs::remove_dir_all(&dir);
}
