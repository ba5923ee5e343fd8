//! The filter stage: sanitising, temporal smoothing and downsampling of environment frames.
//!
//! [`FrameFilter::process`] clamps invalid texels (non-finite ones to black, negative
//! components to 0), counting them and logging one warning per frame that had any, then
//! optionally blends the frame into an exponential moving average over time. [`downsample_area`]
//! (and [`FrameFilter::sampling_frame`]) reduces a frame to the resolution the sampling
//! distributions are built at, with exact solid-angle weights, so that `∫ L dω` is preserved.

use std::borrow::Cow;
use std::f64::consts::PI;

use glam::{DVec3, Vec3};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::frame::EnvFrame;

/// How a [`FrameFilter`] treats frames.
#[derive(Clone, Copy, Debug, PartialEq, Default)]
pub struct FilterConfig {
    /// Exponential moving average over time: the weight of the new frame, in `(0, 1]`
    /// (`out = ema · new + (1 - ema) · previous output`). `None` (or 1) disables smoothing.
    pub ema: Option<f32>,
    /// `(width, height)` of the frames the sampling distributions are built from; `None`
    /// keeps the frame's own resolution.
    pub sampling_size: Option<(u32, u32)>,
}

/// What [`FrameFilter::process`] found wrong in a frame.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FilterStats {
    /// Texels with a NaN or infinite component (set to black).
    pub non_finite: usize,
    /// Other texels with a negative component (those components set to 0).
    pub negative: usize,
}

impl FilterStats {
    /// Whether the frame was clean.
    pub fn is_clean(&self) -> bool {
        self.non_finite == 0 && self.negative == 0
    }
}

/// Sanitises `frame` in place: a texel with any non-finite component becomes black, negative
/// components of the others become 0. Returns the counts; logs nothing.
pub fn sanitise(frame: &mut EnvFrame) -> FilterStats {
    let w = frame.width() as usize;
    frame
        .texels_mut()
        .par_chunks_mut(w)
        .map(|row| {
            let mut stats = FilterStats::default();
            for t in row {
                if !t.is_finite() {
                    *t = Vec3::ZERO;
                    stats.non_finite += 1;
                } else if t.min_element() < 0.0 {
                    *t = t.max(Vec3::ZERO);
                    stats.negative += 1;
                }
            }
            stats
        })
        .reduce(FilterStats::default, |a, b| FilterStats {
            non_finite: a.non_finite + b.non_finite,
            negative: a.negative + b.negative,
        })
}

/// The sanitise-and-smooth stage, holding the moving average between frames.
#[derive(Clone, Debug)]
pub struct FrameFilter {
    cfg: FilterConfig,
    average: Option<EnvFrame>,
}

impl FrameFilter {
    /// A filter with configuration `cfg`.
    ///
    /// # Errors
    /// [`Error::Config`] when `ema` is outside `(0, 1]` or a sampling dimension is zero.
    pub fn new(cfg: FilterConfig) -> Result<Self> {
        if let Some(a) = cfg.ema
            && !(a > 0.0 && a <= 1.0)
        {
            return Err(Error::config(
                "ema weight",
                format!("{a} must be in (0, 1]"),
            ));
        }
        if let Some((w, h)) = cfg.sampling_size
            && (w == 0 || h == 0 || w as u64 * h as u64 > crate::io::MAX_TEXELS)
        {
            return Err(Error::config(
                "sampling size",
                format!("{w}x{h} must be at least 1x1 and not huge"),
            ));
        }
        Ok(FrameFilter { cfg, average: None })
    }

    /// The configuration.
    pub fn config(&self) -> &FilterConfig {
        &self.cfg
    }

    /// Forgets the moving average (the next frame starts it afresh).
    pub fn reset(&mut self) {
        self.average = None;
    }

    /// Sanitises `frame` (see [`sanitise`]), warning once, naming the frame, when it had
    /// invalid texels, then blends it into the moving average if one is configured. A frame
    /// whose size differs from the average's restarts the average. Returns the output frame
    /// (number and time of the input) and what was clamped.
    pub fn process(&mut self, mut frame: EnvFrame) -> (EnvFrame, FilterStats) {
        let stats = sanitise(&mut frame);
        if !stats.is_clean() {
            tracing::warn!(
                frame = frame.number,
                non_finite = stats.non_finite,
                negative = stats.negative,
                "frame {}: {} non-finite and {} negative texels clamped to 0",
                frame.number,
                stats.non_finite,
                stats.negative
            );
        }
        let Some(weight) = self.cfg.ema.filter(|&a| a < 1.0) else {
            return (frame, stats);
        };
        match &mut self.average {
            Some(avg) if avg.width() == frame.width() && avg.height() == frame.height() => {
                // avg ← weight · new + (1 − weight) · avg
                avg.texels_mut()
                    .par_iter_mut()
                    .zip(frame.texels().par_iter())
                    .for_each(|(a, &n)| *a = n * weight + *a * (1.0 - weight));
                avg.number = frame.number;
                avg.time = frame.time;
            }
            other => {
                if other.is_some() {
                    tracing::warn!(
                        frame = frame.number,
                        "frame size changed: the moving average restarts"
                    );
                }
                *other = Some(frame.clone());
            }
        }
        let out = self.average.clone().unwrap_or(frame);
        (out, stats)
    }

