//! The pinhole perspective camera: its pose in world space, vertical field of view and image
//! size, the primary ray through any point of a pixel, and the fixed stratified sub-pixel
//! positions every frame uses. Cameras follow glTF: they look down their local −Z axis with +Y
//! up and +X to the right; pixel (0, 0) is the top-left corner of the image.

use glam::{Mat4, Vec2, Vec3};

use crate::error::{Error, Result};

/// A perspective pinhole camera with an orthonormal, right-handed pose.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Camera {
    position: Vec3,
    right: Vec3,
    up: Vec3,
    back: Vec3,
    yfov: f32,
    tan_half_yfov: f32,
    width: u32,
    height: u32,
}

impl Camera {
    /// A camera at `eye` looking at `target`, with `up` as the approximate up direction, a
    /// vertical field of view of `yfov` radians and an image of `width × height` pixels.
    ///
    /// # Errors
    /// [`Error::Config`] when the size is zero, `yfov` is outside (0, π), or the view
    /// direction is zero, non-finite or parallel to `up`.
    pub fn look_at(
        eye: Vec3,
        target: Vec3,
        up: Vec3,
        yfov: f32,
        width: u32,
        height: u32,
    ) -> Result<Self> {
        let back = (eye - target).normalize_or_zero();
        let right = up.cross(back).normalize_or_zero();
        if back == Vec3::ZERO || right == Vec3::ZERO || !eye.is_finite() || !right.is_finite() {
            return Err(Error::config(
                "camera",
                "the view direction is zero or parallel to the up vector",
            ));
        }
        let up = back.cross(right);
        Self::from_basis(eye, right, up, back, yfov, width, height)
    }

    /// A camera whose pose is the glTF node transform `world_from_camera` (the camera looks down
    /// the transformed −Z axis, with the transformed +Y as up). Scale and shear are removed by
    /// Gram-Schmidt orthonormalisation of the −Z and +Y axes; a mirroring transform yields the
    /// unmirrored camera.
    ///
    /// # Errors
    /// [`Error::Config`] when the transform is singular or non-finite, or as [`Self::look_at`].
    pub fn from_world_from_camera(
        world_from_camera: Mat4,
        yfov: f32,
        width: u32,
        height: u32,
    ) -> Result<Self> {
        let position = world_from_camera.w_axis.truncate();
        let z = world_from_camera.z_axis.truncate();
        let y = world_from_camera.y_axis.truncate();
        let back = z.normalize_or_zero();
        // Gram-Schmidt: remove from y its component along back.
        let up = (y - y.dot(back) * back).normalize_or_zero();
        let right = up.cross(back);
        if !position.is_finite() || back == Vec3::ZERO || up == Vec3::ZERO || !right.is_finite() {
            return Err(Error::config(
                "camera",
                "the camera transform is singular or not finite",
            ));
        }
        Self::from_basis(position, right, up, back, yfov, width, height)
    }

    fn from_basis(
        position: Vec3,
        right: Vec3,
        up: Vec3,
        back: Vec3,
        yfov: f32,
        width: u32,
        height: u32,
    ) -> Result<Self> {
        if !(yfov > 0.0 && yfov < std::f32::consts::PI) {
            return Err(Error::config(
                "camera yfov",
                format!("{yfov} rad is outside (0, π)"),
            ));
        }
        check_size(width, height)?;
        Ok(Camera {
            position,
            right,
            up,
            back,
            yfov,
            tan_half_yfov: (0.5 * yfov).tan(),
            width,
            height,
        })
    }

    /// A camera framing the bounding box `(min, max)`: it looks at the box's centre from the +Z
    /// side, about 19° above the horizon, with a 40° vertical field of view, far enough away that
    /// the box's bounding sphere fits both the vertical and horizontal field of view.
    ///
    /// # Errors
    /// As [`Self::look_at`] (a zero size, or non-finite bounds).
    pub fn framing(min: Vec3, max: Vec3, width: u32, height: u32) -> Result<Self> {
        check_size(width, height)?;
        let yfov = 40f32.to_radians();
        let centre = 0.5 * (min + max);
        let radius = (0.5 * (max - min).length()).max(1e-3);
        let aspect = width as f32 / height as f32;
        // The half-angle of the narrower field of view; the horizontal one has
        // tan(hfov/2) = aspect · tan(yfov/2).
        let half_fov = (0.5 * yfov).tan().min(aspect * (0.5 * yfov).tan()).atan();
        let distance = 1.05 * radius / half_fov.sin();
        let towards_eye = Vec3::new(0.0, 0.35, 1.0).normalize();
        Self::look_at(
            centre + distance * towards_eye,
            centre,
            Vec3::Y,
            yfov,
            width,
            height,
        )
    }

