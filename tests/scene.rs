//! Scene tests: the BVH against brute force, self-intersection and light leaks of offset shadow
//! rays, the camera's geometry, the fixed sub-pixel positions, built-in scenes, and glTF import
//! of fixture files written here (good ones and malformed ones).

use std::f32::consts::PI;
use std::path::{Path, PathBuf};

use base64::Engine;
use dynibl::Error;
use dynibl::scene::{
    Camera, LoadOptions, Scene, SceneMaterial, ShadowRay, TriangleMesh, offset_ray_origin,
    pixel_offsets,
};
use glam::{Quat, Vec2, Vec3};

/// SplitMix64: a small deterministic generator for test inputs.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    fn range(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.f32()
    }
    fn unit_vector(&mut self) -> Vec3 {
        let z = 2.0 * self.f32() - 1.0;
        let phi = 2.0 * PI * self.f32();
        let r = (1.0 - z * z).max(0.0).sqrt();
        Vec3::new(r * phi.cos(), r * phi.sin(), z)
    }
    /// A direction in the hemisphere around `n` with cos θ = u³, so grazing directions (down to
    /// cos θ ≈ 1e-6) are common.
    fn hemisphere_grazing(&mut self, n: Vec3) -> Vec3 {
        let cos_theta = self.f32().powi(3).max(1e-6);
        let sin_theta = (1.0 - cos_theta * cos_theta).sqrt();
        let phi = 2.0 * PI * self.f32();
        let (t, b) = n.any_orthonormal_pair();
        (sin_theta * phi.cos() * t + sin_theta * phi.sin() * b + cos_theta * n).normalize()
    }
}

fn builtin(name: &str) -> Scene {
    Scene::load(&format!("builtin:{name}"), &LoadOptions::default()).unwrap()
}

/// Whether the ray `o + t d`, t > 0, passes within `radius` of `centre`.
fn ray_meets_sphere(o: Vec3, d: Vec3, centre: Vec3, radius: f32) -> bool {
    let oc = centre - o;
    let t = oc.dot(d);
    let closest = (oc - t.max(0.0) * d).length();
    closest <= radius
}

// ---------------------------------------------------------------------------------------------
// BVH
// ---------------------------------------------------------------------------------------------

#[test]
fn bvh_agrees_with_brute_force() {
    let mut rng = Rng(1);
    let mut mesh = TriangleMesh::new();
    mesh.add_uv_sphere(Vec3::new(0.0, 1.0, 0.0), 1.0, 24, 48, 0);
    for _ in 0..4000 {
        // Small random triangles in a box, overlapping and intersecting one another.
        let c = Vec3::new(
            rng.range(-4.0, 4.0),
            rng.range(0.0, 4.0),
            rng.range(-4.0, 4.0),
        );
        let tri = [
            c + 0.3 * rng.unit_vector(),
            c + 0.3 * rng.unit_vector(),
            c + 0.3 * rng.unit_vector(),
        ];
        mesh.push(tri, None, [Vec2::ZERO; 3], 1);
    }
    let camera =
        Camera::look_at(Vec3::new(0.0, 2.0, 8.0), Vec3::ZERO, Vec3::Y, 0.8, 16, 16).unwrap();
    let materials = vec![SceneMaterial::default(); 2];
    let scene = Scene::from_parts(mesh, materials, Vec::new(), camera).unwrap();
    let bvh = scene.bvh();
    let n_tris = scene.mesh().len();
    assert!(n_tris > 6000);

    let (mut hits, mut occluded, mut shadow_rays) = (0, 0, Vec::new());
    for k in 0..4000 {
        let origin = Vec3::new(
            rng.range(-6.0, 6.0),
            rng.range(-1.0, 5.0),
            rng.range(-6.0, 6.0),
        );
        // Half the rays aim at a random triangle's interior so that most of them hit something.
        let dir = if k % 2 == 0 {
            let [p0, p1, p2] = scene.mesh().positions()[(rng.next_u64() % n_tris as u64) as usize];
            let (a, b) = (rng.f32(), rng.f32());
            let (a, b) = if a + b > 1.0 {
                (1.0 - a, 1.0 - b)
            } else {
                (a, b)
            };
            (p0 + a * (p1 - p0) + b * (p2 - p0) - origin).normalize()
        } else {
            rng.unit_vector()
        };
        let t_max = if k % 3 == 0 {
            rng.range(0.5, 6.0)
        } else {
            f32::INFINITY
        };
        let fast = bvh.closest_hit(origin, dir, t_max);
        let slow = bvh.closest_hit_reference(origin, dir, t_max);
        match (fast, slow) {
            (None, None) => {}
            (Some(f), Some(s)) => {
                hits += 1;
                assert!(
                    (f.t - s.t).abs() <= 1e-6 * s.t.max(1.0),
                    "ray {k}: t {} vs {}",
                    f.t,
                    s.t
                );
                // Different triangles only for a tie at the same distance.
                if f.triangle != s.triangle {
                    assert_eq!(f.t, s.t, "ray {k}");
                } else {
                    assert_eq!(f, s, "ray {k}");
                }
                assert!(f.t < t_max);
            }
            _ => panic!("ray {k} from {origin} along {dir}: bvh {fast:?} vs brute force {slow:?}"),
        }
        let any = bvh.occluded(origin, dir, t_max);
        assert_eq!(any, bvh.occluded_reference(origin, dir, t_max), "ray {k}");
        assert_eq!(
            any,
            fast.is_some(),
            "ray {k}: any-hit and closest-hit disagree"
        );
        occluded += usize::from(any);
        shadow_rays.push(ShadowRay { origin, dir, t_max });
    }
    // Both outcomes are well represented, so agreement means something.
    assert!(hits > 2000 && hits < 3900, "{hits} hits of 4000");
    assert_eq!(bvh.occluded_batch(&shadow_rays), occluded);
    // Traced several at a time (batches of every length, and a slice not a multiple of the
    // batch), each ray gets its own answer.
    for len in [1, 3, 8, 13, shadow_rays.len()] {
        for chunk in shadow_rays.chunks(len) {
            let mut many = vec![false; chunk.len()];
            bvh.occluded_many(chunk, &mut many);
            for (r, &m) in chunk.iter().zip(&many) {
                assert_eq!(m, bvh.occluded_reference(r.origin, r.dir, r.t_max));
            }
        }
    }
}

