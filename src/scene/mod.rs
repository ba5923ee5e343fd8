//! Scenes: the world-space triangles to shade, their materials and textures, the camera, and
//! the BVH that answers visibility queries.
//!
//! * [`mesh`]: [`TriangleMesh`], the triangle soup with shading normals, uvs and material ids.
//! * [`camera`]: the pinhole [`Camera`] and the fixed sub-pixel positions [`pixel_offsets`].
//! * [`material`]: the glTF metallic-roughness [`SceneMaterial`] (with
//!   `KHR_materials_specular`) and linear RGB [`Texture`]s.
//! * [`bvh`]: the obvhs CWBVH with closest-hit and any-hit queries, and
//!   [`offset_ray_origin`] for self-intersection-free secondary rays.
//! * [`builtin`]: the analytic scenes `builtin:sphere-plane`, `builtin:furnace-sphere` and
//!   `builtin:roughness-row`.
//!
//! glTF files (`.gltf`, `.glb`) are imported by a private module; see [`Scene::load`].
//!
//! ## Example
//! ```
//! use dynibl::scene::{LoadOptions, Scene, offset_ray_origin};
//! use glam::{Vec2, Vec3};
//!
//! let scene = Scene::load("builtin:sphere-plane", &LoadOptions::default()).unwrap();
//! let cam = scene.camera();
//! let (origin, dir) = cam.ray(cam.width() / 2, cam.height() / 2, Vec2::splat(0.5));
//! let hit = scene.closest_hit(origin, dir, f32::INFINITY).expect("the sphere is in view");
//! assert!(hit.front_face && hit.geometric_normal.dot(dir) < 0.0);
//! // A shadow ray towards the zenith from the top of the sphere sees the sky.
//! let p = offset_ray_origin(hit.position, hit.geometric_normal);
//! assert!(!scene.occluded(p, Vec3::Y, f32::INFINITY));
//! ```

pub mod builtin;
pub mod bvh;
pub mod camera;
mod gltf_import;
pub mod material;
pub mod mesh;
mod wide;

use std::path::Path;

use glam::{Vec2, Vec3};

pub use bvh::{Bvh, Hit, ShadowRay, offset_ray_origin};
pub use camera::{Camera, pixel_offsets};
pub use material::{SceneMaterial, Texture, TextureId};
pub use mesh::TriangleMesh;

use crate::error::{Error, Result};

/// How [`Scene::load`] sizes the image.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LoadOptions {
    /// The image size `(width, height)`, overriding the scene's (`--size`).
    pub size: Option<(u32, u32)>,
    /// Without `size`: the image width; the height follows the camera's aspect ratio
    /// (glTF `aspectRatio`, else square for glTF, the built-in scene's own otherwise).
    pub default_width: u32,
}

impl Default for LoadOptions {
    fn default() -> Self {
        LoadOptions {
            size: None,
            default_width: 256,
        }
    }
}

/// Everything the renderer needs of the world: triangles (inside the [`Bvh`]), materials,
/// textures and the camera.
#[derive(Clone, Debug)]
pub struct Scene {
    materials: Vec<SceneMaterial>,
    textures: Vec<Texture>,
    camera: Camera,
    bvh: Bvh,
}

impl Scene {
    /// Loads the scene named by `spec`: `builtin:<name>` (see [`builtin::BUILTIN_SCENES`]) or the
    /// path of a `.gltf` or `.glb` file.
    ///
    /// From glTF come all triangle primitives (lists, strips, fans) of the default scene (else
    /// the first scene, else every root node) in world space, with shading normals (flat when
    /// absent), the texture coordinates the base-colour texture uses, the metallic-roughness
    /// materials with `KHR_materials_specular` and their base-colour textures, and the first
    /// perspective camera met in depth-first node order. Without a camera the view frames the
    /// scene's bounding box ([`Camera::framing`]). URIs are resolved relative to the file's
    /// folder and may not leave it.
    ///
    /// # Errors
    /// [`Error::Config`] for an unknown built-in name or a zero size; [`Error::Io`] when the file
    /// cannot be read; [`Error::InvalidFile`] naming the file and the URI, buffer, accessor,
    /// image, camera or node at fault for malformed glTF (including truncated GLB, missing or
    /// short buffers and URIs that are absolute or escape the folder), or one with no triangles;
    /// [`Error::NotSupported`] for a GLB container version other than 2.
    pub fn load(spec: &str, opts: &LoadOptions) -> Result<Scene> {
        if opts.default_width == 0 {
            return Err(Error::config(
                "size",
                "the default width must be at least 1",
            ));
        }
        let size_for = |aspect: f32| {
            opts.size.unwrap_or((
                opts.default_width,
                ((opts.default_width as f32 / aspect).round() as u32).max(1),
            ))
        };
        if let Some(name) = spec.strip_prefix("builtin:") {
            let scene = builtin::builtin(name).ok_or_else(|| {
                let known: Vec<String> = builtin::BUILTIN_SCENES
                    .iter()
                    .map(|n| format!("builtin:{n}"))
                    .collect();
                Error::config(
                    "scene",
                    format!(
                        "unknown built-in scene `{spec}` (known: {})",
                        known.join(", ")
                    ),
                )
            })?;
            let (w, h) = size_for(scene.camera.aspect_ratio());
            let camera = scene.camera.with_size(w, h)?;
            return Scene::from_parts(scene.mesh, scene.materials, Vec::new(), camera);
        }
        let path = Path::new(spec);
        let imported = gltf_import::import(path)?;
        let camera = match imported.camera {
            Some((camera, aspect)) => {
                let (w, h) = size_for(aspect.unwrap_or(1.0));
                camera.with_size(w, h)?
            }
            None => {
                let (w, h) = size_for(1.0);
                let (lo, hi) = imported.mesh.bounds().unwrap_or((Vec3::ZERO, Vec3::ZERO));
                Camera::framing(lo, hi, w, h)
                    .map_err(|e| Error::invalid(path, format!("cannot frame the scene: {e}")))?
            }
        };
        Scene::from_parts(imported.mesh, imported.materials, imported.textures, camera)
    }

