//! Scratch measurements of the particle filter (deleted before hand-off).

use dynibl::estimator::particle_filter::{ParticleFilter, PfOptions, MoveKind};
use dynibl::estimator::{self, Estimator, EstimatorConfig, FrameInput, Method, ShadingPoints};
use dynibl::metrics::{FlickerAccumulator, image_error};
use dynibl::sampling::env::EnvDistribution;
use dynibl::scene::{LoadOptions, Scene};
use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};
use glam::Vec3;
use std::time::Instant;

fn env_var(name: &str, default: f64) -> f64 {
    std::env::var(name).ok().and_then(|s| s.parse().ok()).unwrap_or(default)
}

#[test]
#[ignore]
fn scratch_quality() {
    let size = env_var("SIZE", 96.0) as u32;
    let frames = env_var("FRAMES", 30.0) as usize;
    let spp = env_var("SPP", 8.0) as u32;
    let ref_spp = env_var("REFSPP", 512.0) as u32;
    let speed = env_var("SPEED", 3.0) as f32;
    let scene = Scene::load("builtin:sphere-plane", &LoadOptions { size: Some((size, size)), ..Default::default() }).unwrap();
    let points = ShadingPoints::build(&scene, 1);
    let sky = SyntheticSource::new(SyntheticConfig { width: 512, height: 256, frames, sun_speed: speed, ..Default::default() }).unwrap();
    let envs: Vec<_> = (0..frames as i64).map(|i| sky.frame_at(i)).collect();
    let dists: Vec<_> = envs.iter().map(EnvDistribution::new).collect();
    let run = |est: &mut dyn Estimator| -> (Vec<Vec<Vec3>>, f64) {
        let t = Instant::now();
        let imgs = (0..frames).map(|k| {
            let input = FrameInput { env: &envs[k], distribution: &dists[k], sequence_index: k as u32 };
            est.render(&points, scene.bvh(), &input).0.pixels
        }).collect();
        (imgs, t.elapsed().as_secs_f64() * 1e3 / frames as f64)
    };
    let cfg = |spp: u32, seed: u32| EstimatorConfig { spp, candidates: 4 * spp.max(8), seed };
    let (reference, _) = run(&mut *estimator::estimator(Method::Mis, cfg(ref_spp, 12345)));
    let report = |name: &str, imgs: &[Vec<Vec3>], ms: f64| {
        let mut fl = FlickerAccumulator::default();
        let (mut mse, mut rel) = (0.0, 0.0);
        let mut per = Vec::new();
        for (i, r) in imgs.iter().zip(&reference) {
            let e = image_error(i, r);
            mse += e.mse; rel += e.rel_mse; fl.push(i, r);
            per.push(e.mse.sqrt());
        }
        let n = imgs.len() as f64;
        println!("{name:<24} {ms:>8.1} ms  RMSE {:.4e} relMSE {:.4e} tRMSE {:.4e}  first/last {:.3e} {:.3e}", (mse / n).sqrt(), rel / n, fl.trmse().unwrap_or(0.0), per[0], per[per.len()-1]);
    };
    for m in [Method::Mis, Method::Bir(dynibl::estimator::bir::CandidateSource::Both)] {
        let (imgs, ms) = run(&mut *estimator::estimator(m, cfg(spp, 7)));
        report(m.name(), &imgs, ms);
    }
    for m in [Method::Mis] {
        let (imgs, ms) = run(&mut *estimator::estimator(m, cfg(2*spp, 7)));
        report(&format!("{} x2", m.name()), &imgs, ms);
    }
    for aware in [false, true] {
        let opts = PfOptions { visibility_aware: aware, ..Default::default() };
        let mut pf = ParticleFilter::with_options(cfg(spp, 7), opts);
        let t = Instant::now();
        let mut imgs = Vec::new();
        let mut rays = 0.0; let mut acc = [0.0; 3]; let mut resampled = 0; let mut gain = 0.0; let mut walk = 0.0; let mut ess = 0.0;
        for k in 0..frames {
            let input = FrameInput { env: &envs[k], distribution: &dists[k], sequence_index: k as u32 };
            imgs.push(pf.render(&points, scene.bvh(), &input).0.pixels);
            let s = pf.last_stats();
            if k > 0 { rays += s.rays_per_point(); for (j, kind) in MoveKind::ALL.iter().enumerate() { acc[j] += s.acceptance(*kind); } resampled += s.resampled_points; gain += s.mean_gain; walk += s.mean_walk_deg; ess += s.mean_ess_fraction; }
        }
        let ms = t.elapsed().as_secs_f64() * 1e3 / frames as f64;
        report(&format!("pf aware={aware}"), &imgs, ms);
        let f = (frames - 1) as f64;
        println!("   rays/pt/frame {:.2} acc rw/env/brdf {:.2} {:.2} {:.2} resampled/frame {:.0} gain {:.3} walk {:.2} deg ess {:.3}", rays / f, acc[0] / f, acc[1] / f, acc[2] / f, resampled as f64 / f, gain / f, walk / f, ess / f);
    }
}