#[test]
fn axis_aligned_rays_do_not_slip_through() {
    // A sphere at the origin seen by an axis-aligned camera: the centre row and column rays have
    // exactly zero direction components and run along the sphere's meridian and equator edges.
    let scene = builtin("furnace-sphere");
    let cam = scene.camera();
    let (w, h) = (cam.width(), cam.height());
    let mut rays = Vec::new();
    for x in 0..w {
        rays.push(cam.ray(x, h / 2, Vec2::ZERO));
    }
    for y in 0..h {
        rays.push(cam.ray(w / 2, y, Vec2::ZERO));
    }
    for axis in [
        Vec3::X,
        Vec3::Y,
        Vec3::Z,
        Vec3::NEG_X,
        Vec3::NEG_Y,
        Vec3::NEG_Z,
    ] {
        for k in 0..50 {
            // Along each axis, from points on the other axes and in their planes.
            let (a, b) = axis.any_orthonormal_pair();
            let s = k as f32 / 50.0 - 0.5;
            rays.push((-3.0 * axis + s * a, axis));
            rays.push((-3.0 * axis + s * a + s * b, axis));
        }
    }
    let mut hits = 0;
    for (o, d) in rays {
        let fast = scene.closest_hit(o, d, f32::INFINITY);
        let slow = scene.bvh().closest_hit_reference(o, d, f32::INFINITY);
        assert_eq!(fast.map(|h| h.t), slow.map(|h| h.t), "{o} along {d}");
        // Rays passing well inside the sphere hit its near side.
        if ray_meets_sphere(o, d, Vec3::ZERO, 0.99) {
            let hit = fast.unwrap_or_else(|| panic!("{o} along {d} slipped through"));
            assert!(hit.front_face && (hit.position.length() - 1.0).abs() < 2e-3);
            hits += 1;
        }
    }
    assert!(hits > 400, "{hits}");
}

#[test]
fn hit_records_describe_the_surface() {
    let scene = builtin("furnace-sphere");
    let mut rng = Rng(2);
    for _ in 0..1000 {
        // From outside: the front face, normals pointing outwards, towards the origin of the ray.
        let origin = 3.0 * rng.unit_vector();
        let target = 0.5 * rng.unit_vector();
        let dir = (target - origin).normalize();
        let hit = scene
            .closest_hit(origin, dir, f32::INFINITY)
            .expect("aimed inside the sphere");
        assert!(hit.front_face);
        assert!((hit.position - (origin + hit.t * dir)).length() < 1e-5);
        assert!(
            (hit.position.length() - 1.0).abs() < 2e-3,
            "{}",
            hit.position.length()
        );
        assert!((hit.geometric_normal.length() - 1.0).abs() < 1e-5);
        assert!(hit.geometric_normal.dot(dir) < 0.0);
        assert!((hit.shading_normal - hit.position.normalize()).length() < 5e-3);
        assert!((hit.geometric_normal - hit.position.normalize()).length() < 0.1);
        let [p0, p1, p2] = scene.mesh().positions()[hit.triangle as usize];
        let b = hit.barycentrics;
        assert!(b.x >= 0.0 && b.y >= 0.0 && b.x + b.y <= 1.0);
        assert!((p0 + b.x * (p1 - p0) + b.y * (p2 - p0) - hit.position).length() < 1e-6);
        let [u0, u1, u2] = scene.mesh().uvs()[hit.triangle as usize];
        assert!((u0 + b.x * (u1 - u0) + b.y * (u2 - u0) - hit.uv).length() < 1e-5);
        assert_eq!(hit.material, 0);
        // From inside: the back face, both normals flipped to face the ray's origin.
        let inner = scene.closest_hit(Vec3::ZERO, dir, f32::INFINITY).unwrap();
        assert!(!inner.front_face);
        assert!(inner.geometric_normal.dot(dir) < 0.0 && inner.shading_normal.dot(dir) < 0.0);
        assert!((inner.t - 1.0).abs() < 2e-3);
        // t_max is exclusive and shortens the ray.
        assert!(scene.closest_hit(origin, dir, hit.t * 0.999).is_none());
        assert!(!scene.occluded(origin, dir, hit.t * 0.999));
        assert!(scene.occluded(origin, dir, hit.t * 1.001));
    }
}

