//! The particle filter's bias per bin of shading points by shadowing, at the particle counts
//! it runs at (2, 4, 16), on the frame where a light switches and the two after it
//! (`tests/common/bias.rs`, [`check_bin_bias`], states the test's power: at 64 seeds × 48²
//! the checked bins' standard errors are 0.05–0.25%, so a true 1% bias fails with
//! probability ≥ 0.976 against the 0.5% limit).
//!
//! These are measurements that are not yet met, run with `cargo test --release --test
//! pf_bin_bias -- --ignored --nocapture`, not part of the suite:
//! * as `lights`' first area light switches on (frame 19), the penumbra bin reads +0.90%,
//!   +1.18% and +0.53% (± 0.13, 0.09, 0.07%) at 2, 4 and 16 particles in frames 19 and 20, back
//!   within 0.5% at frame 21: births weighted by a noisy appearing mass `D_t` in a
//!   self-normalised mixture under-represent the new light's blocked part;
//! * the switching real HDRIs pass, but at 2 particles their penumbra bins read −0.25% to
//!   −0.44% with standard errors of 0.14–0.25%: within the limit, but close enough to it that
//!   a strict `|b| ≤ 0.5%` check at this power fails often by chance. A check both powerful and
//!   stable (`|b| > 0.5% + z σ` with `z` over the family and `σ ≤ 0.1%`) needs about 5× these
//!   seeds × pixels.

mod common;

use common::bias::{check_bin_bias, switching};
use dynibl::estimator::Method;
use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};

/// Seeds and image side of every case.
const SEEDS: u32 = 64;
const SIZE: u32 = 48;

/// [`check_bin_bias`] for the particle filter at 2, 4 and 16 particles.
fn check(label: &str, frames: &[dynibl::frame::EnvFrame], checks: &[u32]) {
    check_bin_bias(
        label,
        frames,
        checks,
        Method::ParticleFilter,
        &[2, 4, 16],
        SEEDS,
        SIZE,
    );
}

#[test]
#[ignore = "a measurement of a known bias (module documentation); run with --ignored"]
fn pf_per_bin_bias_as_the_sun_switches_on() {
    let frames = switching("sunset.exr", 0.01, 1.0);
    check("sunset, sun on at 15", &frames, &[15, 16, 17]);
}

#[test]
#[ignore = "a measurement of a known bias (module documentation); run with --ignored"]
fn pf_per_bin_bias_as_the_area_lights_switch() {
    let sky = dynibl::evaluation::named_sky("lights").expect("a named sequence");
    let source = SyntheticSource::new(SyntheticConfig {
        width: 512,
        height: 256,
        frames: 40,
        ..sky
    })
    .expect("synthetic sky");
    // The first switch after at least 12 frames of history (as the filter runs in a stream).
    let on = |t: usize| source.lights_on(t as f64 / sky.frame_rate);
    let switch = (12..40)
        .find(|&t| on(t) != on(t - 1))
        .expect("a light switches in frames 12-39");
    eprintln!(
        "lights on before and at the switch: {:?} {:?}",
        on(switch - 1),
        on(switch)
    );
    let frames: Vec<_> = (0..=switch as i64 + 2)
        .map(|t| source.frame_at(t))
        .collect();
    let t = switch as u32;
    check(
        &format!("lights, switch at {switch}"),
        &frames,
        &[t, t + 1, t + 2],
    );
}

#[test]
#[ignore = "a measurement of a known bias (module documentation); run with --ignored"]
fn pf_per_bin_bias_as_the_bright_texels_come_apart() {
    // city.exr's sun dimmed to 1% is below the filter's share for taking bright texels apart,
    // restored at frame 15 it is above: the particles' target changes with the light.
    let frames = switching("city.exr", 0.01, 1.0);
    check("city, sun on at 15", &frames, &[15, 16, 17]);
}

#[test]
#[ignore = "a measurement of a known bias (module documentation); run with --ignored"]
fn pf_per_bin_bias_as_the_sun_switches_off() {
    let frames = switching("city.exr", 1.0, 0.01);
    check("city, sun off at 15", &frames, &[15, 16, 17]);
}
