//! The two-filter smoother's bias per bin of shading points by shadowing, down to the 1 ray a
//! frame its equal-time rows run at, on the frames where `lights`' area light switches on
//! (`tests/common/bias.rs`, [`check_bin_bias`], asserts each check's power: a true 1% bias
//! fails with probability ≥ 0.95 against the 0.5% limit, no allowance for the standard error).
//!
//! The smoother's estimate is not clamped at 0: with the clamp, the penumbra bin read +5.5% at
//! 1 ray, where the pooled blocked light often overshoots the unshadowed integral. Measured
//! without it (48²): at 1 ray (160 seeds) the penumbra reads +0.03 ± 0.06%, −0.10 ± 0.25% and
//! −0.23 ± 0.26% in the frame before the switch, the switch frame and the next, the open bin
//! +0.03% to +0.05%; at 2 and 4 rays (64 seeds) every checked bin reads +0.04% to +0.10%
//! (± 0.03–0.06%). At 64 seeds the 1-ray penumbra's standard error was 0.40%, too wide to see
//! a 1% bias.

mod common;

use common::bias::{check_bin_bias, lights_switch};
use dynibl::estimator::Method;

#[test]
fn smoother_per_bin_bias_down_to_one_ray_as_the_area_lights_switch() {
    // Frames past the checked ones, so that the smoother's window reaches beyond them.
    let (frames, t) = lights_switch(6);
    let label = format!("smoother on lights, switch at {t}");
    // At 1 ray the penumbra's standard error is about 0.40% at 64 seeds (the unclamped
    // estimate's heavy tail at points deep in shadow): 160 seeds bring it to about 0.25%, which
    // the power check needs (≤ 0.30%).
    check_bin_bias(
        &label,
        &frames,
        &[t - 1, t, t + 1],
        Method::Smoother,
        &[1],
        160,
        48,
    );
    check_bin_bias(
        &label,
        &frames,
        &[t - 1, t, t + 1],
        Method::Smoother,
        &[2, 4],
        64,
        48,
    );
}
