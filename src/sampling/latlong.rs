//! The equirectangular (lat-long) parameterisation of the sphere, fixed for the whole crate.
//!
//! A direction `d = (x, y, z)` (right-handed, +Y up) maps to
//! `u = atan2(x, -z) / 2π` wrapped into `[0, 1)` and `v = acos(y) / π`; the inverse is
//! `φ = 2πu`, `θ = πv`, `d = (sin φ sin θ, cos θ, -cos φ sin θ)`. This is the convention of
//! Mitsuba 3's `envmap` emitter. Texel `(i, j)` of a W×H map covers `u ∈ [i/W, (i+1)/W)`,
//! `v ∈ [j/H, (j+1)/H)`. The area element is `dω = 2π² sin θ du dv`, so a density over
//! `(u, v)` converts to solid angle as `pdf_ω = pdf_uv / (2π² sin θ)`.

use glam::{Vec2, Vec3};
use std::f32::consts::PI;

/// `2π²`, the Jacobian constant between `(u, v)` and solid angle.
pub const TWO_PI_SQ: f32 = 2.0 * PI * PI;

/// Lat-long coordinates `(u, v) ∈ [0,1)×[0,1]` of a unit direction.
#[inline]
pub fn direction_to_uv(d: Vec3) -> Vec2 {
    let mut u = d.x.atan2(-d.z) * (0.5 / PI);
    if u < 0.0 {
        u += 1.0;
    }
    // atan2 may return exactly π, and u + 1 may round up to 1.0.
    if u >= 1.0 {
        u = 0.0;
    }
    let v = d.y.clamp(-1.0, 1.0).acos() * (1.0 / PI);
    Vec2::new(u, v)
}

/// The unit direction at lat-long coordinates `uv`.
#[inline]
pub fn uv_to_direction(uv: Vec2) -> Vec3 {
    let phi = 2.0 * PI * uv.x;
    let theta = PI * uv.y;
    let (sin_phi, cos_phi) = phi.sin_cos();
    let (sin_theta, cos_theta) = theta.sin_cos();
    Vec3::new(sin_phi * sin_theta, cos_theta, -cos_phi * sin_theta)
}

/// The unit direction at polar cosine `cos θ` and azimuth `φ`: `(sin φ sin θ, cos θ, −cos φ sin θ)`,
/// with `sin θ = √((1 − cos θ)(1 + cos θ))`, free of cancellation near the poles.
#[inline]
pub fn direction_at(cos_theta: f32, phi: f32) -> Vec3 {
    let sin_theta = ((1.0 - cos_theta) * (1.0 + cos_theta)).max(0.0).sqrt();
    let (sin_phi, cos_phi) = phi.sin_cos();
    Vec3::new(sin_phi * sin_theta, cos_theta, -cos_phi * sin_theta)
}

/// The texel `(i, j)` of a `width`×`height` map that contains lat-long coordinates `uv`.
#[inline]
pub fn uv_to_texel(uv: Vec2, width: u32, height: u32) -> (u32, u32) {
    let i = ((uv.x * width as f32) as u32).min(width - 1);
    let j = ((uv.y * height as f32) as u32).min(height - 1);
    (i, j)
}

/// The texel of a `width`×`height` map that direction `d` falls in.
#[inline]
pub fn direction_to_texel(d: Vec3, width: u32, height: u32) -> (u32, u32) {
    uv_to_texel(direction_to_uv(d), width, height)
}

/// Converts a density over `(u, v)` into a density over solid angle at polar angle `θ`.
/// Returns 0 at the poles, where the map has no area.
#[inline]
pub fn pdf_uv_to_solid_angle(pdf_uv: f32, sin_theta: f32) -> f32 {
    if sin_theta <= 0.0 {
        0.0
    } else {
        pdf_uv / (TWO_PI_SQ * sin_theta)
    }
}

/// `cos θ` at the `height + 1` row edges of a lat-long map, `cos(π j / H)` for `j = 0..=H`,
/// rounded to `f32`: the edges the environment samplers place directions between, so every
/// table built over the rows uses the same ones.
pub fn row_edge_cosines(height: u32) -> Vec<f32> {
    let h = f64::from(height);
    (0..=height)
        .map(|j| (std::f64::consts::PI * f64::from(j) / h).cos() as f32)
        .collect()
}

/// Solid angle covered by row `j` of a map with `height` rows (every texel of the row covers
/// this divided by the width): `2π (cos θ₀ − cos θ₁) = 4π sin(π (2j+1) / 2H) sin(π / 2H)`, the
/// product form, which does not cancel near the poles.
#[inline]
pub fn row_solid_angle(j: u32, height: u32) -> f32 {
    let h = height as f64;
    let mid = std::f64::consts::PI * (2 * j + 1) as f64 / (2.0 * h);
    let half = std::f64::consts::PI / (2.0 * h);
    (4.0 * std::f64::consts::PI * mid.sin() * half.sin()) as f32
}

/// Rotates a direction about +Y by `angle` radians (counter-clockwise seen from above), which
/// shifts its `u` coordinate by `-angle / 2π`.
#[inline]
pub fn rotate_y(d: Vec3, angle: f32) -> Vec3 {
    let (s, c) = angle.sin_cos();
    Vec3::new(c * d.x + s * d.z, d.y, -s * d.x + c * d.z)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_map_to_documented_coordinates() {
        // -Z is the centre of the map's left edge (u = 0), +X a quarter across, +Y the top row.
        let uv = direction_to_uv(Vec3::NEG_Z);
        assert!(uv.x.abs() < 1e-6 && (uv.y - 0.5).abs() < 1e-6);
        let uv = direction_to_uv(Vec3::X);
        assert!((uv.x - 0.25).abs() < 1e-6);
        let uv = direction_to_uv(Vec3::Z);
        assert!((uv.x - 0.5).abs() < 1e-6);
        let uv = direction_to_uv(Vec3::NEG_X);
        assert!((uv.x - 0.75).abs() < 1e-6);
        assert!(direction_to_uv(Vec3::Y).y.abs() < 1e-6);
        assert!((direction_to_uv(Vec3::NEG_Y).y - 1.0).abs() < 1e-6);
    }

    #[test]
    fn uv_round_trip() {
        for a in 0..37 {
            for b in 1..19 {
                let uv = Vec2::new(a as f32 / 37.0, b as f32 / 19.0);
                let back = direction_to_uv(uv_to_direction(uv));
                assert!((back - uv).abs().max_element() < 2e-5, "{uv} -> {back}");
            }
        }
    }

    #[test]
    fn rows_cover_the_sphere() {
        let total: f32 = (0..64).map(|j| row_solid_angle(j, 64)).sum();
        assert!((total - 4.0 * PI).abs() < 1e-4);
    }

    #[test]
    fn rotation_shifts_u() {
        let d = uv_to_direction(Vec2::new(0.1, 0.3));
        let r = rotate_y(d, 0.5);
        let du = direction_to_uv(d).x - direction_to_uv(r).x;
        assert!((du - 0.5 / (2.0 * PI)).abs() < 1e-5, "{du}");
    }
}
