//! One HDR image animated over time: a rotation about +Y and an exposure ramp.
//!
//! Frame `n` of a [`FrameRange`] at `R` frames per second has time `t = |n - first| / R`. The
//! environment is rotated by `angle = rotation · t` about +Y: frame `t` sees, in direction `d`,
//! what the original image shows in direction `rotate_y(d, -angle)` (see
//! [`crate::sampling::latlong::rotate_y`]). In lat-long coordinates that is a shift of every
//! row by `s = angle / 2π` in `u`: the output at `u` is the original at `u + s`.
//!
//! The shift is resampled exactly for the piecewise-constant texel model: output texel `i`
//! covers `u ∈ [i/W, (i+1)/W)`, which is the original over `[(i+s·W)/W, (i+1+s·W)/W)`; with
//! `s·W = m + f` (`m` whole, `f ∈ [0, 1)`) that interval overlaps original texels `i+m` and
//! `i+m+1` by `1-f` and `f`, so `L'ᵢ = (1-f) L_{i+m} + f L_{i+m+1}`. This is the box-filtered
//! (area-average) rotation: it preserves each row's integral, hence `∫ L dω`, exactly, and it
//! is an exact column shift (no blur) when the shift is a whole number of texels.
//!
//! The exposure ramp scales radiance by `2^EV`, EV going linearly from `exposure_ev.0` at the
//! first frame to `exposure_ev.1` at the last.

use std::path::Path;

use glam::Vec3;
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::frame::EnvFrame;

use super::EnvSource;
use super::pattern::FrameRange;
use crate::io::read_image;

/// How an [`AnimatedImage`] moves.
#[derive(Clone, Debug, PartialEq)]
pub struct AnimationConfig {
    /// Rotation of the environment about +Y, degrees per second (counter-clockwise seen from
    /// above, as [`crate::sampling::latlong::rotate_y`]).
    pub rotation_deg_per_s: f64,
    /// EV at the first and at the last frame; radiance is scaled by `2^EV`.
    pub exposure_ev: (f32, f32),
    /// The frame numbers to produce.
    pub frames: FrameRange,
    /// Frames per second.
    pub frame_rate: f64,
}

/// Rotates an environment map by `angle` radians about +Y: the result at direction `d` is
/// `frame` at `rotate_y(d, -angle)`, resampled by exact area averaging of the two overlapped
/// texels of each row (see the module docs). Index and time are copied from `frame`.
pub fn rotate_about_y(frame: &EnvFrame, angle: f64) -> EnvFrame {
    let w = frame.width() as usize;
    // Shift in texels, s·W = m + f, reduced into [0, W).
    let turns = (angle / std::f64::consts::TAU).rem_euclid(1.0);
    let mut shift = turns * w as f64;
    // A shift within 1e-6 texel of a whole number is that whole number (exact copy).
    let nearest = shift.round();
    if (shift - nearest).abs() < 1e-6 {
        shift = nearest;
    }
    let m = shift.floor() as usize % w;
    let f = (shift - shift.floor()) as f32;
    let mut texels = vec![Vec3::ZERO; frame.texels().len()];
    texels
        .par_chunks_mut(w)
        .zip(frame.texels().par_chunks(w))
        .for_each(|(out, src)| {
            if f == 0.0 {
                // out[i] = src[(i + m) mod W].
                out[..w - m].copy_from_slice(&src[m..]);
                out[w - m..].copy_from_slice(&src[..m]);
            } else {
                for (i, o) in out.iter_mut().enumerate() {
                    let a = src[(i + m) % w];
                    let b = src[(i + m + 1) % w];
                    *o = a * (1.0 - f) + b * f;
                }
            }
        });
    EnvFrame::new(
        frame.number,
        frame.time,
        frame.width(),
        frame.height(),
        texels,
    )
}

/// A single image turned into a stream by [`AnimationConfig`].
#[derive(Debug)]
pub struct AnimatedImage {
    image: EnvFrame,
    config: AnimationConfig,
    frames: Vec<i64>,
    next: usize,
    name: String,
}