    /// A scene from its parts; builds the BVH.
    ///
    /// # Errors
    /// [`Error::Config`] when a triangle's material id or a material's texture id is out of range.
    pub fn from_parts(
        mesh: TriangleMesh,
        materials: Vec<SceneMaterial>,
        textures: Vec<Texture>,
        camera: Camera,
    ) -> Result<Scene> {
        if let Some(&id) = mesh
            .material_ids()
            .iter()
            .find(|&&id| id as usize >= materials.len())
        {
            return Err(Error::config(
                "scene",
                format!("material id {id} with only {} materials", materials.len()),
            ));
        }
        if let Some(TextureId(id)) = materials
            .iter()
            .filter_map(|m| m.base_color_texture)
            .find(|t| t.0 as usize >= textures.len())
        {
            return Err(Error::config(
                "scene",
                format!("texture id {id} with only {} textures", textures.len()),
            ));
        }
        Ok(Scene {
            materials,
            textures,
            camera,
            bvh: Bvh::new(mesh),
        })
    }

    /// The camera, with the image size.
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// Replaces the camera (e.g. to change the image size with [`Camera::with_size`]).
    pub fn set_camera(&mut self, camera: Camera) {
        self.camera = camera;
    }

    /// The materials, indexed by [`TriangleMesh::material_ids`] and [`Hit::material`].
    pub fn materials(&self) -> &[SceneMaterial] {
        &self.materials
    }

    /// The materials, for editing in place (a furnace test swapping in its own BRDF, say). A
    /// texture id set out of range of [`Self::textures`] reads as no texture.
    pub fn materials_mut(&mut self) -> &mut [SceneMaterial] {
        &mut self.materials
    }

    /// The textures, indexed by [`SceneMaterial::base_color_texture`].
    pub fn textures(&self) -> &[Texture] {
        &self.textures
    }

    /// The triangles.
    pub fn mesh(&self) -> &TriangleMesh {
        self.bvh.mesh()
    }

    /// The visibility structure.
    pub fn bvh(&self) -> &Bvh {
        &self.bvh
    }

    /// The axis-aligned bounding box `(min, max)` of the triangles.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        self.mesh().bounds().unwrap_or((Vec3::ZERO, Vec3::ZERO))
    }

    /// The nearest surface on the ray `origin + t · dir`, `0 < t < t_max` (see [`Bvh::closest_hit`]).
    #[inline]
    pub fn closest_hit(&self, origin: Vec3, dir: Vec3, t_max: f32) -> Option<Hit> {
        self.bvh.closest_hit(origin, dir, t_max)
    }

    /// Whether any surface lies on the ray `origin + t · dir`, `0 < t < t_max` (see
    /// [`Bvh::occluded`]). Offset `origin` off the surface with [`offset_ray_origin`] first.
    #[inline]
    pub fn occluded(&self, origin: Vec3, dir: Vec3, t_max: f32) -> bool {
        self.bvh.occluded(origin, dir, t_max)
    }

    /// The linear base colour of material `material` at texture coordinates `uv` (factor times
    /// texture); black for an unknown material.
    pub fn base_color(&self, material: u32, uv: Vec2) -> Vec3 {
        self.materials
            .get(material as usize)
            .map_or(Vec3::ZERO, |m| m.base_color_at(uv, &self.textures))
    }
}
