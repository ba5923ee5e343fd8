//! Scratch measurements of the particle filter (deleted before hand-off).

use dynibl::estimator::particle_filter::{MoveKind, ParticleFilter, PfOptions, KernelMix};
use dynibl::estimator::{self, Estimator, EstimatorConfig, FrameInput, Method, ShadingPoints};
use dynibl::evaluation::{distributions, named_sequence};
use dynibl::metrics::{FlickerAccumulator, image_error};
use dynibl::scene::{LoadOptions, Scene};
use glam::Vec3;
use std::time::Instant;

fn env_var(name: &str, default: f64) -> f64 {
    std::env::var(name).ok().and_then(|s| s.parse().ok()).unwrap_or(default)
}

fn pf_variants() -> Vec<(String, PfOptions)> {
    let d = PfOptions::default();
    let mut v = vec![("pf".to_string(), d), ("pf-vis".to_string(), PfOptions { visibility_aware: true, ..d })];
    if let Ok(list) = std::env::var("VARIANTS") {
        for item in list.split(';').filter(|s| !s.is_empty()) {
            // name:birth,rw,env,brdf,moves,aware
            let (name, rest) = item.split_once(':').unwrap();
            let f: Vec<f32> = rest.split(',').map(|x| x.parse().unwrap()).collect();
            v.push((name.to_string(), PfOptions { birth_fraction: f[0], kernel: KernelMix { random_walk: f[1], environment: f[2], brdf: f[3] }, moves: f[4] as u32, visibility_aware: f[5] > 0.0, trace_floor: *f.get(6).unwrap_or(&0.25), ..d }));
        }
    }
    v
}

#[test]
#[ignore]
fn scratch_eval() {
    let size = env_var("SIZE", 96.0) as u32;
    let frames = env_var("FRAMES", 30.0) as usize;
    let spp = env_var("SPP", 8.0) as u32;
    let ref_spp = env_var("REFSPP", 512.0) as u32;
    let seq = std::env::var("SEQ").unwrap_or("sun-slow".into());
    let scene = Scene::load("builtin:sphere-plane", &LoadOptions { size: Some((size, size)), ..Default::default() }).unwrap();
    let points = ShadingPoints::build(&scene, 1);
    let (ew, eh) = (env_var("EW", 1024.0) as u32, env_var("EH", 512.0) as u32);
    let envs = named_sequence(&seq, frames, ew, eh).unwrap();
    let dists = distributions(&envs);
    let run = |est: &mut dyn Estimator| -> (Vec<Vec<Vec3>>, f64, f64) {
        let mut t = 0.0; let mut rays = 0u64;
        let imgs = (0..frames).map(|k| {
            let input = FrameInput { env: &envs[k], distribution: &dists[k], sequence_index: k as u32 };
            let t0 = Instant::now();
            let (f, st) = est.render(&points, scene.bvh(), &input);
            if k > 0 { t += t0.elapsed().as_secs_f64(); rays += st.shadow_rays; }
            f.pixels
        }).collect();
        (imgs, t * 1e3 / (frames - 1) as f64, rays as f64 / (frames - 1) as f64 / points.surface_count() as f64)
    };
    let cfg = |spp: u32, seed: u32| EstimatorConfig { spp, candidates: 8 * spp.max(1), seed };
    let (reference, _, _) = run(&mut *estimator::estimator(Method::Mis, cfg(ref_spp, 12345)));
    println!("{seq} {size}x{size} {frames} frames, spp {spp}, ref MIS {ref_spp}");
    let report = |name: &str, imgs: &[Vec<Vec3>], ms: f64, rays: f64| {
        let mut fl = FlickerAccumulator::default();
        let (mut mse, mut rel) = (0.0, 0.0);
        for (i, r) in imgs.iter().zip(&reference).skip(1) {
            let e = image_error(i, r);
            mse += e.mse; rel += e.rel_mse; fl.push(i, r);
        }
        let n = (imgs.len() - 1) as f64;
        println!("  {name:<14} {ms:>7.1} ms {rays:>5.2} rays  RMSE {:.4e} relMSE {:.4e} tRMSE {:.4e}", (mse / n).sqrt(), rel / n, fl.trmse().unwrap_or(0.0));
    };
    for s in [spp, spp * 3 / 2, spp * 2] {
        let (imgs, ms, rays) = run(&mut *estimator::estimator(Method::Mis, cfg(s, 7)));
        report(&format!("mis {s}"), &imgs, ms, rays);
    }
    for (name, opts) in pf_variants() {
        let mut pf = ParticleFilter::with_options(cfg(spp, 7), opts);
        let (imgs, ms, rays) = run(&mut pf);
        report(&name, &imgs, ms, rays);
        let s = pf.last_stats();
        println!("     last: acc rw/env/brdf {:.2} {:.2} {:.2} resampled {:.2} gain {:.3} walk {:.2} deg ess {:.3}", s.acceptance(MoveKind::RandomWalk), s.acceptance(MoveKind::Environment), s.acceptance(MoveKind::Brdf), s.resampled_points as f64 / s.surface_points as f64, s.mean_gain, s.mean_walk_deg, s.mean_ess_fraction);
    }
}

#[test]
#[ignore]
fn scratch_timing() {
    let size = env_var("SIZE", 256.0) as u32;
    let frames = env_var("FRAMES", 10.0) as usize;
    let spp = env_var("SPP", 8.0) as u32;
    let only = std::env::var("ONLY").unwrap_or_default();
    let seq = std::env::var("SEQ").unwrap_or("sun-slow".into());
    let scene = Scene::load("builtin:sphere-plane", &LoadOptions { size: Some((size, size)), ..Default::default() }).unwrap();
    let points = ShadingPoints::build(&scene, 1);
    let (ew, eh) = (env_var("EW", 1024.0) as u32, env_var("EH", 512.0) as u32);
    let envs = named_sequence(&seq, frames, ew, eh).unwrap();
    let dists = distributions(&envs);
    let cfg = EstimatorConfig { spp, candidates: 8 * spp, seed: 1 };
    let mut ests: Vec<(String, Box<dyn Estimator>)> = vec![("mis".into(), estimator::estimator(Method::Mis, cfg))];
    for (name, o) in pf_variants() { ests.push((name, Box::new(ParticleFilter::with_options(cfg, o)))); }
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
        let mut s = times[1..].to_vec(); s.sort_by(|a, b| a.partial_cmp(b).unwrap());
        println!("{name:<10} frame0 {:.1} ms, later median {:.1} ms min {:.1} ms, rays last {:.2}/pt", times[0], s[s.len()/2], s[0], rays as f64 / points.surface_count() as f64);
    }
}
