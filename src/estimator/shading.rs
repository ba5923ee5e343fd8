//! Shading points: the fixed surface points whose direct lighting the estimators compute.
//!
//! Each pixel holds `S` shading points at fixed sub-pixel positions
//! ([`crate::scene::camera::pixel_offsets`]); the pixel's value is their mean. Primary rays are
//! traced once, when the points are built: while the camera and scene are static the points do
//! not move between frames, which is what lets the particle filter keep particles per point.

use crate::brdf::{Material, ShadingBasis};
use crate::scene::bvh::offset_ray_origin;
use crate::scene::camera::pixel_offsets;
use crate::scene::{Hit, Scene};
use crate::tile::Region;
use glam::Vec3;
use rayon::prelude::*;

/// A visible surface point, ready to shade.
#[derive(Clone, Copy, Debug)]
pub struct SurfacePoint {
    /// The origin of shadow rays: the hit point, offset off the surface on the viewer's side.
    pub origin: Vec3,
    /// The geometric normal, facing the viewer. Directions below its horizon are blocked by the
    /// surface itself.
    pub geometric_normal: Vec3,
    /// The shading frame (normal = +Z in local coordinates).
    pub basis: ShadingBasis,
    /// Direction towards the viewer in the local shading frame.
    pub wo: Vec3,
    /// The BRDF at this point (textures already applied).
    pub material: Material,
}

impl SurfacePoint {
    /// A point at `position` with unit geometric and shading normal `normal`, seen from world
    /// direction `wo_world` (towards the viewer), shadow rays offset off the surface: how tests
    /// and tools place a shading point without a camera.
    pub fn new(position: Vec3, normal: Vec3, wo_world: Vec3, material: Material) -> Self {
        let normal = normal.normalize();
        let basis = ShadingBasis::new(normal);
        SurfacePoint {
            origin: offset_ray_origin(position, normal),
            geometric_normal: normal,
            basis,
            wo: basis.to_local(wo_world.normalize()),
            material,
        }
    }
}

/// What a primary ray found.
#[derive(Clone, Copy, Debug)]
pub enum ShadingPoint {
    /// A surface to light.
    Surface(SurfacePoint),
    /// The ray escaped: the pixel shows the environment in direction `.0`.
    Background(Vec3),
}

/// The shading points of an image, or of a [`Region`] of it: `per_pixel` consecutive ones per
/// pixel, pixels row-major within the region.
///
/// Each point has a *key*, its index among the whole image's points (pixel `(x, y)` of a
/// `W`-wide image, sub-pixel position `k`: `(y · W + x) · per_pixel + k`). The estimators key
/// their random numbers by it, so that a region renders its pixels exactly as the whole image
/// does; for the whole image a point's key is its index in [`Self::points`].
#[derive(Clone, Debug)]
pub struct ShadingPoints {
    width: u32,
    height: u32,
    per_pixel: u32,
    points: Vec<ShadingPoint>,
    image: (u32, u32),
    region: Region,
}

impl ShadingPoints {
    /// Traces the primary rays of `scene`'s camera, `per_pixel` fixed rays per pixel (at least 1).
    pub fn build(scene: &Scene, per_pixel: u32) -> Self {
        let camera = scene.camera();
        let region = Region::full(camera.width(), camera.height());
        Self::trace(scene, per_pixel, region)
    }

    /// The points of `region` of `scene`'s camera image: the same rays, and so the same points
    /// bit for bit, as [`Self::build`] traces for those pixels.
    ///
    /// # Errors
    /// [`crate::Error::Config`] naming `--region` when the region is empty or reaches outside
    /// the image.
    pub fn build_region(scene: &Scene, per_pixel: u32, region: Region) -> crate::Result<Self> {
        let camera = scene.camera();
        region.check_inside(camera.width(), camera.height(), "--region")?;
        Ok(Self::trace(scene, per_pixel, region))
    }

    fn trace(scene: &Scene, per_pixel: u32, region: Region) -> Self {
        let camera = scene.camera();
        let (width, height) = (region.width(), region.height());
        let per_pixel = per_pixel.max(1);
        let offsets = pixel_offsets(per_pixel);
        let points: Vec<ShadingPoint> = (0..width * height)
            .into_par_iter()
            .flat_map_iter(|p| {
                let (x, y) = (region.x0 + p % width, region.y0 + p / width);
                offsets.iter().map(move |&sub| {
                    let (origin, dir) = camera.ray(x, y, sub);
                    shade_primary(scene, origin, dir)
                })
            })
            .collect();
        ShadingPoints {
            width,
            height,
            per_pixel,
            points,
            image: (camera.width(), camera.height()),
            region,
        }
    }

