//! The metrics of `dynibl evaluate` that see what a viewer sees, on real renders: the
//! reference's own noise removed from the mean squares, outlier pixels, the bias binned by
//! shadowing, and ꟻLIP against NVIDIA's reference implementation.

use dynibl::estimator::{EstimatorConfig, ShadingPoints};
use dynibl::evaluation::{
    self, Budget, Clock, Evaluation, Knob, MethodSpec, Reference, render_reference,
};
use dynibl::frame::EnvFrame;
use dynibl::io::exr::read_exr;
use dynibl::metrics::{self, ShadowBin, flip};
use dynibl::output::tonemap::DisplayTransform;
use dynibl::sampling::env::SamplerKind;
use dynibl::scene::{LoadOptions, Scene};
use glam::Vec3;
use std::path::PathBuf;

/// The sphere over a plane at `size`², its points, and frames `0..frames` of the slow sun.
fn setup(size: u32, frames: usize) -> (Scene, ShadingPoints, Vec<EnvFrame>) {
    let scene = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some((size, size)),
            ..Default::default()
        },
    )
    .unwrap();
    let points = ShadingPoints::build(&scene, 1);
    let indices: Vec<i64> = (0..frames as i64).collect();
    let env = evaluation::named_sequence("sun-slow", &indices, 128, 64).unwrap();
    (scene, points, env)
}

fn reference(scene: &Scene, points: &ShadingPoints, env: &[EnvFrame], spp: u32) -> Reference {
    let d = evaluation::distributions(env, SamplerKind::Alias, false);
    render_reference(points, scene.bvh(), env, &d, spp, |_| {})
}

/// An evaluation of `reference` with `seeds` seeds, FLIP on no frame.
fn evaluation<'a>(
    scene: &'a Scene,
    points: &'a ShadingPoints,
    env: &'a [EnvFrame],
    reference: &'a Reference,
    seeds: u32,
) -> Evaluation<'a> {
    Evaluation {
        points,
        bvh: scene.bvh(),
        frames: env,
        distributions: evaluation::distributions(env, SamplerKind::Alias, false),
        reference,
        seeds,
        base: EstimatorConfig::default(),
        clock: Clock::Wall,
        gpu: None,
        display: DisplayTransform::default(),
        flip_frames: Vec::new(),
        error_map_frame: None,
        extra_distributions: Vec::new(),
    }
}

fn mis(spp: u32) -> (MethodSpec, Knob) {
    let spec = MethodSpec::parse("mis").unwrap();
    let knob = spec.knob(Budget::EqualRays, spp, spp);
    (spec, knob)
}

#[test]
fn noise_correction_recovers_the_error_against_a_far_better_reference() {
    // MIS at 16 spp against a 32-spp reference, whose own variance is half the render's: the
    // raw MSE is about 1.5 times the MSE against the truth. Against a 4096-spp reference
    // (variance 1/256 of the render's, itself corrected) the MSE is the truth's within 0.5%.
    // The corrected MSE against the 32-spp reference must agree with it; the raw one must not.
    // Under a uniform sky (no sun, so the squared errors are not heavy-tailed and one
    // reference's realised error is close to its expectation), the sphere shadowing the plane.
    let (scene, points, _) = setup(32, 1);
    let env: Vec<EnvFrame> = (0..3)
        .map(|k| {
            let mut f = EnvFrame::constant(64, 32, Vec3::new(0.8, 1.0, 1.2));
            f.number = k;
            f
        })
        .collect();
    let coarse = reference(&scene, &points, &env, 32);
    let fine = reference(&scene, &points, &env, 4096);
    let (spec, knob) = mis(16);
    let against_coarse = evaluation(&scene, &points, &env, &coarse, 8)
        .run(&spec, knob, Budget::EqualRays)
        .unwrap();
    let against_fine = evaluation(&scene, &points, &env, &fine, 8)
        .run(&spec, knob, Budget::EqualRays)
        .unwrap();
    let truth = against_fine.rmse.powi(2);
    let corrected = against_coarse.rmse.powi(2) / truth;
    let raw = against_coarse.rmse_raw.powi(2) / truth;
    eprintln!(
        "MSE over the truth's: corrected {corrected:.3}, raw {raw:.3}; tRMSE² corrected {:.3}, raw {:.3}",
        (against_coarse.trmse / against_fine.trmse).powi(2),
        (against_coarse.trmse_raw / against_fine.trmse).powi(2)
    );
    assert!(
        (corrected - 1.0).abs() < 0.06,
        "corrected MSE ratio {corrected}"
    );
    assert!(
        raw > 1.3,
        "raw MSE ratio {raw}: the reference's noise should show"
    );
    let t = (against_coarse.trmse / against_fine.trmse).powi(2);
    assert!((t - 1.0).abs() < 0.08, "corrected tRMSE² ratio {t}");
    assert!((against_coarse.trmse_raw / against_fine.trmse).powi(2) > 1.3);
    // relMSE is not corrected (its weights follow the noisy reference): it stays well above.
    assert!(against_coarse.rel_mse > 1.5 * against_fine.rel_mse);
    assert!(coarse.noise_rmse() > 10.0 * fine.noise_rmse());
}

