//! The particle filter's normaliser `Ẑ_c` (the unshadowed integral, no rays): unbiased per
//! channel on real HDRIs, for Lambertian and glossy points, against a deterministic quadrature
//! over the map's texels.

use dynibl::brdf::Material;
use dynibl::estimator::particle_filter::normaliser::{
    CosineCache, FrameNormaliser, NormaliserOptions, SharedDirections,
};
use dynibl::estimator::{FrameInput, SurfacePoint};
use dynibl::frame::EnvFrame;
use dynibl::sampling::env::{EnvDistribution, EnvDistributionOptions, SamplerKind};
use dynibl::sampling::latlong;
use glam::{DVec3, Vec3};
use rayon::prelude::*;

fn hdri(name: &str) -> EnvFrame {
    let mut f = dynibl::io::exr::read_exr(format!(
        "{}/fixtures/hdri/{name}",
        env!("CARGO_MANIFEST_DIR")
    ))
    .expect("fixture");
    dynibl::filter::sanitize(&mut f);
    f
}

/// `∫ f cos L dω` over both horizons by a `sub × sub` midpoint rule inside every texel.
fn quadrature(p: &SurfacePoint, env: &EnvFrame, sub: u32) -> DVec3 {
    let (w, h) = (env.width(), env.height());
    (0..h)
        .into_par_iter()
        .map(|j| {
            let mut row = DVec3::ZERO;
            for i in 0..w {
                let l = env.texel(i, j).as_dvec3();
                if l == DVec3::ZERO {
                    continue;
                }
                let mut sum = DVec3::ZERO;
                for a in 0..sub {
                    for b in 0..sub {
                        let u = (i as f32 + (a as f32 + 0.5) / sub as f32) / w as f32;
                        let v = (j as f32 + (b as f32 + 0.5) / sub as f32) / h as f32;
                        let d = latlong::uv_to_direction(glam::Vec2::new(u, v));
                        let fc = dynibl::estimator::particle_filter::kernel::f_cos(p, d);
                        sum += fc.as_dvec3() * (std::f64::consts::PI * v as f64).sin();
                    }
                }
                // dω = 2π² sin θ du dv.
                let cell = 2.0 * std::f64::consts::PI.powi(2) / (w as f64 * h as f64);
                row += sum * l * cell / (sub * sub) as f64;
            }
            row
        })
        .sum()
}

#[test]
fn normaliser_is_unbiased_per_channel_on_real_hdris() {
    let points = [
        SurfacePoint::new(
            Vec3::ZERO,
            Vec3::Y,
            Vec3::new(-0.5, 1.0, 0.3),
            Material::lambert(Vec3::new(0.8, 0.6, 0.4)),
        ),
        SurfacePoint::new(
            Vec3::ZERO,
            Vec3::new(0.3, 0.5, -0.8),
            Vec3::new(0.2, 0.8, -0.4),
            Material::dielectric(Vec3::new(0.8, 0.3, 0.2), 0.3),
        ),
        SurfacePoint::new(
            Vec3::ZERO,
            Vec3::new(-0.7, 0.6, 0.2),
            Vec3::new(-0.2, 0.9, 0.4),
            Material::metal(Vec3::new(0.9, 0.7, 0.5), 0.4),
        ),
    ];
    for name in ["sunset.exr", "city.exr"] {
        let env = hdri(name);
        let dist = EnvDistribution::with_options(
            &env,
            EnvDistributionOptions {
                sampler: SamplerKind::Alias,
                compensated: false,
            },
        );
        let input = FrameInput {
            env: &env,
            distribution: &dist,
            sequence_index: 0,
        };
        for ((k, p), include_bright) in points
            .iter()
            .enumerate()
            .flat_map(|kp| [(kp, true), (kp, false)])
        {
            let exact = quadrature(p, &env, 4);
            let seeds = 1500u32;
            let values: Vec<DVec3> = (0..seeds)
                .into_par_iter()
                .map(|s| {
                    let mut shared = SharedDirections::default();
                    let options = NormaliserOptions::default();
                    shared.rebuild(&env, s, &options);
                    let mut cache = CosineCache::default();
                    let normaliser = FrameNormaliser {
                        input: &input,
                        shared: &shared,
                        seed: s,
                        residual: options.residual,
                        include_bright,
                    };
                    let mut z = normaliser.estimate(p, k as u32, &mut cache).0;
                    if !include_bright {
                        // The rest of the map, plus the bright texels' own terms.
                        z += shared.bright_terms(p, &mut Vec::new());
                    }
                    z.as_dvec3()
                })
                .collect();
            let n = seeds as f64;
            let mean = values.iter().sum::<DVec3>() / n;
            let var = values
                .iter()
                .map(|v| (*v - mean) * (*v - mean))
                .sum::<DVec3>()
                / (n - 1.0);
            let se = (var / n).map(f64::sqrt);
            let rel = (mean - exact) / exact;
            eprintln!(
                "{name} point {k} (bright texels in Ẑ: {include_bright}): exact {exact:.4} mean {mean:.4} rel {rel:.4} rel sd/sample {:.4}",
                var.map(f64::sqrt) / exact
            );
            for c in 0..3 {
                assert!(
                    (mean[c] - exact[c]).abs() < 4.5 * se[c] + 1e-3 * exact[c],
                    "{name} point {k} channel {c} (bright in Ẑ: {include_bright}): mean {} vs exact {} (se {})",
                    mean[c],
                    exact[c],
                    se[c]
                );
            }
        }
    }
}
