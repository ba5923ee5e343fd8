//! The built-in scenes, named `builtin:<name>` on the command line: analytic test scenes that
//! need no files. Each comes with its materials and a camera framing it.
//!
//! * `sphere-plane`: a unit sphere (9 024 triangles, smooth normals) of glossy red-orange
//!   dielectric (base colour (0.8, 0.3, 0.2), roughness 0.3) resting at the origin on a grey
//!   Lambertian (0.5) ground square of half-size 20 at y = 0; square image.
//! * `furnace-sphere`: a lone unit sphere at the origin, white Lambertian (albedo 1, no
//!   specular lobe), for furnace tests: under a constant environment of radiance L every pixel
//!   on the sphere must converge to L; square image.
//! * `roughness-row`: five metallic gold spheres of radius 0.45 with roughness 0.05, 0.25,
//!   0.5, 0.75 and 1 from left to right on the grey ground; 2:1 image.

use glam::Vec3;

use super::camera::Camera;
use super::material::SceneMaterial;
use super::mesh::TriangleMesh;

/// The names the built-in scenes answer to (without the `builtin:` prefix).
pub const BUILTIN_SCENES: &[&str] = &["sphere-plane", "furnace-sphere", "roughness-row"];

/// Latitude bands and longitude slices of the built-in spheres.
const SPHERE_RINGS: u32 = 48;
const SPHERE_SEGMENTS: u32 = 96;
/// Half the side of the ground square.
const GROUND_HALF_SIZE: f32 = 20.0;

/// A built-in scene's geometry, materials and camera (256 pixels wide at its aspect ratio).
#[derive(Clone, Debug)]
pub struct BuiltinScene {
    /// World-space triangles.
    pub mesh: TriangleMesh,
    /// The materials the mesh's material ids index.
    pub materials: Vec<SceneMaterial>,
    /// A camera framing the scene.
    pub camera: Camera,
}

/// The built-in scene `name` (one of [`BUILTIN_SCENES`]), or `None` for an unknown name.
pub fn builtin(name: &str) -> Option<BuiltinScene> {
    let yfov = 40f32.to_radians();
    let look = |eye: Vec3, target: Vec3, width: u32, height: u32| {
        // The poses below are fixed and valid, so this cannot fail.
        Camera::look_at(eye, target, Vec3::Y, yfov, width, height).ok()
    };
    match name {
        "sphere-plane" => {
            let mut mesh = TriangleMesh::new();
            mesh.add_uv_sphere(
                Vec3::new(0.0, 1.0, 0.0),
                1.0,
                SPHERE_RINGS,
                SPHERE_SEGMENTS,
                0,
            );
            add_ground(&mut mesh, 1);
            let materials = vec![
                SceneMaterial::dielectric(Vec3::new(0.8, 0.3, 0.2), 0.3),
                SceneMaterial::lambertian(Vec3::splat(0.5)),
            ];
            let camera = look(Vec3::new(0.0, 2.2, 5.5), Vec3::new(0.0, 0.8, 0.0), 256, 256)?;
            Some(BuiltinScene {
                mesh,
                materials,
                camera,
            })
        }
        "furnace-sphere" => {
            let mut mesh = TriangleMesh::new();
            mesh.add_uv_sphere(Vec3::ZERO, 1.0, SPHERE_RINGS, SPHERE_SEGMENTS, 0);
            let materials = vec![SceneMaterial::lambertian(Vec3::ONE)];
            let camera = look(Vec3::new(0.0, 0.0, 4.0), Vec3::ZERO, 256, 256)?;
            Some(BuiltinScene {
                mesh,
                materials,
                camera,
            })
        }
        "roughness-row" => {
            let mut mesh = TriangleMesh::new();
            let mut materials = Vec::new();
            let radius = 0.45;
            for (k, roughness) in [0.05f32, 0.25, 0.5, 0.75, 1.0].into_iter().enumerate() {
                let centre = Vec3::new(k as f32 - 2.0, radius, 0.0);
                mesh.add_uv_sphere(centre, radius, SPHERE_RINGS, SPHERE_SEGMENTS, k as u32);
                materials.push(SceneMaterial {
                    base_color: Vec3::new(1.0, 0.78, 0.34),
                    metallic: 1.0,
                    roughness,
                    ..SceneMaterial::default()
                });
            }
            add_ground(&mut mesh, materials.len() as u32);
            materials.push(SceneMaterial::lambertian(Vec3::splat(0.5)));
            let camera = look(Vec3::new(0.0, 1.2, 4.0), Vec3::new(0.0, 0.4, 0.0), 256, 128)?;
            Some(BuiltinScene {
                mesh,
                materials,
                camera,
            })
        }
        _ => None,
    }
}

/// The ground square at y = 0, facing +Y.
fn add_ground(mesh: &mut TriangleMesh, material: u32) {
    let h = GROUND_HALF_SIZE;
    let corners = [
        Vec3::new(-h, 0.0, h),
        Vec3::new(h, 0.0, h),
        Vec3::new(h, 0.0, -h),
        Vec3::new(-h, 0.0, -h),
    ];
    mesh.add_quad(corners, 1.0, material);
}