impl AnimatedImage {
    /// Animates `image`; `name` is only used by [`EnvSource::describe`].
    ///
    /// # Errors
    /// [`Error::Config`] for a non-positive frame rate or a non-finite rotation or exposure.
    pub fn new(image: EnvFrame, config: AnimationConfig, name: impl Into<String>) -> Result<Self> {
        if !(config.frame_rate.is_finite() && config.frame_rate > 0.0) {
            return Err(Error::config(
                "frame rate",
                format!("{} must be a positive number", config.frame_rate),
            ));
        }
        if !config.rotation_deg_per_s.is_finite() {
            return Err(Error::config(
                "rotation",
                format!("{} deg/s is not finite", config.rotation_deg_per_s),
            ));
        }
        let (a, b) = config.exposure_ev;
        if !(a.is_finite() && b.is_finite() && a.abs() <= 64.0 && b.abs() <= 64.0) {
            return Err(Error::config(
                "exposure ramp",
                format!("EV {a}..{b} must be finite and within ±64"),
            ));
        }
        // The brightest frame must stay within the readers' limit once the ramp scales it.
        let brightest = image
            .texels()
            .iter()
            .flat_map(|t| t.to_array())
            .filter(|v| v.is_finite())
            .fold(0.0f32, |m, v| m.max(v.abs()));
        let gain = a.max(b).exp2();
        if brightest * gain > crate::frame::MAX_RADIANCE {
            return Err(Error::config(
                "exposure ramp",
                format!(
                    "EV {} scales the brightest texel of {} ({brightest:e}) beyond the limit of \
                     {:e} that keeps rendering finite; lower the exposure",
                    a.max(b),
                    name.into(),
                    crate::frame::MAX_RADIANCE
                ),
            ));
        }
        let frames = config.frames.to_vec();
        Ok(AnimatedImage {
            image,
            config,
            frames,
            next: 0,
            name: name.into(),
        })
    }

    /// Reads the image at `path` (EXR or Radiance `.hdr`) and animates it.
    ///
    /// # Errors
    /// As [`read_image`] and [`AnimatedImage::new`].
    pub fn open(path: impl AsRef<Path>, config: AnimationConfig) -> Result<Self> {
        let path = path.as_ref();
        let image = read_image(path)?;
        Self::new(image, config, path.display().to_string())
    }

    /// The `position`-th frame of the stream (0 is the first), or `None` past the end.
    pub fn frame_at(&self, position: usize) -> Option<EnvFrame> {
        let &n = self.frames.get(position)?;
        let time = (n - self.frames[0]).unsigned_abs() as f64 / self.config.frame_rate;
        let angle = self.config.rotation_deg_per_s.to_radians() * time;
        let (ev0, ev1) = self.config.exposure_ev;
        let along = if self.frames.len() > 1 {
            position as f32 / (self.frames.len() - 1) as f32
        } else {
            0.0
        };
        let scale = (ev0 + (ev1 - ev0) * along).exp2();
        let mut frame = rotate_about_y(&self.image, angle);
        if scale != 1.0 {
            frame.texels_mut().par_iter_mut().for_each(|t| *t *= scale);
        }
        frame.number = n;
        frame.time = time;
        Some(frame)
    }
}

impl EnvSource for AnimatedImage {
    fn next_frame(&mut self) -> Result<Option<EnvFrame>> {
        let frame = self.frame_at(self.next);
        if frame.is_some() {
            self.next += 1;
        }
        Ok(frame)
    }

    fn frame_rate(&self) -> f64 {
        self.config.frame_rate
    }

    fn len_hint(&self) -> Option<usize> {
        Some(self.frames.len() - self.next)
    }

    fn describe(&self) -> String {
        format!(
            "animated image {} ({}x{}, {} frames at {} fps, {} deg/s, EV {}..{})",
            self.name,
            self.image.width(),
            self.image.height(),
            self.frames.len(),
            self.config.frame_rate,
            self.config.rotation_deg_per_s,
            self.config.exposure_ev.0,
            self.config.exposure_ev.1
        )
    }

    fn size(&self) -> Option<(u32, u32)> {
        Some((self.image.width(), self.image.height()))
    }
}