#[test]
#[ignore]
fn scratch_timing() {
    let size = env_var("SIZE", 256.0) as u32;
    let frames = env_var("FRAMES", 10.0) as usize;
    let spp = env_var("SPP", 8.0) as u32;
    let only = std::env::var("ONLY").unwrap_or_default();
    let scene = Scene::load("builtin:sphere-plane", &LoadOptions { size: Some((size, size)), ..Default::default() }).unwrap();
    let points = ShadingPoints::build(&scene, 1);
    let sky = SyntheticSource::new(SyntheticConfig { frames, ..Default::default() }).unwrap();
    let envs: Vec<_> = (0..frames as i64).map(|i| sky.frame_at(i)).collect();
    let dists: Vec<_> = envs.iter().map(EnvDistribution::new).collect();
    let cfg = EstimatorConfig { spp, candidates: 4 * spp, seed: 1 };
    let mut ests: Vec<(String, Box<dyn Estimator>)> = vec![
        ("mis".into(), estimator::estimator(Method::Mis, cfg)),
        ("pf".into(), Box::new(ParticleFilter::new(cfg))),
        ("pf-aware".into(), Box::new(ParticleFilter::with_options(cfg, PfOptions { visibility_aware: true, ..Default::default() }))),
    ];
    for (name, est) in ests.iter_mut() {
        if !only.is_empty() && *name != only { continue; }
        let mut times = Vec::new();
        let mut rays = 0;
        for k in 0..frames {
            let input = FrameInput { env: &envs[k], distribution: &dists[k], sequence_index: k as u32 };
            let t = Instant::now();
            let (_, st) = est.render(&points, scene.bvh(), &input);
            times.push(t.elapsed().as_secs_f64() * 1e3);
            rays = st.shadow_rays;
        }
        let steady: Vec<f64> = times[1..].to_vec();
        let mut s = steady.clone(); s.sort_by(|a, b| a.partial_cmp(b).unwrap());
        println!("{name:<10} frame0 {:.1} ms, later median {:.1} ms min {:.1} ms, rays last {:.2}/pt", times[0], s[s.len()/2], s[0], rays as f64 / points.surface_count() as f64);
    }
}

/// Bias check: mean over seeds vs reference, per frame.
#[test]
#[ignore]
fn scratch_bias() {
    let size = env_var("SIZE", 48.0) as u32;
    let frames = env_var("FRAMES", 40.0) as usize;
    let spp = env_var("SPP", 8.0) as u32;
    let seeds = env_var("SEEDS", 8.0) as u32;
    let ref_spp = env_var("REFSPP", 1024.0) as u32;
    let speed = env_var("SPEED", 3.0) as f32;
    let aware = env_var("AWARE", 0.0) > 0.0;
    let scene = Scene::load("builtin:sphere-plane", &LoadOptions { size: Some((size, size)), ..Default::default() }).unwrap();
    let points = ShadingPoints::build(&scene, 1);
    let sky = SyntheticSource::new(SyntheticConfig { width: 512, height: 256, frames, sun_speed: speed, ..Default::default() }).unwrap();
    let envs: Vec<_> = (0..frames as i64).map(|i| sky.frame_at(i)).collect();
    let dists: Vec<_> = envs.iter().map(EnvDistribution::new).collect();
    let cfg = |spp: u32, seed: u32| EstimatorConfig { spp, candidates: 4 * spp.max(8), seed };
    let render_seq = |est: &mut dyn Estimator| -> Vec<Vec<Vec3>> {
        (0..frames).map(|k| {
            let input = FrameInput { env: &envs[k], distribution: &dists[k], sequence_index: k as u32 };
            est.render(&points, scene.bvh(), &input).0.pixels
        }).collect()
    };
    let reference = render_seq(&mut *estimator::estimator(Method::Mis, cfg(ref_spp, 999)));
    let npx = reference[0].len();
    for name in ["mis", "pf"] {
        let mut sum = vec![vec![Vec3::ZERO; npx]; frames];
        let mut sum2 = vec![vec![Vec3::ZERO; npx]; frames];
        for seed in 0..seeds {
            let imgs = if name == "mis" { render_seq(&mut *estimator::estimator(Method::Mis, cfg(spp, seed))) } else {
                render_seq(&mut ParticleFilter::with_options(cfg(spp, seed), PfOptions { visibility_aware: aware, ..Default::default() }))
            };
            for k in 0..frames { for i in 0..npx { sum[k][i] += imgs[k][i]; sum2[k][i] += imgs[k][i] * imgs[k][i]; } }
        }
        let s = seeds as f32;
        print!("{name}: bias/noise per frame:");
        for k in [0, 1, 2, 5, 10, 20, frames - 1] {
            // mean signed error over pixels (luminance) and RMSE of mean; per-pixel σ of the mean
            let (mut signed, mut sq, mut var) = (0.0f64, 0.0f64, 0.0f64);
            let mut refsum = 0.0f64;
            for i in 0..npx {
                let m = sum[k][i] / s; let v = (sum2[k][i] / s - m * m).max(Vec3::ZERO) * (s / (s - 1.0));
                let d = m - reference[k][i];
                signed += dynibl::frame::luminance(d) as f64; sq += d.length_squared() as f64 / 3.0; var += (v.x + v.y + v.z) as f64 / 3.0 / s as f64;
                refsum += dynibl::frame::luminance(reference[k][i]) as f64;
            }
            let n = npx as f64;
            print!(" [{k}: mean signed {:+.4} ({:.2}% of ref), rmse(mean) {:.4}, σ(mean) {:.4}]", signed / n, 100.0 * signed / refsum, (sq / n).sqrt(), (var / n).sqrt());
        }
        println!();
    }
}