    /// The same camera with another image size. The vertical field of view is kept; the
    /// horizontal one follows the new aspect ratio.
    ///
    /// # Errors
    /// [`Error::Config`] when either dimension is zero.
    pub fn with_size(self, width: u32, height: u32) -> Result<Self> {
        check_size(width, height)?;
        Ok(Camera {
            width,
            height,
            ..self
        })
    }

    /// The primary ray through the point `subpixel` ∈ [0,1)² of pixel `(pixel_x, pixel_y)`
    /// (`(0.5, 0.5)` is the pixel's centre; values outside [0,1) extrapolate linearly), as
    /// `(origin, unit direction)`. With NDC `x = 2 (px + sx) / W − 1`, `y = 1 − 2 (py + sy) / H`
    /// the camera-space direction is `(x · aspect · tan(yfov/2), y · tan(yfov/2), −1)`.
    #[inline]
    pub fn ray(&self, pixel_x: u32, pixel_y: u32, subpixel: Vec2) -> (Vec3, Vec3) {
        let film = Vec2::new(pixel_x as f32 + subpixel.x, pixel_y as f32 + subpixel.y);
        let ndc_x = 2.0 * film.x / self.width as f32 - 1.0;
        let ndc_y = 1.0 - 2.0 * film.y / self.height as f32;
        let x = ndc_x * self.aspect_ratio() * self.tan_half_yfov;
        let y = ndc_y * self.tan_half_yfov;
        let dir = (x * self.right + y * self.up - self.back).normalize();
        (self.position, dir)
    }

    /// The camera's position in world space.
    pub fn position(&self) -> Vec3 {
        self.position
    }

    /// The unit viewing direction (the camera's −Z axis) in world space.
    pub fn forward(&self) -> Vec3 {
        -self.back
    }

    /// The unit up direction (the camera's +Y axis) in world space.
    pub fn up(&self) -> Vec3 {
        self.up
    }

    /// The unit right direction (the camera's +X axis) in world space.
    pub fn right(&self) -> Vec3 {
        self.right
    }

    /// The rigid transform from camera space to world space (columns: right, up, back, position).
    pub fn world_from_camera(&self) -> Mat4 {
        Mat4::from_cols(
            self.right.extend(0.0),
            self.up.extend(0.0),
            self.back.extend(0.0),
            self.position.extend(1.0),
        )
    }

    /// The vertical field of view in radians.
    pub fn yfov(&self) -> f32 {
        self.yfov
    }

    /// `tan(yfov / 2)`, the half-height of the image plane at unit distance.
    pub fn tan_half_yfov(&self) -> f32 {
        self.tan_half_yfov
    }

    /// Image width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Image height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// `width / height`.
    pub fn aspect_ratio(&self) -> f32 {
        self.width as f32 / self.height as f32
    }
}

fn check_size(width: u32, height: u32) -> Result<()> {
    if width == 0 || height == 0 {
        return Err(Error::config(
            "size",
            format!("{width}x{height}: both dimensions must be at least 1"),
        ));
    }
    Ok(())
}

/// The `s` fixed sub-pixel positions in [0,1)² used for `s` samples per pixel, the same for
/// every pixel and frame.
///
/// The unit square is cut into `s` cells of equal area 1/s and each position is a cell's
/// centre: `r = ⌊√s⌋` rows, row `k` holding `n_k` cells (`n_k` differ by at most one and sum to
/// `s`) and having height `n_k / s`, so each cell is `1/n_k` wide. For a square `s = r²` this is
/// the regular `r × r` grid of cell centres, for `s = 1` the pixel centre. Positions are listed
/// row by row, top to bottom, left to right. `s = 0` gives no positions.
///
/// Equal areas make the average over the positions a midpoint-rule quadrature of the pixel
/// (exact for functions linear in x and y); cell centres keep every point of the pixel within
/// half a cell diagonal of a sample.
pub fn pixel_offsets(s: u32) -> Vec<Vec2> {
    if s == 0 {
        return Vec::new();
    }
    let rows = s.isqrt();
    let mut out = Vec::with_capacity(s as usize);
    let mut y0 = 0.0f64;
    for k in 0..rows {
        // Distribute s over the rows: the first (s mod rows) rows get one extra cell.
        let n_k = s / rows + u32::from(k < s % rows);
        let height = f64::from(n_k) / f64::from(s);
        let y = y0 + 0.5 * height;
        for i in 0..n_k {
            let x = (f64::from(i) + 0.5) / f64::from(n_k);
            out.push(Vec2::new(x as f32, y as f32));
        }
        y0 += height;
    }
    out
}
