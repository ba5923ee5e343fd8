//! Surface descriptions as a scene carries them: [`SceneMaterial`], the glTF 2.0
//! metallic-roughness parameters with `KHR_materials_specular`, and [`Texture`], a base-colour
//! image decoded from sRGB into linear RGB and sampled bilinearly with repeat wrapping. The
//! renderer maps these onto its BRDFs; this module knows nothing of shading.

use glam::{Vec2, Vec3};

/// An index into [`crate::scene::Scene::textures`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct TextureId(pub u32);

/// The parameters of a glTF 2.0 metallic-roughness material with `KHR_materials_specular`.
/// The effective base colour at a point is `base_color` times the texture's linear RGB
/// ([`Self::base_color_at`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SceneMaterial {
    /// Linear RGB base colour factor (`baseColorFactor`, alpha dropped).
    pub base_color: Vec3,
    /// The base-colour texture, if any, looked up with the mesh's texture coordinates.
    pub base_color_texture: Option<TextureId>,
    /// `metallicFactor` in [0, 1]: 0 is a dielectric, 1 a metal.
    pub metallic: f32,
    /// Perceptual `roughnessFactor` in [0, 1] (GGX α = roughness²).
    pub roughness: f32,
    /// `KHR_materials_specular` `specularFactor`: scales the dielectric specular lobe.
    pub specular_factor: f32,
    /// `KHR_materials_specular` `specularColorFactor`: tints the dielectric F0.
    pub specular_color: Vec3,
}

impl Default for SceneMaterial {
    /// The glTF default material: white, fully metallic, fully rough, default specular.
    fn default() -> Self {
        SceneMaterial {
            base_color: Vec3::ONE,
            base_color_texture: None,
            metallic: 1.0,
            roughness: 1.0,
            specular_factor: 1.0,
            specular_color: Vec3::ONE,
        }
    }
}

impl SceneMaterial {
    /// A dielectric with default specular: Lambertian diffuse of `base_color` plus a GGX lobe of
    /// the given roughness.
    pub fn dielectric(base_color: Vec3, roughness: f32) -> Self {
        SceneMaterial {
            base_color,
            metallic: 0.0,
            roughness,
            ..Self::default()
        }
    }

    /// A material with no specular lobe at all (`specular_factor = 0`): pure Lambertian diffuse
    /// of albedo `base_color`.
    pub fn lambertian(base_color: Vec3) -> Self {
        SceneMaterial {
            specular_factor: 0.0,
            ..Self::dielectric(base_color, 1.0)
        }
    }

    /// The linear base colour at texture coordinates `uv`: `base_color` times the texture
    /// sample. A texture id out of range of `textures` counts as no texture.
    pub fn base_color_at(&self, uv: Vec2, textures: &[Texture]) -> Vec3 {
        match self
            .base_color_texture
            .and_then(|id| textures.get(id.0 as usize))
        {
            Some(texture) => self.base_color * texture.sample(uv),
            None => self.base_color,
        }
    }
}

/// A texture of linear RGB texels, row-major with row 0 at the top (`v = 0`).
#[derive(Clone, Debug, PartialEq)]
pub struct Texture {
    width: u32,
    height: u32,
    texels: Vec<Vec3>,
}

impl Texture {
    /// A texture from linear RGB texels, row-major, rows top to bottom; `None` when a dimension
    /// is zero or `texels.len() != width · height`.
    pub fn new(width: u32, height: u32, texels: Vec<Vec3>) -> Option<Self> {
        (width > 0 && height > 0 && texels.len() == width as usize * height as usize).then_some(
            Texture {
                width,
                height,
                texels,
            },
        )
    }

    /// A texture from sRGB-encoded values in [0, 1] (three per texel), decoded to linear with
    /// the sRGB transfer function `c ≤ 0.04045 ? c / 12.92 : ((c + 0.055) / 1.055)^2.4`.
    pub fn from_srgb(width: u32, height: u32, srgb: &[f32]) -> Option<Self> {
        if srgb.len() != 3 * width as usize * height as usize {
            return None;
        }
        let texels = srgb.chunks_exact(3).map(|c| {
            Vec3::new(
                srgb_to_linear(c[0]),
                srgb_to_linear(c[1]),
                srgb_to_linear(c[2]),
            )
        });
        Self::new(width, height, texels.collect())
    }

    /// Width in texels.
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in texels.
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The texels, row-major, rows top to bottom.
    pub fn texels(&self) -> &[Vec3] {
        &self.texels
    }

    /// The texel at column `x`, row `y`, wrapped into range (repeat).
    #[inline]
    pub fn texel(&self, x: i64, y: i64) -> Vec3 {
        let x = x.rem_euclid(i64::from(self.width)) as usize;
        let y = y.rem_euclid(i64::from(self.height)) as usize;
        self.texels[y * self.width as usize + x]
    }

    /// Bilinear interpolation at `uv` with repeat wrapping. Texel `(i, j)` has its centre at
    /// `uv = ((i + ½) / W, (j + ½) / H)`; non-finite coordinates sample texel (0, 0).
    pub fn sample(&self, uv: Vec2) -> Vec3 {
        let uv = if uv.is_finite() { uv } else { Vec2::ZERO };
        // Texel-space position relative to the centre of texel (0, 0); wrap first so large
        // coordinates keep their precision.
        let x = uv.x.rem_euclid(1.0) * self.width as f32 - 0.5;
        let y = uv.y.rem_euclid(1.0) * self.height as f32 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        let (i, j) = (x0 as i64, y0 as i64);
        let top = self.texel(i, j).lerp(self.texel(i + 1, j), fx);
        let bottom = self.texel(i, j + 1).lerp(self.texel(i + 1, j + 1), fx);
        top.lerp(bottom, fy)
    }
}

/// The sRGB electro-optical transfer function: encoded value in [0, 1] to linear.
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_hits_texel_centres_and_wraps() {
        let texels = vec![
            Vec3::splat(0.0),
            Vec3::splat(1.0),
            Vec3::splat(2.0),
            Vec3::splat(3.0),
        ];
        let t = Texture::new(2, 2, texels).unwrap();
        assert_eq!(t.sample(Vec2::new(0.25, 0.25)), Vec3::splat(0.0));
        assert_eq!(t.sample(Vec2::new(0.75, 0.75)), Vec3::splat(3.0));
        assert_eq!(t.sample(Vec2::new(1.25, -0.75)), Vec3::splat(0.0));
        // Half-way between the four centres: the mean.
        assert!(
            (t.sample(Vec2::new(0.5, 0.5)) - Vec3::splat(1.5))
                .abs()
                .max_element()
                < 1e-6
        );
        // At u = 0 the left and right columns blend through the wrap.
        assert!(
            (t.sample(Vec2::new(0.0, 0.25)) - Vec3::splat(0.5))
                .abs()
                .max_element()
                < 1e-6
        );
        assert!(Texture::new(2, 2, vec![Vec3::ZERO; 3]).is_none());
    }

    #[test]
    fn srgb_decoding_matches_the_standard() {
        assert_eq!(srgb_to_linear(0.0), 0.0);
        assert!((srgb_to_linear(1.0) - 1.0).abs() < 1e-6);
        // 50 % sRGB grey is about 21.4 % linear; both branches meet continuously at 0.04045.
        assert!((srgb_to_linear(0.5) - 0.214_041).abs() < 1e-5);
        assert!((srgb_to_linear(0.04045) - srgb_to_linear(0.040_450_01)).abs() < 1e-6);
    }
}