#[test]
fn empty_scene_misses_everything() {
    let camera = Camera::look_at(Vec3::Z, Vec3::ZERO, Vec3::Y, 0.8, 4, 4).unwrap();
    let scene = Scene::from_parts(TriangleMesh::new(), Vec::new(), Vec::new(), camera).unwrap();
    assert!(
        scene
            .closest_hit(Vec3::ZERO, Vec3::X, f32::INFINITY)
            .is_none()
    );
    assert!(!scene.occluded(Vec3::ZERO, Vec3::X, f32::INFINITY));
    let mut one = TriangleMesh::new();
    one.push([Vec3::ZERO, Vec3::X, Vec3::Y], None, [Vec2::ZERO; 3], 3);
    assert!(Scene::from_parts(one, vec![SceneMaterial::default(); 3], Vec::new(), camera).is_err());
}

// ---------------------------------------------------------------------------------------------
// Self-intersection and leaks
// ---------------------------------------------------------------------------------------------

#[test]
fn no_shadow_acne_on_the_ground() {
    let scene = builtin("sphere-plane");
    let mut rng = Rng(3);
    let (mut tested, mut grazing) = (0, 0);
    for _ in 0..3000 {
        // A ground point found the way the renderer finds it: a primary ray from above.
        let target = Vec3::new(rng.range(-15.0, 15.0), 0.0, rng.range(-15.0, 15.0));
        let origin = target + 10.0 * Vec3::new(rng.range(-0.5, 0.5), 1.0, rng.range(-0.5, 0.5));
        let dir = (target - origin).normalize();
        let Some(hit) = scene.closest_hit(origin, dir, f32::INFINITY) else {
            panic!("missed the ground")
        };
        if hit.material != 1 {
            continue; // the sphere was in the way
        }
        assert_eq!(hit.geometric_normal, Vec3::Y);
        let p = offset_ray_origin(hit.position, hit.geometric_normal);
        for _ in 0..4 {
            let wi = rng.hemisphere_grazing(Vec3::Y);
            // Directions that miss the (circumscribed) true sphere see the sky.
            if ray_meets_sphere(p, wi, Vec3::Y, 1.0 + 1e-4) {
                continue;
            }
            assert!(
                !scene.occluded(p, wi, f32::INFINITY),
                "acne at {} towards {wi}",
                hit.position
            );
            tested += 1;
            grazing += usize::from(wi.y < 1e-3);
        }
    }
    assert!(
        tested > 9000 && grazing > 100,
        "{tested} rays, {grazing} grazing"
    );
}

/// Shadow rays leaving sphere points into their upper hemisphere, away from the ground, are
/// never occluded: a tessellated sphere is convex, so only self-intersection could block them.
fn assert_no_acne_on_sphere(scene: &Scene, centre: Vec3, seed: u64) -> usize {
    let mut rng = Rng(seed);
    let mut tested = 0;
    for _ in 0..3000 {
        let origin = centre + 3.0 * rng.unit_vector();
        let target = centre + 0.9 * rng.unit_vector();
        let dir = (target - origin).normalize();
        let Some(hit) = scene.closest_hit(origin, dir, f32::INFINITY) else {
            panic!("missed the sphere")
        };
        if hit.material != 0 {
            continue; // an origin below the ground saw the ground first
        }
        assert!(hit.front_face);
        let p = offset_ray_origin(hit.position, hit.geometric_normal);
        for _ in 0..4 {
            let wi = rng.hemisphere_grazing(hit.geometric_normal);
            if wi.y <= 0.0 {
                continue; // could reach the ground
            }
            assert!(
                !scene.occluded(p, wi, f32::INFINITY),
                "acne at {} (n = {}) towards {wi} (cos = {})",
                hit.position,
                hit.geometric_normal,
                wi.dot(hit.geometric_normal)
            );
            tested += 1;
        }
    }
    tested
}

#[test]
fn no_shadow_acne_on_the_sphere() {
    let scene = builtin("sphere-plane");
    assert!(assert_no_acne_on_sphere(&scene, Vec3::Y, 4) > 4000);
    // Far from the world origin the offset grows with the coordinates' magnitude.
    let centre = Vec3::new(1000.0, 500.0, -2000.0);
    let mut mesh = TriangleMesh::new();
    mesh.add_uv_sphere(centre, 1.0, 48, 96, 0);
    let camera = Camera::look_at(centre + Vec3::Z * 4.0, centre, Vec3::Y, 0.8, 8, 8).unwrap();
    let far = Scene::from_parts(mesh, vec![SceneMaterial::default()], Vec::new(), camera).unwrap();
    assert!(assert_no_acne_on_sphere(&far, centre, 5) > 4000);
}

#[test]
fn no_light_leaks_under_the_sphere() {
    let scene = builtin("sphere-plane");
    let mut rng = Rng(6);
    for _ in 0..3000 {
        // A ground point under the sphere, as close as 0.005 to the contact point.
        let r = rng.range(0.005, 0.95);
        let phi = rng.range(0.0, 2.0 * PI);
        let ground = Vec3::new(r * phi.cos(), 0.0, r * phi.sin());
        let p = offset_ray_origin(ground, Vec3::Y);
        // Straight up: blocked, by the sphere's underside (not its top seen from inside).
        assert!(
            scene.occluded(p, Vec3::Y, f32::INFINITY),
            "leak at {ground}"
        );
        let hit = scene.closest_hit(p, Vec3::Y, f32::INFINITY).unwrap();
        let underside = 1.0 - (1.0 - r * r).sqrt();
        assert!(hit.front_face && hit.material == 0, "{ground}: {hit:?}");
        assert!(
            (hit.t - underside).abs() < 0.01,
            "{ground}: t = {} vs {underside}",
            hit.t
        );
        // Any direction that passes well inside the sphere is blocked too.
        let wi = rng.hemisphere_grazing(Vec3::Y);
        let oc = Vec3::Y - p;
        let along = oc.dot(wi);
        if along > 0.0 && (oc - along * wi).length() < 0.99 {
            assert!(
                scene.occluded(p, wi, f32::INFINITY),
                "leak at {ground} towards {wi}"
            );
        }
    }
}