#[test]
fn outliers_of_the_reference_are_none_and_of_a_half_dark_image_its_dark_share() {
    let (scene, points, env) = setup(32, 1);
    let r = reference(&scene, &points, &env, 64);
    let image = &r.images()[0];
    let geometry = evaluation::geometry_mask(&points);
    let o = metrics::outliers(image, image, &geometry).unwrap();
    assert_eq!((o.share, o.p99_rel_error), (0.0, 0.0));
    // The left half at 40%: every counted geometry pixel there is an outlier, none elsewhere.
    let w = points.width() as usize;
    let left = |k: usize| k % w < w / 2;
    let dark: Vec<Vec3> = image
        .iter()
        .enumerate()
        .map(|(k, &p)| if left(k) { 0.4 * p } else { p })
        .collect();
    let o = metrics::outliers(&dark, image, &geometry).unwrap();
    let floor = metrics::BLACK_FRACTION
        * (0..image.len())
            .filter(|&k| geometry[k])
            .map(|k| metrics::luminance(image[k]))
            .sum::<f64>()
        / geometry.iter().filter(|g| **g).count() as f64;
    let counted: Vec<usize> = (0..image.len())
        .filter(|&k| geometry[k] && metrics::luminance(image[k]) > floor)
        .collect();
    let expected = counted.iter().filter(|&&k| left(k)).count() as f64 / counted.len() as f64;
    assert!(expected > 0.2 && expected < 0.8, "{expected}");
    assert!(
        (o.share - expected).abs() < 1e-12,
        "{} vs {expected}",
        o.share
    );
    assert_eq!(o.pixels, counted.len());
    // More than 1% of the pixels are off by 60%: the 99th percentile is that error.
    assert!((o.p99_rel_error - 0.6).abs() < 1e-5, "{}", o.p99_rel_error);
}

#[test]
fn bias_by_shadowing_is_nil_for_an_unbiased_render_and_seen_for_a_biased_one() {
    // 32 independent MIS renders at 128 spp (fresh seeds) against a 4096-spp reference:
    // unbiased, so every bin's relative bias is within 4 standard errors (the seeds' and the
    // reference half's together) of 0. The smallest bias this detects is 4 × that stderr:
    // about 0.5% in the penumbra and 0.2% in the open here (the umbra, 0.02% of the light, is
    // only checked for being there). The sphere's shadow gives every bin light.
    let (scene, points, env) = setup(32, 2);
    let r = reference(&scene, &points, &env, 4096);
    let (spec, knob) = mis(128);
    let row = evaluation(&scene, &points, &env, &r, 32)
        .run(&spec, knob, Budget::EqualRays)
        .unwrap();
    for b in ShadowBin::ALL {
        let x = row.shadow.get(b);
        eprintln!(
            "{}: bias {:+.3e} ± {:.1e} (seeds) ± {:.1e} (reference), {:.2}% of the light",
            b.name(),
            x.bias,
            x.stderr,
            x.reference_stderr,
            100.0 * x.light
        );
        assert!(x.light > 0.0, "{}: no light", b.name());
        assert!(x.stderr > 0.0 && x.reference_stderr > 0.0, "{}", b.name());
        assert!(
            x.bias.abs() < 4.0 * x.total_stderr(),
            "{}: {}",
            b.name(),
            x.bias
        );
    }
    let total: f64 = ShadowBin::ALL
        .iter()
        .map(|b| row.shadow.get(*b).light)
        .sum();
    assert!((total - 1.0).abs() < 1e-9);
    // A render 10% too dark is 10% too dark in every bin.
    let geometry = evaluation::geometry_mask(&points);
    let bins = metrics::shadow_bins(&r.half_a()[0], &r.unshadowed()[0], &geometry);
    let dark: Vec<Vec3> = r.half_b()[0].iter().map(|&p| 0.9 * p).collect();
    for (err, light) in metrics::bin_sums(&dark, &r.half_b()[0], &bins) {
        assert!((err / light + 0.1).abs() < 1e-5, "{}", err / light);
    }
    // The unshadowed reference is the shadowed one's upper bound, and above it in the umbra.
    let lum = |i: &[Vec3]| i.iter().map(|p| metrics::luminance(*p)).sum::<f64>();
    assert!(lum(&r.unshadowed()[0]) > lum(&r.half_a()[0]));
}

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("fixtures/flip")
        .join(name)
}

