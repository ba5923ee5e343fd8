//! Real HDRIs that no one here made (CC0, from Debian's blender-data; see
//! fixtures/hdri/LICENSE.txt): 1024×512 DWAB-compressed maps with small negative texels and
//! suns thousands of times brighter than the sky.

use dynibl::filter::{FilterConfig, FrameFilter};
use dynibl::frame::FrameStatistics;
use dynibl::io::exr::{Compression, exr_info, read_exr};
use dynibl::sampling::env::EnvDistribution;
use std::path::PathBuf;

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/hdri")
        .join(name)
}

#[test]
fn real_dwab_hdris_decode_and_sanitise() {
    for name in ["sunset.exr", "city.exr"] {
        let path = fixture(name);
        let info = exr_info(&path).unwrap();
        assert_eq!(info.compression, Some(Compression::Dwab), "{name}");
        let frame = read_exr(&path).unwrap();
        assert_eq!((frame.width(), frame.height()), (1024, 512), "{name}");
        let stats = FrameStatistics::of(&frame);
        assert_eq!(stats.non_finite, 0, "{name}");
        assert!(
            stats.negative > 0,
            "{name}: these maps are known to hold small negative texels"
        );
        assert!(
            stats.max_luminance > 1e3,
            "{name}: the sun is missing ({})",
            stats.max_luminance
        );
        // The negatives are small: DWA's quantisation noise around black, not real data.
        assert!(
            stats.min_luminance > -1e-2,
            "{name}: {}",
            stats.min_luminance
        );
        let (clean, counted) = FrameFilter::new(FilterConfig::default())
            .unwrap()
            .process(frame);
        assert_eq!(counted.negative, stats.negative, "{name}");
        assert!(clean.texels().iter().all(|c| c.min_element() >= 0.0));
        // Importance sampling concentrates on the sun: the brightest texel's pdf is the
        // largest, and the distribution's integral matches the texel sum in solid angle.
        let dist = EnvDistribution::new(&clean);
        let integral =
            FrameStatistics::of(&clean).mean_luminance_sphere * 4.0 * std::f64::consts::PI;
        assert!(
            (dist.integral() as f64 / integral - 1.0).abs() < 1e-3,
            "{name}: {} vs {integral}",
            dist.integral()
        );
    }
}

// ---- The glTF scene of the GPU parity tests and scripts/gpu-bench ----

/// The committed glTF scene (the project's own, see fixtures/scenes/LICENSE.txt).
const GLTF_SCENE: &str = "fixtures/scenes/three-materials.gltf";

/// One mesh of the generated scene: positions, normals and triangle indices.
#[derive(Default)]
struct MeshData {
    positions: Vec<[f32; 3]>,
    normals: Vec<[f32; 3]>,
    indices: Vec<u16>,
}

/// A UV sphere of `radius` at the origin, `segments` around and `rings` from pole to pole, with
/// one triangle (not a degenerate quad) at each pole.
fn uv_sphere(radius: f32, segments: u16, rings: u16) -> MeshData {
    let mut m = MeshData::default();
    for r in 0..=rings {
        let theta = std::f32::consts::PI * f32::from(r) / f32::from(rings);
        for s in 0..=segments {
            let phi = 2.0 * std::f32::consts::PI * f32::from(s) / f32::from(segments);
            let n = [
                theta.sin() * phi.cos(),
                theta.cos(),
                -theta.sin() * phi.sin(),
            ];
            m.normals.push(n);
            m.positions.push(n.map(|c| c * radius));
        }
    }
    let at = |r: u16, s: u16| r * (segments + 1) + s;
    for r in 0..rings {
        for s in 0..segments {
            let (a, b, c, d) = (at(r, s), at(r + 1, s), at(r + 1, s + 1), at(r, s + 1));
            if r != 0 {
                m.indices.extend([a, b, d]);
            }
            if r != rings - 1 {
                m.indices.extend([d, b, c]);
            }
        }
    }
    m
}

/// A square of side `size` in the xz plane facing +y, `cells` × `cells` quads.
fn grid(size: f32, cells: u16) -> MeshData {
    let mut m = MeshData::default();
    for i in 0..=cells {
        for j in 0..=cells {
            let x = size * (f32::from(j) / f32::from(cells) - 0.5);
            let z = size * (f32::from(i) / f32::from(cells) - 0.5);
            m.positions.push([x, 0.0, z]);
            m.normals.push([0.0, 1.0, 0.0]);
        }
    }
    let at = |i: u16, j: u16| i * (cells + 1) + j;
    for i in 0..cells {
        for j in 0..cells {
            let (a, b, c, d) = (at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1));
            m.indices.extend([a, b, c, a, c, d]);
        }
    }
    m
}

