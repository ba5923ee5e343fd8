//! The GPU backend against the CPU reference, on whatever adapter wgpu finds (lavapipe in CI).
//!
//! Without an adapter each test prints one skip line and passes, except under `CI=true`, where
//! a missing adapter fails the suite: CI installs lavapipe (`scripts/install-deps`), so no adapter
//! there means a broken install, not a machine without a GPU.

use dynibl::estimator::{ShadingPoint, ShadingPoints};
use dynibl::gpu::GpuContext;
use dynibl::gpu::kernels::rng_answers;
use dynibl::gpu::layout::{POINT_BACKGROUND, POINT_SURFACE, RngQuery};
use dynibl::gpu::scene::{GpuPoints, GpuScene, gpu_point};
use dynibl::sampling::rng::SampleStream;
use dynibl::scene::builtin::BUILTIN_SCENES;
use dynibl::scene::{LoadOptions, Scene, SceneMaterial, Texture, TextureId, pixel_offsets};
use glam::Vec3;
use std::sync::OnceLock;

/// One context for the whole test binary (tests run on threads; the device is shared).
fn context() -> Option<&'static GpuContext> {
    static CONTEXT: OnceLock<Option<GpuContext>> = OnceLock::new();
    let ctx = CONTEXT.get_or_init(|| match GpuContext::new() {
        Ok(ctx) => {
            eprintln!("GPU tests on {}", ctx.description());
            Some(ctx)
        }
        Err(e) => {
            if std::env::var("CI").is_ok_and(|v| v == "true") {
                panic!(
                    "CI=true but {e}: install Mesa's lavapipe (scripts/install-deps installs \
                     mesa-vulkan-drivers and libvulkan1)"
                );
            }
            None
        }
    });
    if ctx.is_none() {
        eprintln!("skipped: no GPU adapter (install mesa-vulkan-drivers for lavapipe)");
    }
    ctx.as_ref()
}

#[test]
fn rng_matches_the_cpu_bit_for_bit() {
    let Some(ctx) = context() else { return };
    // Keys around the edges of u32 and a spread of ordinary ones; dimensions across several
    // blocks of four.
    let specials = [
        0u32,
        1,
        2,
        7,
        0x7fff_ffff,
        0x8000_0000,
        u32::MAX - 1,
        u32::MAX,
    ];
    let mut queries = Vec::new();
    for (n, &a) in specials.iter().enumerate() {
        for &b in &specials[..4] {
            let key = [a, b, specials[(n + 3) % 8], specials[(n + 5) % 8]];
            for dimension in [0, 1, 2, 3, 4, 5, 7, 8, 13, 1000, u32::MAX] {
                queries.push(RngQuery {
                    key,
                    dimension,
                    ..Default::default()
                });
            }
        }
    }
    let mut x = 12345u32;
    for _ in 0..20_000 {
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 17;
            x ^= x << 5;
            x
        };
        let key = [next() % 97, next() % 600, next(), next() % 64];
        let dimension = next() % 40;
        queries.push(RngQuery {
            key,
            dimension,
            ..Default::default()
        });
    }
    let answers = rng_answers(ctx, &queries).unwrap();
    assert_eq!(answers.len(), queries.len());
    for (q, a) in queries.iter().zip(&answers) {
        let [seed, frame, point, sample] = q.key;
        let mut s = SampleStream::new(seed, frame, point, sample).at_dimension(q.dimension);
        let bits = s.next_u32();
        let mut t = SampleStream::new(seed, frame, point, sample).at_dimension(q.dimension);
        let unit = t.next_f32();
        assert_eq!(a.bits, bits, "{q:?}");
        assert_eq!(a.unit.to_bits(), unit.to_bits(), "{q:?}");
    }
}

#[test]
fn rng_known_answers() {
    // Values of pcg4d as published (computed independently, by a separate implementation of the
    // paper's hash), so that a change on either side is caught even if both change together.
    /// `(seed, frame, point, sample, dimension)` and the 32 bits drawn there.
    type Known = ((u32, u32, u32, u32, u32), u32);
    const KNOWN: [Known; 4] = [
        ((0, 0, 0, 0, 0), 629_284_576),
        ((1, 2, 3, 4, 0), 398_085_205),
        ((1, 2, 3, 4, 5), 3_178_286_888),
        ((7, 0, 100, 3, 11), 1_999_608_231),
    ];
    let queries: Vec<RngQuery> = KNOWN
        .iter()
        .map(|&((s, f, p, k, d), _)| RngQuery {
            key: [s, f, p, k],
            dimension: d,
            ..Default::default()
        })
        .collect();
    for (&((s, f, p, k, d), bits), _) in KNOWN.iter().zip(&queries) {
        let cpu = SampleStream::new(s, f, p, k).at_dimension(d).next_u32();
        assert_eq!(cpu, bits, "CPU generator changed at {:?}", (s, f, p, k, d));
    }
    let Some(ctx) = context() else { return };
    let answers = rng_answers(ctx, &queries).unwrap();
    for (&(key, bits), a) in KNOWN.iter().zip(&answers) {
        assert_eq!(a.bits, bits, "GPU at {key:?}");
    }
}