fn png(name: &str) -> (Vec<u8>, u32, u32) {
    let img = image::open(fixture(name)).unwrap().into_rgb8();
    let (w, h) = img.dimensions();
    (img.into_raw(), w, h)
}

#[test]
fn flip_agrees_with_the_reference_implementation() {
    // The expected figures are those of NVIDIA's reference implementation, flip-evaluator 1.7
    // (`pip install flip-evaluator==1.7`), for the pair in fixtures/flip (its README says how
    // it was rendered), computed once with, in fixtures/flip:
    //
    //     flip -r reference.png -t test.png -ppd 67 -v 2
    //       Mean: 0.189314
    //     flip -r reference.exr -t test.exr -ppd 67 -v 2
    //       Start exposure: -3.2308, Stop exposure: 0.3448, Number of exposures: 4
    //       Mean: 0.215457
    //
    // (-ppd 67: nv-flip's default, flip-evaluator's is 67.02.) LDR-FLIP runs the same C++;
    // HDR-FLIP here quantises each exposure to 8 bits where the reference compares floats.
    let (reference, w, h) = png("reference.png");
    let (test, _, _) = png("test.png");
    let ldr = flip::mean(&flip::ldr_flip(&reference, &test, w, h));
    assert!((ldr - 0.189314).abs() < 1e-3, "LDR-FLIP {ldr}");

    let reference = read_exr(fixture("reference.exr")).unwrap().into_texels();
    let test = read_exr(fixture("test.exr")).unwrap().into_texels();
    // The PNGs are the EXRs as `--png` writes them: evaluate's LDR-FLIP sees what a user does.
    let display = DisplayTransform::default();
    assert_eq!(display.to_srgb8_image(&reference), png("reference.png").0);
    assert_eq!(display.to_srgb8_image(&test), png("test.png").0);

    let (start, stop, count) = flip::hdr_flip_exposures(&reference);
    assert!((start + 3.2308).abs() < 1e-3, "start {start}");
    assert!((stop - 0.3448).abs() < 1e-3, "stop {stop}");
    assert_eq!(count, 4);
    let hdr = flip::mean(&flip::hdr_flip(&reference, &test, w, h));
    eprintln!("LDR-FLIP {ldr:.6} (reference 0.189314), HDR-FLIP {hdr:.6} (reference 0.215457)");
    assert!((hdr - 0.215457).abs() < 1e-3, "HDR-FLIP {hdr}");
    // HDR-FLIP is at least LDR-FLIP at any one of its exposures, and the magma map is RGB.
    assert!(hdr >= ldr - 0.05);
    assert_eq!(
        flip::magma(
            &flip::ldr_flip(&reference_srgb(&reference), &reference_srgb(&test), w, h),
            w,
            h
        )
        .len(),
        (w * h * 3) as usize
    );
}

fn reference_srgb(pixels: &[Vec3]) -> Vec<u8> {
    DisplayTransform::default().to_srgb8_image(pixels)
}
