//! Environment frames: one lat-long HDR image of the environment at one instant.

use std::path::Path;
use std::sync::Arc;

use glam::Vec3;

use crate::error::{Error, Result};

/// The largest radiance magnitude a texel may have, in any channel. The estimators sum and
/// multiply radiance in `f32` (luminance times solid angles over a whole map, importance
/// ratios, reservoir weights), which stays finite with this much headroom below `f32::MAX`
/// (3.4·10³⁸); real scene-referred maps are many orders of magnitude below it (the sun's disc
/// is about 10⁹ cd/m²). The readers refuse maps with larger values ([`check_radiance`]).
pub const MAX_RADIANCE: f32 = 1e30;

/// Checks that every finite channel of `frame` has a magnitude of at most [`MAX_RADIANCE`]
/// (NaN and infinite texels are left to the pipeline's filter, which zeroes and counts them).
///
/// # Errors
/// [`Error::InvalidFile`] naming `path`, the frame (when `frame` is given), the first texel
/// at fault and its value.
pub fn check_radiance(frame: &EnvFrame, path: &Path, frame_number: Option<i64>) -> Result<()> {
    let too_large = |t: &Vec3| {
        t.to_array()
            .iter()
            .any(|v| v.is_finite() && v.abs() > MAX_RADIANCE)
    };
    let Some(k) = frame.texels().iter().position(too_large) else {
        return Ok(());
    };
    let t = frame.texels()[k];
    let w = frame.width() as usize;
    Err(Error::InvalidFile {
        path: path.to_path_buf(),
        frame: frame_number,
        reason: format!(
            "texel ({}, {}) has radiance ({:e}, {:e}, {:e}), beyond the limit of {MAX_RADIANCE:e} \
             that keeps rendering finite; the file is corrupt or in the wrong unit, so rescale it",
            k % w,
            k / w,
            t.x,
            t.y,
            t.z
        ),
    })
}

/// Rec. 709 luminance of a linear RGB colour, the importance used by every sampler.
#[inline]
pub fn luminance(c: Vec3) -> f32 {
    0.2126 * c.x + 0.7152 * c.y + 0.0722 * c.z
}

/// One frame of an environment stream: a W×H equirectangular (lat-long) map of linear RGB
/// radiance, rows top (+Y) to bottom, with the frame's number and timestamp.
///
/// The texels are shared between clones (a 4096×2048 map is 96 MB): cloning a frame costs a
/// reference count, and [`Self::texels_mut`] copies them first only while another clone holds
/// them, so a clone never sees another's writes. The temporal estimators keep the last frame
/// this way.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvFrame {
    /// The frame number (as in the sequence's file names; it need not start at 0).
    pub number: i64,
    /// Seconds since the start of the stream.
    pub time: f64,
    width: u32,
    height: u32,
    texels: Arc<Vec<Vec3>>,
}

impl EnvFrame {
    /// A frame from row-major texels, rows top to bottom.
    ///
    /// # Panics
    /// If `texels.len() != width * height` or either dimension is zero.
    pub fn new(index: i64, time: f64, width: u32, height: u32, texels: Vec<Vec3>) -> Self {
        assert!(
            width > 0 && height > 0,
            "environment frame must not be empty"
        );
        assert_eq!(
            texels.len(),
            width as usize * height as usize,
            "texel count must be width*height"
        );
        EnvFrame {
            number: index,
            time,
            width,
            height,
            texels: Arc::new(texels),
        }
    }

    /// A frame of constant radiance `value`, handy for furnace tests.
    pub fn constant(width: u32, height: u32, value: Vec3) -> Self {
        Self::new(
            0,
            0.0,
            width,
            height,
            vec![value; width as usize * height as usize],
        )
    }

    /// Width in texels (the φ direction).
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in texels (the θ direction).
    pub fn height(&self) -> u32 {
        self.height
    }

    /// All texels, row-major, rows top to bottom.
    pub fn texels(&self) -> &[Vec3] {
        &self.texels
    }

    /// All texels, mutable.
    pub fn texels_mut(&mut self) -> &mut [Vec3] {
        Arc::make_mut(&mut self.texels).as_mut_slice()
    }

    /// Whether `self` and `other` share their texels (one is a clone of the other, neither
    /// written since).
    pub fn shares_texels(&self, other: &EnvFrame) -> bool {
        Arc::ptr_eq(&self.texels, &other.texels)
    }

    /// One row of texels (`j = 0` is the top row, around +Y).
    pub fn row(&self, j: u32) -> &[Vec3] {
        let w = self.width as usize;
        &self.texels[j as usize * w..(j as usize + 1) * w]
    }

    /// The frame with every texel repeated `k × k` times: the same radiance function on a map
    /// `k` times as wide (a 1024×512 map at 4096×2048, as 4K maps are), for measuring how
    /// work grows with the map's resolution.
    pub fn upsampled(&self, k: u32) -> EnvFrame {
        let (w, h) = (self.width(), self.height());
        let mut texels = Vec::with_capacity((w * h * k * k) as usize);
        for j in 0..h * k {
            for i in 0..w * k {
                texels.push(self.texel(i / k, j / k));
            }
        }
        EnvFrame::new(self.number, self.time, w * k, h * k, texels)
    }