#[test]
fn offset_moves_off_the_surface_by_a_magnitude_scaled_amount() {
    // Near zero: a fixed offset along n.
    let q = offset_ray_origin(Vec3::ZERO, Vec3::Y);
    assert!(q.y > 0.0 && q.y < 1e-4 && q.x == 0.0 && q.z == 0.0);
    for &x in &[0.7f32, 3.0, -7.0, 1000.0, -1.0e5] {
        let n = Vec3::new(0.6, -0.8, 0.0);
        let p = Vec3::splat(x);
        let q = offset_ray_origin(p, n);
        let d = q - p;
        // Moves along the normal's signs, by ⌊256 |n_i|⌋ units in the last place of x
        // (153 and 204 here; none of these values is next to a power of two).
        assert!(d.x > 0.0 && d.y < 0.0 && d.z == 0.0, "{x}: {d}");
        let ulp = f32::from_bits(x.abs().to_bits() + 1) - x.abs();
        assert_eq!((d.x / ulp).round(), 153.0, "{x}");
        assert_eq!((d.y / ulp).round(), -204.0, "{x}");
    }
}

// ---------------------------------------------------------------------------------------------
// Camera and sub-pixel positions
// ---------------------------------------------------------------------------------------------

#[test]
fn camera_rays_match_the_pose_and_field_of_view() {
    let eye = Vec3::new(1.0, 2.0, 3.0);
    let target = Vec3::new(-1.0, 0.5, -2.0);
    for (w, h) in [(256, 256), (300, 100), (101, 203)] {
        let yfov = 0.7;
        let cam = Camera::look_at(eye, target, Vec3::Y, yfov, w, h).unwrap();
        let forward = (target - eye).normalize();
        assert!((cam.forward() - forward).length() < 1e-6);
        // The image centre, whatever the parity of the size.
        let centre = Vec2::new(w as f32 / 2.0, h as f32 / 2.0);
        let (o, d) = cam.ray(centre.x as u32, centre.y as u32, centre - centre.floor());
        assert_eq!(o, eye);
        assert!((d - forward).length() < 1e-5, "{w}x{h}: {d} vs {forward}");
        // Top and bottom edge rays of the centre column span yfov; left and right the
        // horizontal field of view, tan(hfov/2) = aspect · tan(yfov/2).
        let sub_x = centre.x - centre.x.floor();
        let (_, top) = cam.ray(centre.x as u32, 0, Vec2::new(sub_x, 0.0));
        let (_, bottom) = cam.ray(centre.x as u32, h - 1, Vec2::new(sub_x, 1.0));
        assert!((top.dot(bottom).acos() - yfov).abs() < 1e-4, "{w}x{h}");
        assert!(top.dot(cam.up()) > 0.0 && bottom.dot(cam.up()) < 0.0);
        let sub_y = centre.y - centre.y.floor();
        let (_, left) = cam.ray(0, centre.y as u32, Vec2::new(0.0, sub_y));
        let (_, right) = cam.ray(w - 1, centre.y as u32, Vec2::new(1.0, sub_y));
        let hfov = 2.0 * (w as f32 / h as f32 * (0.5 * yfov).tan()).atan();
        assert!((left.dot(right).acos() - hfov).abs() < 1e-4, "{w}x{h}");
        assert!(right.dot(cam.right()) > 0.0);
        // Pixel (0, 0) is the top-left corner.
        let (_, corner) = cam.ray(0, 0, Vec2::ZERO);
        assert!(corner.dot(cam.up()) > 0.0 && corner.dot(cam.right()) < 0.0);
    }
    assert!(Camera::look_at(eye, eye + Vec3::Y, Vec3::Y, 0.7, 8, 8).is_err());
    assert!(Camera::look_at(eye, target, Vec3::Y, 0.7, 0, 8).is_err());
    assert!(Camera::look_at(eye, target, Vec3::Y, PI, 8, 8).is_err());
}

