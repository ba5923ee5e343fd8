//! Helpers shared by the integration tests: estimator parameters, a tessellated sphere, a sky
//! with a small bright sun, Pearson's chi-square statistic with pooling of small cells, the
//! fixture HDRIs spinning and upsampled, and the GPU context of the GPU tests.
//!
//! Each test file that uses them declares `mod common;`; a file uses only some of them.
#![allow(dead_code)]

pub mod bias;

use dynibl::estimator::EstimatorConfig;
use dynibl::frame::EnvFrame;
use dynibl::sampling::latlong;
use dynibl::scene::mesh::TriangleMesh;
use glam::{Vec2, Vec3};

/// The estimator parameters; other fields (options of other methods) keep their defaults.
#[allow(clippy::needless_update)] // EstimatorConfig is meant to grow per-method options.
pub fn config(spp: u32, candidates: u32, seed: u32) -> EstimatorConfig {
    EstimatorConfig {
        spp,
        candidates,
        seed,
        ..Default::default()
    }
}

/// A UV sphere of `radius` about `centre` with `rings` latitude bands and `segments` longitude
/// slices (finer where a test needs a round silhouette).
pub fn sphere_mesh(centre: Vec3, radius: f32, rings: u32, segments: u32) -> TriangleMesh {
    let mut mesh = TriangleMesh::new();
    mesh.add_uv_sphere(centre, radius, rings, segments, 0);
    mesh
}

/// A 256×128 map with a sun of about 3·10⁴ in a 2×2-texel patch at `sun_uv` (wrapping around
/// in longitude), over a sky of 0.3–1 (or over black).
pub fn sun_map(sun_uv: Vec2, sky: bool) -> EnvFrame {
    let (w, h) = (256u32, 128u32);
    let (si, sj) = latlong::uv_to_texel(sun_uv, w, h);
    let mut texels = Vec::with_capacity((w * h) as usize);
    for j in 0..h {
        for i in 0..w {
            let sun = (i == si || i == (si + 1) % w) && (j == sj || j == sj + 1);
            texels.push(if sun {
                Vec3::new(3.0e4, 2.8e4, 2.5e4)
            } else if sky {
                Vec3::new(0.4, 0.6, 1.0) * (1.0 - j as f32 / h as f32 * 0.7)
            } else {
                Vec3::ZERO
            });
        }
    }
    EnvFrame::new(0, 0.0, w, h, texels)
}

/// Pearson's statistic after pooling every cell with expected count below 5 (the pool joins
/// the smallest remaining cell if it is still below 5). Returns (statistic, degrees of freedom).
pub fn chi_square(observed: &[f64], expected: &[f64]) -> (f64, usize) {
    let mut cells: Vec<(f64, f64)> = expected
        .iter()
        .copied()
        .zip(observed.iter().copied())
        .collect();
    cells.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut pool = (0.0, 0.0);
    let mut kept = Vec::new();
    for (e, o) in cells {
        if e < 5.0 {
            pool.0 += e;
            pool.1 += o;
        } else {
            kept.push((e, o));
        }
    }
    if pool.0 > 0.0 || pool.1 > 0.0 {
        if pool.0 >= 5.0 || kept.is_empty() {
            kept.push(pool);
        } else {
            kept[0].0 += pool.0;
            kept[0].1 += pool.1;
        }
    }
    let stat = kept
        .iter()
        .map(|&(e, o)| {
            if e > 0.0 {
                (o - e).powi(2) / e
            } else if o > 0.0 {
                f64::INFINITY
            } else {
                0.0
            }
        })
        .sum();
    (stat, kept.len().saturating_sub(1))
}

/// Runs the `dynibl` binary with `args` and `stdin` piped in (written from a thread, so that a
/// run that stops reading early cannot block the test).
pub fn dynibl_with_stdin(args: &[&str], stdin: Vec<u8>) -> std::process::Output {
    use std::io::Write;
    use std::process::{Command, Stdio};
    let mut child = Command::new(env!("CARGO_BIN_EXE_dynibl"))
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the dynibl binary runs");
    let mut input = child.stdin.take().unwrap();
    let writer = std::thread::spawn(move || {
        // dynibl may stop reading early (on an error): a broken pipe here is expected.
        let _ = input.write_all(&stdin);
    });
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap();
    out
}

/// `frames` frames of `fixtures/hdri/{name}` spinning about +Y at `deg_per_s` (30 frames per
/// second), sanitised as the renderer's filter stage does.
pub fn spinning_hdri(name: &str, deg_per_s: f64, frames: usize) -> Vec<EnvFrame> {
    let path = format!("{}/fixtures/hdri/{name}", env!("CARGO_MANIFEST_DIR"));
    let mut src = dynibl::source::open(
        &path,
        &dynibl::source::SourceOptions {
            frame_count: frames,
            rotation_deg_per_s: deg_per_s,
            ..Default::default()
        },
    )
    .expect("fixture opens");
    let mut out = Vec::new();
    while let Some(mut f) = src.next_frame().expect("fixture frame") {
        dynibl::filter::sanitise(&mut f);
        out.push(f);
    }
    out
}

/// One GPU context for the whole test binary (tests run on threads; the device is shared), or
/// `None` with one skip line when there is no adapter — except under `CI=true`, where CI
/// installs lavapipe (`scripts/install-deps`), so no adapter means a broken install: a panic.
pub fn gpu_context() -> Option<&'static dynibl::gpu::GpuContext> {
    static CONTEXT: std::sync::OnceLock<Option<dynibl::gpu::GpuContext>> =
        std::sync::OnceLock::new();
    let ctx = CONTEXT.get_or_init(|| match dynibl::gpu::GpuContext::new() {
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

/// The mean over texels and channels of `|a − b| / max(|a|, 10⁻³)`.
pub fn mean_relative_difference(a: &EnvFrame, b: &EnvFrame) -> f64 {
    assert_eq!((a.width(), a.height()), (b.width(), b.height()));
    let mut total = 0.0f64;
    for (x, y) in a.texels().iter().zip(b.texels()) {
        for c in 0..3 {
            total += ((x[c] - y[c]).abs() / x[c].abs().max(1e-3)) as f64;
        }
    }
    total / (3 * a.texels().len()) as f64
}

/// Every pixel's bits, to compare images exactly.
pub fn pixel_bits(frame: &dynibl::frame::RenderedFrame) -> Vec<[u32; 3]> {
    frame
        .pixels
        .iter()
        .map(|p| p.to_array().map(f32::to_bits))
        .collect()
}

/// The white-furnace cases of the GPU tests: a name, the material, the outgoing direction in
/// the shading frame and the directional albedo `∫ f cos dω` under `L = 1` (the Lambertian
/// albedo; for a GGX metal with F0 = 1 at roughness 0.5 and cos θo = 0.8 the single-scattering
/// albedo 0.89703, from the quadrature in tests/render.rs).
pub fn furnace_cases() -> [(&'static str, dynibl::brdf::Material, Vec3, Vec3); 2] {
    let albedo = Vec3::new(0.8, 0.5, 0.2);
    [
        (
            "lambert",
            dynibl::brdf::Material::lambert(albedo),
            Vec3::new(0.3, 0.1, 0.9).normalize(),
            albedo,
        ),
        (
            "ggx metal",
            dynibl::brdf::Material::metal(Vec3::ONE, 0.5),
            Vec3::new(0.6, 0.0, 0.8),
            Vec3::splat(0.89703),
        ),
    ]
}