    /// The texel at column `i`, row `j`.
    #[inline]
    pub fn texel(&self, i: u32, j: u32) -> Vec3 {
        self.texels[j as usize * self.width as usize + i as usize]
    }

    /// Radiance arriving from direction `dir` (unit length), with the piecewise-constant texel
    /// model that the samplers use.
    #[inline]
    pub fn radiance(&self, dir: Vec3) -> Vec3 {
        let (i, j) = crate::sampling::latlong::direction_to_texel(dir, self.width, self.height);
        self.texel(i, j)
    }

    /// Consumes the frame, returning its texels.
    pub fn into_texels(self) -> Vec<Vec3> {
        Arc::unwrap_or_clone(self.texels)
    }
}

/// One rendered image: W×H linear RGB radiance, rows top to bottom, with the number of the
/// environment frame it was lit by.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderedFrame {
    /// The environment frame's number.
    pub number: i64,
    /// Seconds since the start of the stream.
    pub time: f64,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major pixels, rows top to bottom.
    pub pixels: Vec<Vec3>,
}

impl RenderedFrame {
    /// A black image.
    pub fn black(index: i64, time: f64, width: u32, height: u32) -> Self {
        RenderedFrame {
            number: index,
            time,
            width,
            height,
            pixels: vec![Vec3::ZERO; width as usize * height as usize],
        }
    }

    /// The pixel at column `x`, row `y`.
    #[inline]
    pub fn pixel(&self, x: u32, y: u32) -> Vec3 {
        self.pixels[y as usize * self.width as usize + x as usize]
    }
}

/// Summary statistics of an environment frame's raw texels, as `dynibl info` reports them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrameStatistics {
    /// Smallest finite luminance (may be negative).
    pub min_luminance: f32,
    /// Largest finite luminance.
    pub max_luminance: f32,
    /// Mean finite luminance over texels (not weighted by solid angle).
    pub mean_luminance: f64,
    /// Mean luminance weighted by each texel's solid angle: `(1/4π) ∫ L̄ dω`.
    pub mean_luminance_sphere: f64,
    /// Smallest positive finite luminance, the floor of the dynamic range.
    pub min_positive_luminance: f32,
    /// Texels with a NaN or infinite channel.
    pub non_finite: usize,
    /// Finite texels with a negative channel.
    pub negative: usize,
}

impl FrameStatistics {
    /// Statistics of `frame`.
    pub fn of(frame: &EnvFrame) -> Self {
        let mut s = FrameStatistics {
            min_luminance: f32::INFINITY,
            max_luminance: f32::NEG_INFINITY,
            mean_luminance: 0.0,
            mean_luminance_sphere: 0.0,
            min_positive_luminance: f32::INFINITY,
            non_finite: 0,
            negative: 0,
        };
        let mut finite = 0usize;
        for j in 0..frame.height() {
            let row_weight = crate::sampling::latlong::row_solid_angle(j, frame.height()) as f64
                / frame.width() as f64;
            for &c in frame.row(j) {
                if !c.is_finite() {
                    s.non_finite += 1;
                    continue;
                }
                if c.min_element() < 0.0 {
                    s.negative += 1;
                }
                let y = luminance(c);
                finite += 1;
                s.min_luminance = s.min_luminance.min(y);
                s.max_luminance = s.max_luminance.max(y);
                if y > 0.0 {
                    s.min_positive_luminance = s.min_positive_luminance.min(y);
                }
                s.mean_luminance += y as f64;
                s.mean_luminance_sphere += y as f64 * row_weight;
            }
        }
        if finite > 0 {
            s.mean_luminance /= finite as f64;
        }
        s.mean_luminance_sphere /= 4.0 * std::f64::consts::PI;
        s
    }

    /// Dynamic range in stops, `log2(max / min positive)`; 0 when no texel is positive.
    pub fn dynamic_range_stops(&self) -> f64 {
        if self.max_luminance > 0.0 && self.min_positive_luminance.is_finite() {
            (self.max_luminance as f64 / self.min_positive_luminance as f64).log2()
        } else {
            0.0
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn statistics_of_a_known_frame() {
        let mut f = EnvFrame::constant(4, 2, Vec3::splat(2.0));
        f.texels_mut()[0] = Vec3::new(f32::NAN, 0.0, 0.0);
        f.texels_mut()[1] = Vec3::new(-1.0, -1.0, -1.0);
        f.texels_mut()[2] = Vec3::splat(0.25);
        let s = FrameStatistics::of(&f);
        assert_eq!((s.non_finite, s.negative), (1, 1));
        assert!((s.max_luminance - 2.0).abs() < 1e-6 && (s.min_luminance + 1.0).abs() < 1e-6);
        assert!((s.dynamic_range_stops() - 3.0).abs() < 1e-5);
        // Seven finite texels: -1, 0.25 and five of 2.
        assert!((s.mean_luminance - (-1.0 + 0.25 + 5.0 * 2.0) / 7.0).abs() < 1e-6);
        // A constant map's sphere average is the constant.
        let c = FrameStatistics::of(&EnvFrame::constant(8, 4, Vec3::ONE));
        assert!((c.mean_luminance_sphere - 1.0).abs() < 1e-5);
    }
}
