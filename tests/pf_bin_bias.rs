//! The particle filter's bias per bin of shading points by shadowing, at the particle counts
//! it runs at (2, 4, 16), on the frame where a light switches and the two after it
//! (`tests/common/bias.rs`, [`check_bin_bias`], states the test's power: at 64 seeds × 48²
//! the checked bins' standard errors are 0.05–0.25%, so a true 1% bias fails with
//! probability ≥ 0.976 against the 0.5% limit).
//!
//! Measured (64 seeds × 48², the checked bins' standard errors 0.06–0.25%):
//! * as `lights`' first area light switches on (frame 19), the penumbra bin reads +0.10%,
//!   +0.22% and +0.19% at 2, 4 and 16 particles (frames 19–21: at most +0.22 ± 0.08%). Before
//!   the births drew from where the map gained light (`normaliser::Appearing`) it read +0.90%,
//!   +1.18% and +0.53% in frames 19 and 20: a noisy share of the appearing mass in the
//!   self-normalised mixture of particles and births under-represented the new light's shadow;
//! * on the switching real HDRIs, the penumbra bins at 2–4 particles read −0.25% to −0.44%
//!   (± 0.12–0.25%): a small negative bias at low particle counts, within the limit. The
//!   seeds are fixed, so a run is deterministic; a change to the filter's random numbers can
//!   move these bins by about their standard error, and at 2 particles that can cross 0.5%.

mod common;

use common::bias::{check_bin_bias, lights_switch, switching};
use dynibl::estimator::Method;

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
fn pf_per_bin_bias_as_the_sun_switches_on() {
    let frames = switching("sunset.exr", 0.01, 1.0);
    check("sunset, sun on at 15", &frames, &[15, 16, 17]);
}

#[test]
fn pf_per_bin_bias_as_the_area_lights_switch() {
    let (frames, t) = lights_switch(2);
    check(
        &format!("lights, switch at {t}"),
        &frames,
        &[t, t + 1, t + 2],
    );
}

#[test]
fn pf_per_bin_bias_as_the_bright_texels_come_apart() {
    // city.exr's sun dimmed to 1% is below the filter's share for taking bright texels apart,
    // restored at frame 15 it is above: the particles' target changes with the light.
    let frames = switching("city.exr", 0.01, 1.0);
    check("city, sun on at 15", &frames, &[15, 16, 17]);
}

#[test]
fn pf_per_bin_bias_as_the_sun_switches_off() {
    let frames = switching("city.exr", 1.0, 0.01);
    check("city, sun off at 15", &frames, &[15, 16, 17]);
}