#[test]
fn pixel_offsets_are_stratified_and_fixed() {
    assert_eq!(pixel_offsets(1), vec![Vec2::splat(0.5)]);
    assert!(pixel_offsets(0).is_empty());
    // A square count is the grid of cell centres, one per cell.
    let sixteen = pixel_offsets(16);
    for j in 0..4 {
        for i in 0..4 {
            let c = Vec2::new((i as f32 + 0.5) / 4.0, (j as f32 + 0.5) / 4.0);
            assert_eq!(
                sixteen.iter().filter(|p| (**p - c).length() < 1e-6).count(),
                1,
                "cell {i},{j}"
            );
        }
    }
    for s in 1..=64u32 {
        let pts = pixel_offsets(s);
        assert_eq!(
            pts,
            pixel_offsets(s),
            "s = {s} must not change between calls"
        );
        assert_eq!(pts.len(), s as usize);
        assert!(
            pts.iter()
                .all(|p| p.x > 0.0 && p.x < 1.0 && p.y > 0.0 && p.y < 1.0)
        );
        // Equal-area cells with points at their centres integrate linear functions exactly.
        let mean = pts.iter().copied().sum::<Vec2>() / s as f32;
        assert!(
            (mean - Vec2::splat(0.5)).length() < 1e-5,
            "s = {s}: mean {mean}"
        );
        // Stratification: every point of the pixel is within 1/√s of a sample (a random set
        // of s points leaves holes about twice as large).
        let mut covering = 0.0f32;
        for qy in 0..64 {
            for qx in 0..64 {
                let q = Vec2::new((qx as f32 + 0.5) / 64.0, (qy as f32 + 0.5) / 64.0);
                let nearest = pts
                    .iter()
                    .map(|p| (*p - q).length())
                    .fold(f32::INFINITY, f32::min);
                covering = covering.max(nearest);
            }
        }
        assert!(
            covering <= 1.0 / (s as f32).sqrt(),
            "s = {s}: covering radius {covering}"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// Built-in scenes
// ---------------------------------------------------------------------------------------------

#[test]
fn builtin_scenes_load_and_frame_their_content() {
    let scene = builtin("sphere-plane");
    assert!(scene.mesh().len() >= 2000);
    let (lo, hi) = scene.bounds();
    assert!(lo.y == 0.0 && (hi.y - 2.0).abs() < 1e-6 && hi.x >= 10.0);
    let sphere = scene.materials()[0];
    assert_eq!(
        (sphere.base_color, sphere.metallic, sphere.roughness),
        (Vec3::new(0.8, 0.3, 0.2), 0.0, 0.3)
    );
    assert_eq!(scene.materials()[1].base_color, Vec3::splat(0.5));
    let cam = scene.camera();
    assert_eq!((cam.width(), cam.height()), (256, 256));
    let (o, d) = cam.ray(128, 128, Vec2::ZERO);
    assert_eq!(scene.closest_hit(o, d, f32::INFINITY).unwrap().material, 0);
    let (o, d) = cam.ray(128, 255, Vec2::splat(0.5));
    assert_eq!(
        scene.closest_hit(o, d, f32::INFINITY).unwrap().material,
        1,
        "ground at the bottom"
    );
    let (o, d) = cam.ray(128, 0, Vec2::splat(0.5));
    assert!(
        scene.closest_hit(o, d, f32::INFINITY).is_none(),
        "sky at the top"
    );

    let furnace = builtin("furnace-sphere");
    assert_eq!(furnace.materials().len(), 1);
    assert_eq!(furnace.materials()[0].specular_factor, 0.0);
    let cam = furnace.camera();
    let (o, d) = cam.ray(128, 128, Vec2::ZERO);
    assert!((furnace.closest_hit(o, d, f32::INFINITY).unwrap().t - 3.0).abs() < 1e-3);

    let row = builtin("roughness-row");
    assert_eq!((row.camera().width(), row.camera().height()), (256, 128));
    let sized = Scene::load(
        "builtin:roughness-row",
        &LoadOptions {
            size: Some((64, 48)),
            default_width: 256,
        },
    )
    .unwrap();
    assert_eq!((sized.camera().width(), sized.camera().height()), (64, 48));
    let wide = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: None,
            default_width: 100,
        },
    )
    .unwrap();
    assert_eq!((wide.camera().width(), wide.camera().height()), (100, 100));

    assert!(matches!(
        Scene::load("builtin:nope", &LoadOptions::default()),
        Err(Error::Config { .. })
    ));
    assert!(
        Scene::load(
            "builtin:sphere-plane",
            &LoadOptions {
                size: Some((0, 4)),
                default_width: 256
            }
        )
        .is_err()
    );
}

// ---------------------------------------------------------------------------------------------
// glTF import
// ---------------------------------------------------------------------------------------------

/// The fixture quad's geometry: positions, normals, uvs (f32) and u16 indices, 140 bytes.
fn quad_bin() -> Vec<u8> {
    let mut b = Vec::new();
    let positions = [
        [0.0f32, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [1.0, 1.0, 0.0],
        [0.0, 1.0, 0.0],
    ];
    for p in positions.iter().flatten() {
        b.extend_from_slice(&p.to_le_bytes());
    }
    for _ in 0..4 {
        for c in [0.0f32, 0.0, 1.0] {
            b.extend_from_slice(&c.to_le_bytes());
        }
    }
    for uv in [[0.0f32, 1.0], [1.0, 1.0], [1.0, 0.0], [0.0, 0.0]]
        .iter()
        .flatten()
    {
        b.extend_from_slice(&uv.to_le_bytes());
    }
    for i in [0u16, 1, 2, 0, 2, 3] {
        b.extend_from_slice(&i.to_le_bytes());
    }
    assert_eq!(b.len(), 140);
    b
}

/// A 2×2 PNG: red, green / blue, sRGB mid-grey 128.
fn texture_png() -> Vec<u8> {
    let img = image::RgbImage::from_raw(2, 2, vec![255, 0, 0, 0, 255, 0, 0, 0, 255, 128, 128, 128])
        .unwrap();
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Png).unwrap();
    out.into_inner()
}

/// The fixture's glTF JSON. `buffer` is the buffer object, `image` the image object;
/// `extra_views` are appended to the buffer views (for a GLB-embedded image).
fn fixture_json(
    buffer: &str,
    image: &str,
    extra_views: &str,
    with_camera: bool,
    index_count: u32,
) -> String {
    let half = (15f32.to_radians()).sin();
    let w = (15f32.to_radians()).cos();
    let (camera_node, cameras) = if with_camera {
        (
            format!(r#",{{"camera":0,"translation":[1,2,10],"rotation":[0,{half},0,{w}]}}"#),
            r#""cameras":[{"type":"perspective","perspective":{"yfov":0.7,"aspectRatio":1.5,"znear":0.1}}],"#.to_string(),
        )
    } else {
        (String::new(), String::new())
    };
    let children = if with_camera { "[1,2]" } else { "[1]" };
    format!(
        r#"{{
  "asset": {{"version": "2.0"}},
  "extensionsUsed": ["KHR_materials_specular"],
  "scene": 0,
  "scenes": [{{"nodes": [0]}}],
  "nodes": [
    {{"translation": [0, 1, 0], "children": {children}}},
    {{"mesh": 0, "translation": [0, 0, -5], "scale": [2, 2, 2]}}{camera_node}
  ],
  {cameras}
  "meshes": [{{"primitives": [{{"attributes": {{"POSITION": 0, "NORMAL": 1, "TEXCOORD_0": 2}}, "indices": 3, "material": 0}}]}}],
  "materials": [{{
    "pbrMetallicRoughness": {{"baseColorFactor": [0.5, 0.6, 0.7, 1.0], "metallicFactor": 0.25, "roughnessFactor": 0.4,
                              "baseColorTexture": {{"index": 0}}}},
    "extensions": {{"KHR_materials_specular": {{"specularFactor": 0.3, "specularColorFactor": [0.9, 0.8, 0.7]}}}}
  }}],
  "textures": [{{"source": 0}}],
  "images": [{image}],
  "accessors": [
    {{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]}},
    {{"bufferView": 1, "componentType": 5126, "count": 4, "type": "VEC3"}},
    {{"bufferView": 2, "componentType": 5126, "count": 4, "type": "VEC2"}},
    {{"bufferView": 3, "componentType": 5123, "count": {index_count}, "type": "SCALAR"}}
  ],
  "bufferViews": [
    {{"buffer": 0, "byteOffset": 0, "byteLength": 48}},
    {{"buffer": 0, "byteOffset": 48, "byteLength": 48}},
    {{"buffer": 0, "byteOffset": 96, "byteLength": 32}},
    {{"buffer": 0, "byteOffset": 128, "byteLength": 12}}{extra_views}
  ],
  "buffers": [{buffer}]
}}"#
    )
}

