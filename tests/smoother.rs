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

mod common;

use common::bias::{check_bias, distribution, input, scene, switching};
use common::spinning_hdri as spinning;
use dynibl::estimator::smoother::SmootherOptions;
use dynibl::estimator::{self, EstimatorConfig, Method};
use dynibl::frame::EnvFrame;
use dynibl::sampling::env::EnvDistribution;

/// [`check_bias`] for the smoother with lookahead `window`.
fn check(label: &str, frames: &[EnvFrame], window: Option<u32>, checks: &[u32]) -> f64 {
    check_bias(label, frames, checks, Method::Smoother, |c| {
        EstimatorConfig {
            smoother: SmootherOptions {
                window,
                ..SmootherOptions::default()
            },
            ..c
        }
    })
}

#[test]
fn unbiased_on_a_real_hdri_spinning_at_10_degrees_per_second() {
    // A window of 9: blocks of frames 0–9, 10–19, 20–29; frame 9 is a block's last (forward
    // only), 10 a block's first (the longest backward run).
    let frames = spinning("sunset.exr", 10.0, 30);
    let worst = check(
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
    let worst = check(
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
    let worst = check(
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
            stderr.contains("window 2: blocks of 3 frames, each frame at most 2 frames late")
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