    /// `frame` at the configured sampling resolution (borrowed when it is already there).
    ///
    /// # Errors
    /// Never for a filter built by [`FrameFilter::new`]; see [`downsample_area`].
    pub fn sampling_frame<'a>(&self, frame: &'a EnvFrame) -> Result<Cow<'a, EnvFrame>> {
        match self.cfg.sampling_size {
            Some((w, h)) if (w, h) != (frame.width(), frame.height()) => {
                downsample_area(frame, w, h).map(Cow::Owned)
            }
            _ => Ok(Cow::Borrowed(frame)),
        }
    }
}

/// Source texels overlapping one target interval, with their (unnormalised) weights.
type Overlaps = Vec<Vec<(usize, f64)>>;

/// Column overlaps: target column `I` of `w` covers `[I·W, (I+1)·W)` and source column `i`
/// covers `[i·w, (i+1)·w)`, both in units of `1/(W·w)` of a turn; the weight is the integer
/// overlap length (proportional to `Δu`).
fn column_overlaps(src: usize, dst: usize) -> Overlaps {
    (0..dst)
        .map(|big| {
            let (a, b) = (big * src, (big + 1) * src);
            (a / dst..b.div_ceil(dst))
                .filter_map(|i| {
                    let overlap = b.min((i + 1) * dst).saturating_sub(a.max(i * dst));
                    (overlap > 0).then_some((i, overlap as f64))
                })
                .collect()
        })
        .collect()
}

/// Row overlaps: the weight of source row `j` in target row `J` is the solid-angle measure
/// `cos θa − cos θb` of the overlap `[θa, θb]` of their polar-angle intervals (per unit `Δφ`),
/// computed as `2 sin((θa+θb)/2) sin((θb−θa)/2)` for accuracy on thin rows.
fn row_overlaps(src: usize, dst: usize) -> Overlaps {
    let theta = |k: usize| PI * k as f64 / (src * dst) as f64;
    (0..dst)
        .map(|big| {
            let (a, b) = (big * src, (big + 1) * src);
            (a / dst..b.div_ceil(dst))
                .filter_map(|j| {
                    let (lo, hi) = (a.max(j * dst), b.min((j + 1) * dst));
                    if hi <= lo {
                        return None;
                    }
                    let (ta, tb) = (theta(lo), theta(hi));
                    Some((j, 2.0 * (0.5 * (ta + tb)).sin() * (0.5 * (tb - ta)).sin()))
                })
                .collect()
        })
        .collect()
}

/// Resamples `frame` to `width`×`height` by exact area weighting in solid angle: each target
/// texel is the solid-angle-weighted mean of the source texels it overlaps (fractional overlaps
/// included), `L'(I,J) = Σ L(i,j) Ω(i,j ∩ I,J) / Ω(I,J)`. Since every source texel's solid angle
/// is split exactly among the targets, `Σ L' Ω' = Σ L Ω`: the integral `∫ L dω` (and any
/// per-channel integral) is preserved up to rounding, whatever the two sizes.
///
/// # Errors
/// [`Error::Config`] when `width` or `height` is zero.
pub fn downsample_area(frame: &EnvFrame, width: u32, height: u32) -> Result<EnvFrame> {
    if width == 0 || height == 0 {
        return Err(Error::config(
            "sampling size",
            format!("{width}x{height} must be at least 1x1"),
        ));
    }
    let (sw, sh) = (frame.width() as usize, frame.height() as usize);
    let (dw, dh) = (width as usize, height as usize);
    let columns = column_overlaps(sw, dw);
    let rows = row_overlaps(sh, dh);
    // Horizontal pass: every source row reduced to dw columns (column weights sum to sw).
    let mut reduced = vec![DVec3::ZERO; sh * dw];
    reduced.par_chunks_mut(dw).enumerate().for_each(|(j, out)| {
        let src = frame.row(j as u32);
        for (o, overlaps) in out.iter_mut().zip(&columns) {
            let sum: DVec3 = overlaps
                .iter()
                .map(|&(i, wgt)| src[i].as_dvec3() * wgt)
                .sum();
            *o = sum / sw as f64;
        }
    });
    // Vertical pass: target rows as solid-angle-weighted means of the reduced rows.
    let mut texels = vec![Vec3::ZERO; dw * dh];
    texels
        .par_chunks_mut(dw)
        .zip(rows.par_iter())
        .for_each(|(out, overlaps)| {
            let total: f64 = overlaps.iter().map(|&(_, wgt)| wgt).sum();
            for (big, o) in out.iter_mut().enumerate() {
                let sum: DVec3 = overlaps
                    .iter()
                    .map(|&(j, wgt)| reduced[j * dw + big] * wgt)
                    .sum();
                *o = if total > 0.0 {
                    (sum / total).as_vec3()
                } else {
                    Vec3::ZERO
                };
            }
        });
    Ok(EnvFrame::new(
        frame.number,
        frame.time,
        width,
        height,
        texels,
    ))
}