fn write(path: &Path, bytes: &[u8]) {
    std::fs::write(path, bytes).unwrap();
}

/// A GLB container of `json` and `bin` (each padded to 4 bytes).
fn glb(json: &str, bin: &[u8]) -> Vec<u8> {
    let mut j = json.as_bytes().to_vec();
    while !j.len().is_multiple_of(4) {
        j.push(b' ');
    }
    let mut b = bin.to_vec();
    while !b.len().is_multiple_of(4) {
        b.push(0);
    }
    let total = 12 + 8 + j.len() + 8 + b.len();
    let mut out = Vec::new();
    out.extend_from_slice(b"glTF");
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(j.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&j);
    out.extend_from_slice(&(b.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&b);
    out
}

fn load(path: &Path) -> dynibl::Result<Scene> {
    Scene::load(path.to_str().unwrap(), &LoadOptions::default())
}

/// Checks everything the fixture scene should contain.
fn assert_fixture_scene(scene: &Scene, with_camera: bool) {
    // Two triangles; world = T(0,1,0) · T(0,0,−5) · S(2): p ↦ 2p + (0, 1, −5).
    assert_eq!(scene.mesh().len(), 2);
    let expected = [
        Vec3::new(0.0, 1.0, -5.0),
        Vec3::new(2.0, 1.0, -5.0),
        Vec3::new(2.0, 3.0, -5.0),
    ];
    assert_eq!(scene.mesh().positions()[0], expected);
    assert_eq!(scene.mesh().positions()[1][2], Vec3::new(0.0, 3.0, -5.0));
    assert_eq!(scene.mesh().normals()[0], [Vec3::Z; 3]);
    assert_eq!(
        scene.mesh().uvs()[0],
        [
            Vec2::new(0.0, 1.0),
            Vec2::new(1.0, 1.0),
            Vec2::new(1.0, 0.0)
        ]
    );
    let m = scene.materials()[0];
    assert_eq!(m.base_color, Vec3::new(0.5, 0.6, 0.7));
    assert_eq!(
        (m.metallic, m.roughness, m.specular_factor),
        (0.25, 0.4, 0.3)
    );
    assert_eq!(m.specular_color, Vec3::new(0.9, 0.8, 0.7));
    // The texture decodes from sRGB: pure primaries stay, 128 becomes ≈ 0.2158 linear.
    let tex = &scene.textures()[m.base_color_texture.expect("base colour texture").0 as usize];
    assert_eq!((tex.width(), tex.height()), (2, 2));
    assert_eq!(tex.sample(Vec2::new(0.25, 0.25)), Vec3::X);
    assert_eq!(tex.sample(Vec2::new(0.75, 0.25)), Vec3::Y);
    assert!(
        (tex.sample(Vec2::new(0.75, 0.75)) - Vec3::splat(0.2158605))
            .abs()
            .max_element()
            < 1e-4
    );
    assert_eq!(
        scene.base_color(0, Vec2::new(0.25, 0.75)),
        Vec3::new(0.0, 0.0, 0.7)
    );
    let cam = scene.camera();
    if with_camera {
        // Camera node: T(0,1,0) · T(1,2,10) · R_y(30°), looking down its −Z.
        assert!((cam.position() - Vec3::new(1.0, 3.0, 10.0)).length() < 1e-5);
        let forward = Quat::from_rotation_y(30f32.to_radians()) * Vec3::NEG_Z;
        assert!((cam.forward() - forward).length() < 1e-5);
        assert!((cam.up() - Vec3::Y).length() < 1e-5);
        assert!((cam.yfov() - 0.7).abs() < 1e-6);
        assert_eq!((cam.width(), cam.height()), (256, 171));
    } else {
        // The default framing looks at the centre of the bounding box.
        let centre = Vec3::new(1.0, 2.0, -5.0);
        assert!((cam.forward() - (centre - cam.position()).normalize()).length() < 1e-5);
        assert!((cam.yfov() - 40f32.to_radians()).abs() < 1e-6);
        let (o, d) = cam.ray(128, 128, Vec2::ZERO);
        assert!(
            scene.closest_hit(o, d, f32::INFINITY).is_some(),
            "the quad is in view"
        );
    }
}

#[test]
fn gltf_with_external_buffer_and_texture() {
    let dir = tempfile::tempdir().unwrap();
    write(&dir.path().join("quad.bin"), &quad_bin());
    std::fs::create_dir(dir.path().join("tex dir")).unwrap();
    write(&dir.path().join("tex dir/a.png"), &texture_png());
    let image = r#"{"uri": "tex%20dir/./a.png"}"#;
    let json = fixture_json(
        r#"{"uri": "quad.bin", "byteLength": 140}"#,
        image,
        "",
        true,
        6,
    );
    let path = dir.path().join("scene.gltf");
    write(&path, json.as_bytes());
    let scene = load(&path).unwrap();
    assert_fixture_scene(&scene, true);
    // --size overrides the aspect-derived size, keeping yfov.
    let sized = Scene::load(
        path.to_str().unwrap(),
        &LoadOptions {
            size: Some((40, 30)),
            default_width: 256,
        },
    )
    .unwrap();
    assert_eq!(
        (
            sized.camera().width(),
            sized.camera().height(),
            sized.camera().yfov()
        ),
        (40, 30, 0.7)
    );

    // Without a camera: the default framing.
    let json = fixture_json(
        r#"{"uri": "quad.bin", "byteLength": 140}"#,
        image,
        "",
        false,
        6,
    );
    let path = dir.path().join("nocam.gltf");
    write(&path, json.as_bytes());
    assert_fixture_scene(&load(&path).unwrap(), false);
}

#[test]
fn gltf_with_data_uris() {
    let dir = tempfile::tempdir().unwrap();
    let b64 = base64::engine::general_purpose::STANDARD;
    let buffer = format!(
        r#"{{"uri": "data:application/octet-stream;base64,{}", "byteLength": 140}}"#,
        b64.encode(quad_bin())
    );
    let image = format!(
        r#"{{"uri": "data:image/png;base64,{}"}}"#,
        b64.encode(texture_png())
    );
    let path = dir.path().join("embedded.gltf");
    write(&path, fixture_json(&buffer, &image, "", true, 6).as_bytes());
    assert_fixture_scene(&load(&path).unwrap(), true);
}

/// The fixture as a GLB whose binary chunk holds the geometry followed by the PNG.
fn fixture_glb() -> Vec<u8> {
    let png = texture_png();
    let mut bin = quad_bin();
    let image_view = format!(
        r#",{{"buffer": 0, "byteOffset": 140, "byteLength": {}}}"#,
        png.len()
    );
    bin.extend_from_slice(&png);
    let buffer = format!(r#"{{"byteLength": {}}}"#, bin.len());
    let json = fixture_json(
        &buffer,
        r#"{"bufferView": 4, "mimeType": "image/png"}"#,
        &image_view,
        true,
        6,
    );
    glb(&json, &bin)
}

#[test]
fn glb_with_embedded_buffer_and_image() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("scene.glb");
    write(&path, &fixture_glb());
    assert_fixture_scene(&load(&path).unwrap(), true);
}

/// Loads `bytes` written as `name` in a fresh folder, expecting an [`Error::InvalidFile`] that
/// names that file and whose reason contains `needle`.
fn assert_invalid(dir: &Path, name: &str, bytes: &[u8], needle: &str) {
    let path = dir.join(name);
    write(&path, bytes);
    match load(&path) {
        Err(Error::InvalidFile {
            path: p, reason, ..
        }) => {
            assert_eq!(p, path, "{reason}");
            assert!(
                reason.contains(needle),
                "`{reason}` should mention `{needle}`"
            );
        }
        Err(e) => panic!("{name}: expected InvalidFile, got {e}"),
        Ok(_) => panic!("{name}: malformed file accepted"),
    }
}

#[test]
fn bad_gltf_is_a_clear_error() {
    let root = tempfile::tempdir().unwrap();
    let dir = root.path().join("scene");
    std::fs::create_dir(&dir).unwrap();
    // A real file outside the folder, so the refusals below are not just "file not found".
    write(&root.path().join("quad.bin"), &quad_bin());
    write(&dir.join("a.png"), &texture_png());
    let image = r#"{"uri": "a.png"}"#;
    let with_buffer = |buffer: &str| fixture_json(buffer, image, "", true, 6);

    assert_invalid(
        &dir,
        "escape.gltf",
        with_buffer(r#"{"uri": "../quad.bin", "byteLength": 140}"#).as_bytes(),
        "escapes",
    );
    assert_invalid(
        &dir,
        "escape2.gltf",
        with_buffer(r#"{"uri": "x/%2E%2E/../quad.bin", "byteLength": 140}"#).as_bytes(),
        "escapes",
    );
    let absolute = root.path().join("quad.bin");
    let absolute = format!(r#"{{"uri": "{}", "byteLength": 140}}"#, absolute.display());
    assert_invalid(
        &dir,
        "absolute.gltf",
        with_buffer(&absolute).as_bytes(),
        "absolute",
    );
    let file_uri = format!(
        r#"{{"uri": "file://{}", "byteLength": 140}}"#,
        root.path().join("quad.bin").display()
    );
    assert_invalid(
        &dir,
        "file-uri.gltf",
        with_buffer(&file_uri).as_bytes(),
        "absolute",
    );
    assert_invalid(
        &dir,
        "missing.gltf",
        with_buffer(r#"{"uri": "missing.bin", "byteLength": 140}"#).as_bytes(),
        "missing.bin",
    );
    assert_invalid(
        &dir,
        "percent.gltf",
        with_buffer(r#"{"uri": "q%zzuad.bin", "byteLength": 140}"#).as_bytes(),
        "percent",
    );
    assert_invalid(
        &dir,
        "data.gltf",
        with_buffer(r#"{"uri": "data:application/octet-stream;base64,@@@", "byteLength": 140}"#)
            .as_bytes(),
        "buffer 0",
    );

    // A buffer shorter than its byteLength, and accessors reading past their views.
    write(&dir.join("short.bin"), &quad_bin()[..100]);
    assert_invalid(
        &dir,
        "short.gltf",
        with_buffer(r#"{"uri": "short.bin", "byteLength": 140}"#).as_bytes(),
        "byteLength",
    );
    write(&dir.join("quad.bin"), &quad_bin());
    let ok_buffer = r#"{"uri": "quad.bin", "byteLength": 140}"#;
    assert_invalid(
        &dir,
        "count.gltf",
        fixture_json(ok_buffer, image, "", true, 9).as_bytes(),
        "accessor 3",
    );
    let bad_view = fixture_json(ok_buffer, image, "", true, 6).replace(
        r#""byteOffset": 128, "byteLength": 12"#,
        r#""byteOffset": 136, "byteLength": 12"#,
    );
    assert_invalid(&dir, "view.gltf", bad_view.as_bytes(), "buffer view 3");
    // An index past the last vertex: 0xFFFF in place of the first index.
    let mut bad_index = quad_bin();
    bad_index[128] = 0xFF;
    bad_index[129] = 0xFF;
    write(&dir.join("bad-index.bin"), &bad_index);
    assert_invalid(
        &dir,
        "index.gltf",
        with_buffer(r#"{"uri": "bad-index.bin", "byteLength": 140}"#).as_bytes(),
        "index 65535",
    );
    // A missing or undecodable texture names the image.
    let no_image = fixture_json(ok_buffer, r#"{"uri": "nope.png"}"#, "", true, 6);
    assert_invalid(&dir, "noimage.gltf", no_image.as_bytes(), "image 0");
    let not_png = fixture_json(ok_buffer, r#"{"uri": "quad.bin"}"#, "", true, 6);
    assert_invalid(&dir, "notpng.gltf", not_png.as_bytes(), "image 0");

    // Files that are not glTF at all.
    assert_invalid(&dir, "empty.gltf", b"", "empty");
    assert_invalid(&dir, "empty.glb", b"", "empty");
    assert_invalid(&dir, "text.gltf", b"hello, world", "not a glTF file");
    assert_invalid(&dir, "image.glb", &texture_png(), "not a glTF file");
    assert_invalid(
        &dir,
        "json.gltf",
        br#"{"asset": {"version": "2.0"}, "meshes": [{"primitives": []}], "nodes": [{"mesh": 3}]}"#,
        "invalid glTF",
    );
    // A directory or a missing path is an I/O error naming it.
    let missing = dir.join("nowhere.gltf");
    match load(&missing) {
        Err(Error::Io { path, .. }) => assert_eq!(path, missing),
        other => panic!("expected Io, got {other:?}", other = other.err()),
    }
}

#[test]
fn truncated_and_corrupted_glb_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let full = fixture_glb();
    // Every proper prefix is an error naming the file.
    for cut in (0..full.len())
        .step_by(7)
        .chain([11, 12, 19, 20, full.len() - 1])
    {
        let name = format!("cut{cut}.glb");
        let needle = if cut == 0 { "empty" } else { "" };
        assert_invalid(dir.path(), &name, &full[..cut], needle);
    }
    let path = dir.path().join("cut.glb");
    write(&path, &full[..full.len() - 40]);
    let message = load(&path).err().unwrap().to_string();
    assert!(
        message.contains("cut.glb") && message.contains("truncated"),
        "{message}"
    );
    // Random byte corruption: any outcome but a panic.
    let mut rng = Rng(7);
    for k in 0..300 {
        let mut bytes = full.clone();
        for _ in 0..1 + k % 4 {
            let at = (rng.next_u64() % bytes.len() as u64) as usize;
            bytes[at] = rng.next_u64() as u8;
        }
        let path: PathBuf = dir.path().join(format!("corrupt{k}.glb"));
        write(&path, &bytes);
        let _ = load(&path);
    }
}