/// The largest absolute difference between two vectors' components.
fn max_diff(a: [f32; 3], b: [f32; 3]) -> f32 {
    (0..3).map(|k| (a[k] - b[k]).abs()).fold(0.0, f32::max)
}

/// A copy of `builtin:sphere-plane` whose every material has a 3×2 base-colour texture, so that
/// the texture lookup of the primary kernel is compared too.
fn textured_sphere_plane(width: u32) -> Scene {
    let base = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: None,
            default_width: width,
        },
    )
    .unwrap();
    let texture = Texture::new(
        3,
        2,
        vec![
            Vec3::new(1.0, 0.2, 0.1),
            Vec3::new(0.1, 0.9, 0.2),
            Vec3::new(0.2, 0.3, 1.0),
            Vec3::new(0.5, 0.5, 0.5),
            Vec3::new(0.9, 0.8, 0.1),
            Vec3::new(0.05, 0.05, 0.05),
        ],
    )
    .unwrap();
    let materials = base
        .materials()
        .iter()
        .map(|m| SceneMaterial {
            base_color_texture: Some(TextureId(0)),
            ..*m
        })
        .collect();
    Scene::from_parts(
        base.mesh().clone(),
        materials,
        vec![texture],
        *base.camera(),
    )
    .unwrap()
}

/// Every primary scene of the parity tests, at `width` pixels across.
fn parity_scenes(width: u32) -> Vec<(String, Scene)> {
    let opts = LoadOptions {
        size: None,
        default_width: width,
    };
    let mut scenes: Vec<(String, Scene)> = BUILTIN_SCENES
        .iter()
        .map(|n| {
            let spec = format!("builtin:{n}");
            let scene = Scene::load(&spec, &opts).unwrap();
            (spec, scene)
        })
        .collect();
    scenes.push(("textured sphere-plane".into(), textured_sphere_plane(width)));
    scenes
}

#[test]
fn primary_hits_match_the_cpu_shading_points() {
    let Some(ctx) = context() else { return };
    // Tolerances: positions (shadow-ray origins) within 2e-5 of the scene's scale, unit vectors
    // (normals, frame, wo) within 2e-5, base colours within 1e-5; the kind of every point and the
    // material id of every surface point are equal. The GPU may fuse multiply-adds where the CPU
    // rounds twice, so bits can differ; a point whose ray grazes an edge shared by two triangles
    // may pick the other one, which the tolerance on normals would catch on a curved surface.
    for (name, scene) in parity_scenes(48) {
        let cpu = ShadingPoints::build(&scene, 4);
        let gpu_scene = GpuScene::new(ctx, &scene);
        let gpu = GpuPoints::trace(ctx, &gpu_scene, &scene, 4).unwrap();
        assert_eq!(gpu.points.len(), cpu.points().len(), "{name}");
        let (lo, hi) = scene.bounds();
        let scale = lo.abs().max(hi.abs()).max_element().max(1.0);
        let (mut worst_pos, mut worst_dir, mut worst_colour) = (0.0f32, 0.0f32, 0.0f32);
        let mut surfaces = 0;
        let offsets = pixel_offsets(4);
        let camera = scene.camera();
        for (k, (c, g)) in cpu.points().iter().zip(&gpu.points).enumerate() {
            match c {
                ShadingPoint::Background(dir) => {
                    assert_eq!(g.kind, POINT_BACKGROUND, "{name}: point {k} should miss");
                    assert_eq!(g.origin, dir.to_array());
                }
                ShadingPoint::Surface(_) => {
                    assert_eq!(g.kind, POINT_SURFACE, "{name}: point {k} should hit");
                    surfaces += 1;
                    let e = gpu_point(c);
                    worst_pos = worst_pos.max(max_diff(e.origin, g.origin) / scale);
                    for (a, b) in [
                        (e.geometric_normal, g.geometric_normal),
                        (e.tangent, g.tangent),
                        (e.bitangent, g.bitangent),
                        (e.normal, g.normal),
                        (e.wo, g.wo),
                    ] {
                        worst_dir = worst_dir.max(max_diff(a, b));
                    }
                    worst_colour = worst_colour.max(max_diff(e.base_color, g.base_color));
                    assert_eq!(
                        (e.metallic, e.roughness, e.specular_factor, e.specular_color),
                        (g.metallic, g.roughness, g.specular_factor, g.specular_color),
                        "{name}: point {k}"
                    );
                    let p = k as u32 / 4;
                    let (w, _) = (camera.width(), camera.height());
                    let (origin, dir) = camera.ray(p % w, p / w, offsets[k % 4]);
                    let hit = scene.closest_hit(origin, dir, f32::INFINITY).unwrap();
                    assert_eq!(g.material, hit.material, "{name}: point {k}");
                }
            }
        }
        eprintln!(
            "{name}: {surfaces} surface points; worst position {worst_pos:.2e} (relative), unit \
             vectors {worst_dir:.2e}, base colour {worst_colour:.2e}"
        );
        assert!(surfaces > 0, "{name}");
        assert!(worst_pos <= 2e-5, "{name}: position off by {worst_pos}");
        assert!(worst_dir <= 2e-5, "{name}: direction off by {worst_dir}");
        assert!(
            worst_colour <= 1e-5,
            "{name}: base colour off by {worst_colour}"
        );
    }
}
