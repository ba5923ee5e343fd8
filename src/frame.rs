//! Environment frames: one lat-long HDR image of the environment at one instant.

use glam::Vec3;

/// Rec. 709 luminance of a linear RGB colour, the importance used by every sampler.
#[inline]
pub fn luminance(c: Vec3) -> f32 {
    0.2126 * c.x + 0.7152 * c.y + 0.0722 * c.z
}

/// One frame of an environment stream: a W×H equirectangular (lat-long) map of linear RGB
/// radiance, rows top (+Y) to bottom, with the frame's number and timestamp.
#[derive(Clone, Debug, PartialEq)]
pub struct EnvFrame {
    /// The frame number (as in the sequence's file names; it need not start at 0).
    pub index: i64,
    /// Seconds since the start of the stream.
    pub time: f64,
    width: u32,
    height: u32,
    texels: Vec<Vec3>,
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
            index,
            time,
            width,
            height,
            texels,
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
        &mut self.texels
    }

    /// One row of texels (`j = 0` is the top row, around +Y).
    pub fn row(&self, j: u32) -> &[Vec3] {
        let w = self.width as usize;
        &self.texels[j as usize * w..(j as usize + 1) * w]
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
        self.texels
    }
}

/// One rendered image: W×H linear RGB radiance, rows top to bottom, with the number of the
/// environment frame it was lit by.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// The environment frame's number.
    pub index: i64,
    /// Seconds since the start of the stream.
    pub time: f64,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Row-major pixels, rows top to bottom.
    pub pixels: Vec<Vec3>,
}

impl Frame {
    /// A black image.
    pub fn black(index: i64, time: f64, width: u32, height: u32) -> Self {
        Frame {
            index,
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