    /// Width in pixels of what is rendered (the region's).
    pub fn width(&self) -> u32 {
        self.width
    }

    /// Height in pixels of what is rendered (the region's).
    pub fn height(&self) -> u32 {
        self.height
    }

    /// The size of the whole image the region belongs to.
    pub fn image_size(&self) -> (u32, u32) {
        self.image
    }

    /// The rectangle of the whole image these points cover.
    pub fn region(&self) -> Region {
        self.region
    }

    /// The key (index among the whole image's points) of the point at `index` in
    /// [`Self::points`].
    #[inline]
    pub fn key(&self, index: usize) -> u32 {
        let s = self.per_pixel as usize;
        let (pixel, k) = (index / s, index % s);
        let (x, y) = (pixel % self.width as usize, pixel / self.width as usize);
        self.pixel_key(x, y, k)
    }

    /// The key of sub-pixel point `k` of the region's pixel `(x, y)` (counted from the
    /// region's top-left corner).
    #[inline]
    pub fn pixel_key(&self, x: usize, y: usize, k: usize) -> u32 {
        let global_x = self.region.x0 as usize + x;
        let global_y = self.region.y0 as usize + y;
        ((global_y * self.image.0 as usize + global_x) * self.per_pixel as usize + k) as u32
    }

    /// The index in [`Self::points`] of the point with key `key`, if it is in the region.
    #[inline]
    pub fn index_of_key(&self, key: u32) -> Option<usize> {
        let s = self.per_pixel as usize;
        let (pixel, k) = (key as usize / s, key as usize % s);
        let (x, y) = (pixel % self.image.0 as usize, pixel / self.image.0 as usize);
        let r = self.region;
        let inside = (r.x0 as usize..r.x1 as usize).contains(&x)
            && (r.y0 as usize..r.y1 as usize).contains(&y);
        inside.then(|| {
            let (lx, ly) = (x - r.x0 as usize, y - r.y0 as usize);
            (ly * self.width as usize + lx) * s + k
        })
    }

    /// Shading points per pixel.
    pub fn per_pixel(&self) -> u32 {
        self.per_pixel
    }

    /// All points: pixel `p`'s are `points()[p * per_pixel .. (p + 1) * per_pixel]`.
    pub fn points(&self) -> &[ShadingPoint] {
        &self.points
    }

    /// How many points are surfaces (the ones that cost shadow rays).
    pub fn surface_count(&self) -> usize {
        self.points
            .iter()
            .filter(|p| matches!(p, ShadingPoint::Surface(_)))
            .count()
    }
}

fn shade_primary(scene: &Scene, origin: Vec3, dir: Vec3) -> ShadingPoint {
    let Some(hit) = scene.bvh().closest_hit(origin, dir, f32::INFINITY) else {
        return ShadingPoint::Background(dir);
    };
    let wo_world = -dir;
    // An interpolated normal may face away from the viewer near silhouettes; shade with the
    // geometric normal there rather than produce a black fringe.
    let n = if hit.shading_normal.dot(wo_world) > 0.0 {
        hit.shading_normal
    } else {
        hit.geometric_normal
    };
    let basis = ShadingBasis::new(n);
    ShadingPoint::Surface(SurfacePoint {
        origin: offset_ray_origin(hit.position, hit.geometric_normal),
        geometric_normal: hit.geometric_normal,
        basis,
        wo: basis.to_local(wo_world),
        material: material_at(scene, &hit),
    })
}

/// The BRDF of the glTF metallic-roughness material at a hit, its base-colour texture applied.
pub fn material_at(scene: &Scene, hit: &Hit) -> Material {
    let m = &scene.materials()[hit.material as usize];
    Material {
        base_color: m.base_color_at(hit.uv, scene.textures()),
        metallic: m.metallic,
        roughness: m.roughness,
        specular_factor: m.specular_factor,
        specular_color: m.specular_color,
    }
}