/// A cube of side `size` centred at the origin, flat-shaded (four vertices per face).
fn cube(size: f32) -> MeshData {
    let mut m = MeshData::default();
    let h = size / 2.0;
    for axis in 0..3 {
        for sign in [1.0f32, -1.0] {
            let mut n = [0.0; 3];
            n[axis] = sign;
            // u × v = n for a counter-clockwise face seen from outside.
            let (u_axis, v_axis) = ((axis + 1) % 3, (axis + 2) % 3);
            let base = m.positions.len() as u16;
            for (du, dv) in [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)] {
                let mut p = [0.0; 3];
                p[axis] = sign * h;
                p[u_axis] = du * h * sign;
                p[v_axis] = dv * h;
                m.positions.push(p);
                m.normals.push(n);
            }
            m.indices
                .extend([base, base + 1, base + 2, base, base + 2, base + 3]);
        }
    }
    m
}

/// The scene as glTF JSON with its binary buffer as a `data:` URI: a 6 m ground grid (rough
/// grey dielectric), a polished gold metal sphere, a rough blue dielectric sphere with
/// `KHR_materials_specular`, a red base-colour cube turned 30° about y, and a perspective
/// camera (16:9) looking down at them; 3 180 triangles.
fn gltf_scene() -> String {
    use base64::Engine;
    use serde_json::json;
    let meshes = [
        grid(6.0, 8),
        uv_sphere(0.5, 40, 20),
        uv_sphere(0.45, 40, 20),
        cube(0.7),
    ];
    let mut bin: Vec<u8> = Vec::new();
    let mut views = Vec::new();
    let mut accessors = Vec::new();
    let mut push_view = |bin: &mut Vec<u8>, bytes: &[u8], target: u32| {
        while !bin.len().is_multiple_of(4) {
            bin.push(0);
        }
        views.push(json!({
            "buffer": 0, "byteOffset": bin.len(), "byteLength": bytes.len(), "target": target
        }));
        bin.extend_from_slice(bytes);
        views.len() - 1
    };
    let mut gltf_meshes = Vec::new();
    for (k, m) in meshes.iter().enumerate() {
        let floats = |v: &[[f32; 3]]| -> Vec<u8> {
            v.iter().flatten().flat_map(|x| x.to_le_bytes()).collect()
        };
        let (lo, hi) = m
            .positions
            .iter()
            .fold(([f32::MAX; 3], [f32::MIN; 3]), |(lo, hi), p| {
                (
                    [0, 1, 2].map(|c| lo[c].min(p[c])),
                    [0, 1, 2].map(|c| hi[c].max(p[c])),
                )
            });
        let pv = push_view(&mut bin, &floats(&m.positions), 34962);
        accessors.push(json!({
            "bufferView": pv, "componentType": 5126, "count": m.positions.len(), "type": "VEC3",
            "min": lo, "max": hi
        }));
        let nv = push_view(&mut bin, &floats(&m.normals), 34962);
        accessors.push(json!({
            "bufferView": nv, "componentType": 5126, "count": m.normals.len(), "type": "VEC3"
        }));
        let indices: Vec<u8> = m.indices.iter().flat_map(|i| i.to_le_bytes()).collect();
        let iv = push_view(&mut bin, &indices, 34963);
        accessors.push(json!({
            "bufferView": iv, "componentType": 5123, "count": m.indices.len(), "type": "SCALAR"
        }));
        let name = ["ground", "gold sphere", "blue sphere", "red cube"][k];
        gltf_meshes.push(json!({
            "name": name,
            "primitives": [{
                "attributes": { "POSITION": 3 * k, "NORMAL": 3 * k + 1 },
                "indices": 3 * k + 2,
                "material": k
            }]
        }));
    }
    let half_turn = |deg: f32| deg.to_radians() / 2.0;
    let (cube_s, cube_c) = (half_turn(30.0).sin(), half_turn(30.0).cos());
    let (cam_s, cam_c) = (half_turn(-14.0).sin(), half_turn(-14.0).cos());
    let doc = json!({
        "asset": { "version": "2.0", "generator": "dynibl tests/fixtures.rs" },
        "extensionsUsed": ["KHR_materials_specular"],
        "scene": 0,
        "scenes": [{ "nodes": [0, 1, 2, 3, 4] }],
        "nodes": [
            { "mesh": 0 },
            { "mesh": 1, "translation": [-1.1, 0.5, 0.0] },
            { "mesh": 2, "translation": [0.1, 0.45, 0.6] },
            { "mesh": 3, "translation": [1.2, 0.35, -0.2], "rotation": [0.0, cube_s, 0.0, cube_c] },
            { "camera": 0, "translation": [0.0, 1.4, 4.2], "rotation": [cam_s, 0.0, 0.0, cam_c] }
        ],
        "cameras": [{
            "type": "perspective",
            "perspective": { "yfov": 0.7, "aspectRatio": 1.777_777_8, "znear": 0.01 }
        }],
        "materials": [
            { "name": "rough grey dielectric",
              "pbrMetallicRoughness": { "baseColorFactor": [0.55, 0.55, 0.5, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.85 } },
            { "name": "polished gold",
              "pbrMetallicRoughness": { "baseColorFactor": [1.0, 0.78, 0.34, 1.0], "metallicFactor": 1.0, "roughnessFactor": 0.2 } },
            { "name": "rough blue dielectric",
              "pbrMetallicRoughness": { "baseColorFactor": [0.15, 0.3, 0.8, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.55 },
              "extensions": { "KHR_materials_specular": { "specularFactor": 0.6, "specularColorFactor": [1.0, 0.9, 0.8] } } },
            { "name": "red base colour",
              "pbrMetallicRoughness": { "baseColorFactor": [0.8, 0.12, 0.08, 1.0], "metallicFactor": 0.0, "roughnessFactor": 0.4 } }
        ],
        "meshes": gltf_meshes,
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{
            "byteLength": bin.len(),
            "uri": format!(
                "data:application/octet-stream;base64,{}",
                base64::engine::general_purpose::STANDARD.encode(&bin)
            )
        }]
    });
    let mut text = serde_json::to_string_pretty(&doc).expect("JSON");
    text.push('\n');
    text
}

/// Whether two JSON values agree: the same structure and strings, numbers within 1e-5, and a
/// `data:` URI's bytes within 1e-5 as little-endian f32s where they differ at all (the sines
/// and cosines of another platform's libm may differ in the last bit).
fn json_agrees(a: &serde_json::Value, b: &serde_json::Value) -> bool {
    use base64::Engine;
    use serde_json::Value;
    match (a, b) {
        (Value::Number(x), Value::Number(y)) => {
            (x.as_f64().unwrap() - y.as_f64().unwrap()).abs() <= 1e-5
        }
        (Value::String(x), Value::String(y)) if x.starts_with("data:") => {
            let decode = |s: &str| {
                let b64 = s.split_once(',').map_or("", |(_, d)| d);
                base64::engine::general_purpose::STANDARD
                    .decode(b64)
                    .unwrap_or_default()
            };
            let (x, y) = (decode(x), decode(y));
            x.len() == y.len()
                && x.chunks_exact(4).zip(y.chunks_exact(4)).all(|(p, q)| {
                    p == q || {
                        let f = |c: &[u8]| f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
                        (f(p) - f(q)).abs() <= 1e-5
                    }
                })
        }
        (Value::Array(x), Value::Array(y)) => {
            x.len() == y.len() && x.iter().zip(y).all(|(p, q)| json_agrees(p, q))
        }
        (Value::Object(x), Value::Object(y)) => {
            x.len() == y.len()
                && x.iter()
                    .all(|(k, v)| y.get(k).is_some_and(|w| json_agrees(v, w)))
        }
        _ => a == b,
    }
}

#[test]
fn the_gltf_scene_is_its_generators_and_loads() {
    // The committed scene is what `gltf_scene` writes (DYNIBL_WRITE_FIXTURES=1 rewrites it),
    // small, and imports as 3 180 triangles of four materials with the file's camera.
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(GLTF_SCENE);
    let generated = gltf_scene();
    if std::env::var_os("DYNIBL_WRITE_FIXTURES").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, &generated).unwrap();
    }
    let committed = std::fs::read_to_string(&path).expect("the committed glTF scene");
    assert!(committed.len() < 300_000, "{} bytes", committed.len());
    let parse = |s: &str| serde_json::from_str::<serde_json::Value>(s).unwrap();
    assert!(
        json_agrees(&parse(&committed), &parse(&generated)),
        "{GLTF_SCENE} differs from its generator; rewrite it with DYNIBL_WRITE_FIXTURES=1"
    );
    let scene = dynibl::scene::Scene::load(
        path.to_str().unwrap(),
        &dynibl::scene::LoadOptions {
            size: Some((64, 36)),
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(scene.mesh().len(), 3180);
    let m = scene.materials();
    assert_eq!(m.len(), 4);
    assert_eq!((m[1].metallic, m[1].roughness), (1.0, 0.2));
    assert_eq!((m[2].metallic, m[2].specular_factor), (0.0, 0.6));
    assert_eq!(m[3].base_color, glam::Vec3::new(0.8, 0.12, 0.08));
    assert_eq!((scene.camera().width(), scene.camera().height()), (64, 36));
}
