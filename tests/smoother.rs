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
//! A smoother that weighed a later frame's observations with that frame's radiance instead of
//! frame `t`'s (the future's light leaking into the past) fails the switching cases: at frame 14
//! the backward filter already holds the rays drawn towards the sun of frame 15, tens of percent
//! of the frame's light.

mod common;

use common::bias::{check_bias, distribution, input, scene, switching};
use common::spinning_hdri as spinning;
use dynibl::estimator::smoother::SmootherOptions;
use dynibl::estimator::{self, EstimatorConfig, Method};
use dynibl::frame::{EnvFrame, RenderedFrame};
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

/// Renders `frames` with `config` through `submit` and `drain`, checking that frame `k` comes out
/// once frame `k + lookahead` has been seen (or at the end), every frame once and in order.
fn smoothed(config: EstimatorConfig, frames: &[EnvFrame]) -> Vec<Vec<glam::Vec3>> {
    let (scene, points) = scene();
    let dists: Vec<EnvDistribution> = frames.iter().map(distribution).collect();
    let mut smoother = estimator::estimator(Method::Smoother, config);
    let lookahead = smoother.latency().expect("a bounded lookahead");
    let mut out: Vec<RenderedFrame> = Vec::new();
    for (t, (env, dist)) in frames.iter().zip(&dists).enumerate() {
        for (frame, stats) in smoother.submit(&points, scene.bvh(), &input(env, dist, t as u32)) {
            let k = out.len() as u32;
            assert_eq!(
                k + lookahead,
                t as u32,
                "frame {k} written when frame {t} came"
            );
            assert!(stats.surface_points > 0 && stats.shadow_rays > 0);
            out.push(frame);
        }
    }
    let n = frames.len() as u32;
    assert_eq!(
        out.len() as u32,
        n.saturating_sub(lookahead),
        "before the end"
    );
    out.extend(
        smoother
            .drain(&points, scene.bvh())
            .into_iter()
            .map(|(f, _)| f),
    );
    assert_eq!(out.len(), frames.len(), "every frame once");
    for (k, frame) in out.iter().enumerate() {
        assert_eq!(frame.number, frames[k].number, "in order");
    }
    assert!(smoother.drain(&points, scene.bvh()).is_empty());
    out.into_iter().map(|f| f.pixels).collect()
}

/// Frame `t` depends on frames up to `t + L` and on no later one: a run over the sequence cut
/// after frame `t + L` gives frame `t` bit for bit. With `L = 0` that is the forward filter:
/// each frame is written as it comes, from its past alone, and equals the causal image that
/// `render` returns. And the lookahead changes the images (the backward filter is used).
#[test]
fn each_frame_sees_its_lookahead_and_no_further_and_a_window_of_zero_is_the_forward_filter() {
    let frames = spinning("sunset.exr", 30.0, 9);
    let config = |window| EstimatorConfig {
        spp: 6,
        seed: 3,
        smoother: SmootherOptions { window, reach: 4 },
        ..EstimatorConfig::default()
    };
    for window in [0u32, 2] {
        let full = smoothed(config(Some(window)), &frames);
        for t in [1usize, 4, 6] {
            let cut = smoothed(config(Some(window)), &frames[..t + 1 + window as usize]);
            assert_eq!(cut[t], full[t], "window {window}, frame {t}");
        }
        if window == 0 {
            let (scene, points) = scene();
            let mut causal = estimator::estimator(Method::Smoother, config(Some(0)));
            for (t, env) in frames.iter().enumerate() {
                let dist = distribution(env);
                let image = causal
                    .render(&points, scene.bvh(), &input(env, &dist, t as u32))
                    .0;
                assert_eq!(
                    image.pixels, full[t],
                    "frame {t}: render is the forward filter"
                );
            }
        }
    }
    let forward = smoothed(config(Some(0)), &frames);
    let smoothed_2 = smoothed(config(Some(2)), &frames);
    let offline = smoothed(config(None), &frames);
    for t in 0..frames.len() - 1 {
        assert_ne!(forward[t], smoothed_2[t], "frame {t} uses its lookahead");
    }
    assert_eq!(offline.len(), frames.len());
    assert_ne!(
        offline[0], smoothed_2[0],
        "without a window the lookahead is the reach"
    );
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
            stderr.contains("window 2: each frame written 2 frames late")
                && stderr.contains("MB per held frame"),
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

/// Under a still map (`city.exr`, whose sun holds enough of the light to be taken apart) the
/// bright texels' visibility is traced once per point and then remembered: the first frame
/// traces the sun's texels on top of the `spp` rays, the next the rest of them, and from then
/// on a point traces only its `spp` rays (fewer where a direction is below its horizon). The
/// remembered light's mean is checked by the bias tests above, whose switching cases take the
/// sun apart.
#[test]
fn a_still_sun_is_traced_once_per_point_and_then_remembered() {
    let (scene, points) = scene();
    let frames = spinning("city.exr", 0.0, 6);
    let dists: Vec<EnvDistribution> = frames.iter().map(distribution).collect();
    let spp = 4u32;
    let config = EstimatorConfig {
        spp,
        seed: 11,
        smoother: SmootherOptions {
            window: Some(0),
            reach: 2,
        },
        ..EstimatorConfig::default()
    };
    let mut smoother = estimator::estimator(Method::Smoother, config);
    let mut rays = Vec::new();
    for (t, (env, dist)) in frames.iter().zip(&dists).enumerate() {
        let out = smoother.submit(&points, scene.bvh(), &input(env, dist, t as u32));
        let (_, stats) = &out[0];
        rays.push(stats.shadow_rays as f64 / stats.surface_points as f64);
    }
    eprintln!("rays per point and frame: {rays:?}");
    // The first frame traces the sun's texels (up to four a frame) on top of the spp rays.
    assert!(rays[0] > spp as f64 + 0.5, "frame 0: {}", rays[0]);
    for (t, &r) in rays.iter().enumerate().skip(4) {
        assert!(r <= spp as f64 + 1e-9, "frame {t}: {r} rays a point");
    }
}
