//! Resampling of a weighted particle set: which ancestors the `n` offspring copy.
//!
//! Every scheme here is unbiased in the sense SMC needs: the number of copies `c_i` of particle
//! `i` has expectation `E[c_i] = n · W_i` with `W_i = w_i / Σ_k w_k`, so the equally weighted
//! offspring (weight `Σ w / n` each) estimate every weighted mean without bias. They differ in
//! the variance of the counts:
//!
//! * systematic — one uniform `u`, positions `(k + u) / n` on the weights' CDF (lowest variance
//!   in practice, the default of Ghosh et al. and of most SMC codes);
//! * stratified — an independent uniform per stratum, positions `(k + u_k) / n`;
//! * residual — `⌊n W_i⌋` deterministic copies, the remaining `R = n − Σ ⌊n W_i⌋` drawn by
//!   stratified resampling from the residual weights `n W_i − ⌊n W_i⌋`.
//!
//! Ancestor indices come out in ascending order for systematic and stratified resampling (and
//! within each of the two parts of residual resampling), so copies of one particle are
//! adjacent.
//!
//! ## References
//! R. Douc, O. Cappé, E. Moulines, "Comparison of resampling schemes for particle filtering",
//! ISPA 2005. G. Kitagawa, "Monte Carlo filter and smoother for non-Gaussian nonlinear state
//! space models", JCGS 5(1), 1996 (systematic/stratified). J. Liu, R. Chen, "Sequential Monte
//! Carlo methods for dynamic systems", JASA 93, 1998 (residual).

use crate::sampling::rng::SampleRng;

/// How offspring are drawn from the weighted particles.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum ResamplingScheme {
    /// One uniform offset, `n` evenly spaced positions on the CDF.
    #[default]
    Systematic,
    /// One uniform per stratum `[k/n, (k+1)/n)`.
    Stratified,
    /// Deterministic copies `⌊n W_i⌋`, the rest stratified over the residual weights.
    Residual,
}

impl ResamplingScheme {
    /// The scheme's name as the command line spells it.
    pub fn name(self) -> &'static str {
        match self {
            ResamplingScheme::Systematic => "systematic",
            ResamplingScheme::Stratified => "stratified",
            ResamplingScheme::Residual => "residual",
        }
    }
}

impl std::str::FromStr for ResamplingScheme {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "systematic" => Ok(ResamplingScheme::Systematic),
            "stratified" => Ok(ResamplingScheme::Stratified),
            "residual" => Ok(ResamplingScheme::Residual),
            _ => Err(format!(
                "unknown resampling scheme `{s}` (expected systematic, stratified or residual)"
            )),
        }
    }
}

/// Fills `ancestors` (one entry per offspring; its length is the offspring count `n`) with the
/// indices of the particles they copy, drawn from the non-negative, unnormalised `weights` by
/// `scheme` with the uniforms of `rng`. Returns `false`, leaving `ancestors` untouched, when no
/// weight is positive and finite.
pub fn resample(
    scheme: ResamplingScheme,
    weights: &[f32],
    rng: &mut SampleRng,
    ancestors: &mut [u32],
) -> bool {
    let n = ancestors.len();
    let Some(last) = weights.iter().rposition(|&w| w > 0.0 && w.is_finite()) else {
        return false;
    };
    let total: f64 = weights[..=last].iter().map(|&w| clean(w) as f64).sum();
    if n == 0 {
        return true;
    }
    match scheme {
        ResamplingScheme::Systematic => {
            let u = rng.next_f32() as f64;
            walk(
                weights,
                last,
                total,
                n,
                |k| (k as f64 + u) / n as f64,
                ancestors,
            );
        }
        ResamplingScheme::Stratified => {
            walk(
                weights,
                last,
                total,
                n,
                |k| (k as f64 + rng.next_f32() as f64) / n as f64,
                ancestors,
            );
        }
        ResamplingScheme::Residual => {
            // Deterministic part: ⌊n W_i⌋ copies of particle i.
            let scale = n as f64 / total;
            let mut filled = 0usize;
            for (i, &w) in weights[..=last].iter().enumerate() {
                let copies = ((clean(w) as f64 * scale).floor() as usize).min(n - filled);
                ancestors[filled..filled + copies].fill(i as u32);
                filled += copies;
            }
            let rest = n - filled;
            if rest > 0 {
                // Residual weights n W_i − ⌊n W_i⌋, drawn by stratified resampling.
                let residual = |i: usize| {
                    let x = clean(weights[i]) as f64 * scale;
                    (x - x.floor()).max(0.0)
                };
                let residual_total: f64 = (0..=last).map(residual).sum();
                if residual_total > 0.0 {
                    let mut c = 0usize;
                    let mut upper = residual(0);
                    for k in 0..rest {
                        let pos = (k as f64 + rng.next_f32() as f64) / rest as f64 * residual_total;
                        while c < last && (pos >= upper || residual(c) <= 0.0) {
                            c += 1;
                            upper += residual(c);
                        }
                        ancestors[filled + k] = c as u32;
                    }
                } else {
                    // Only rounding left a remainder: give it to the heaviest particles' CDF.
                    walk(
                        weights,
                        last,
                        total,
                        rest,
                        |k| (k as f64 + 0.5) / rest as f64,
                        &mut ancestors[filled..],
                    );
                }
            }
        }
    }
    true
}

/// A weight as the resampler reads it: non-finite and negative values are 0.
#[inline]
fn clean(w: f32) -> f32 {
    if w > 0.0 && w.is_finite() { w } else { 0.0 }
}

/// Inverts the weights' CDF at the increasing positions `position(k) · total`, `k = 0..n`,
/// never choosing a particle of zero weight (`last` is the last positive one).
fn walk(
    weights: &[f32],
    last: usize,
    total: f64,
    n: usize,
    mut position: impl FnMut(usize) -> f64,
    ancestors: &mut [u32],
) {
    let mut c = 0usize;
    let mut upper = clean(weights[0]) as f64;
    for (k, slot) in ancestors.iter_mut().enumerate().take(n) {
        let pos = position(k) * total;
        while c < last && (pos >= upper || clean(weights[c]) <= 0.0) {
            c += 1;
            upper += clean(weights[c]) as f64;
        }
        *slot = c as u32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_sum_to_n_and_skip_zero_weights() {
        let w = [0.0, 3.0, 0.0, 1.0, 0.0, 0.0, 4.0, 0.0];
        for scheme in [
            ResamplingScheme::Systematic,
            ResamplingScheme::Stratified,
            ResamplingScheme::Residual,
        ] {
            for key in 0..200 {
                let mut rng = SampleRng::new(1, 0, key, 0);
                let mut a = [u32::MAX; 8];
                assert!(resample(scheme, &w, &mut rng, &mut a));
                for &i in &a {
                    assert!(w[i as usize] > 0.0, "{scheme:?} picked {i}");
                }
            }
        }
        let mut a = [0u32; 4];
        assert!(!resample(
            ResamplingScheme::Systematic,
            &[0.0, f32::NAN, -1.0],
            &mut SampleRng::new(0, 0, 0, 0),
            &mut a
        ));
    }

    #[test]
    fn residual_is_deterministic_for_integer_shares() {
        let w = [0.25, 0.5, 0.25, 0.0];
        let mut a = [0u32; 4];
        resample(
            ResamplingScheme::Residual,
            &w,
            &mut SampleRng::new(0, 0, 0, 0),
            &mut a,
        );
        assert_eq!(a, [0, 1, 1, 2]);
    }
}
