//! Bias of the particle filter (`--method pf`) on real HDR environments, measured against a
//! high-budget per-frame MIS reference over the built-in sphere-plane scene (a glossy
//! dielectric sphere on a Lambertian plane, so both parts of the normaliser are exercised, and
//! the sphere's shadow so that the visible fraction matters).
//!
//! Environments: the CC0 HDRIs in `fixtures/hdri` (1024×512, suns up to ~3·10⁴), spinning about
//! +Y, and with the sun switched off or on in the middle of the sequence.
//!
//! ## What is measured and the power of the test
//! Per checked frame and region (plane pixels, sphere pixels): the relative bias
//! `b = mean_seeds(region mean of the filter) / region mean of the reference − 1`, with its
//! standard error `se` from the spread of the per-seed region means, plus the reference's own
//! noise. The test fails when `|b| > 0.5% + z·se` with `z` Šidák-corrected over every check
//! (family level 0.01; the harness is `tests/common/bias.rs`), and it first asserts that
//! `0.5% + z·se < 1%`: a 1% bias cannot pass, and each run states `se` (about 0.05–0.15% with
//! the harness's sizes: 32 seeds × ~1,500 points × 16 particles). The filter before this
//! design measured +1.3% at frame 1 and +2.8–3.1% from frame 5 on in this setting.

mod common;

use common::bias::{check_bias, switching};
use common::spinning_hdri as spinning;
use dynibl::estimator::Method;

/// [`check_bias`] for the particle filter.
fn check(label: &str, frames: &[dynibl::frame::EnvFrame], checks: &[u32]) -> f64 {
    check_bias(label, frames, checks, Method::ParticleFilter, |c| c)
}

#[test]
fn unbiased_on_a_real_hdri_spinning_at_10_degrees_per_second() {
    let frames = spinning("sunset.exr", 10.0, 30);
    let worst = check("sunset 10°/s", &frames, &[1, 5, 10, 29]);
    eprintln!("worst |bias| {:.3}%", 100.0 * worst);
}

#[test]
fn unbiased_on_a_real_hdri_spinning_fast() {
    // 90°/s: 8.5 texels per frame at 1024 texels around.
    let frames = spinning("city.exr", 90.0, 30);
    check("city 90°/s", &frames, &[1, 5, 10, 29]);
}

#[test]
fn unbiased_after_the_sun_switches_on() {
    let frames = switching("sunset.exr", 0.01, 1.0);
    check("sunset, sun on at 15", &frames, &[16, 20, 29]);
}

#[test]
fn unbiased_when_the_bright_texels_come_apart_as_the_sun_switches_on() {
    // city.exr's sun holds 23% of the mass: dimmed to 1% it is below the filter's 10% share for
    // taking bright texels apart, restored it is above, so frame 15 switches the particles'
    // target from the whole map to the map without the sun.
    let frames = switching("city.exr", 0.01, 1.0);
    check("city, sun on at 15", &frames, &[16, 20, 29]);
}

#[test]
fn unbiased_after_the_sun_switches_off() {
    let frames = switching("city.exr", 1.0, 0.01);
    check("city, sun off at 15", &frames, &[16, 20, 29]);
}
