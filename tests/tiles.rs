//! Tiles: regions of the image rendered on their own, each with its own temporal state, put
//! back together bit for bit the whole image's render for every method (restir's spatial reuse
//! stops at a tile's edge: identical beyond the reach of its reuse, different within it); and
//! `dynibl render --tile` / `dynibl assemble` end to end, with the errors of tiles that do not
//! fit together.

mod common;

use common::config;
use dynibl::estimator::{self, EstimatorConfig, FrameInput, Method, ShadingPoints};
use dynibl::frame::{EnvFrame, luminance};
use dynibl::io::exr::{Compression, SampleKind, exr_info};
use dynibl::sampling::env::EnvDistribution;
use dynibl::scene::{LoadOptions, Scene};
use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};
use dynibl::tile::Region;
use glam::Vec3;
use std::path::Path;
use std::process::{Command, Output};

const FRAMES: usize = 6;

fn scene(width: u32, height: u32) -> Scene {
    Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some((width, height)),
            ..Default::default()
        },
    )
    .expect("built-in scene")
}

fn sky() -> Vec<(EnvFrame, EnvDistribution)> {
    let sky = SyntheticSource::new(SyntheticConfig {
        width: 64,
        height: 32,
        frames: FRAMES,
        ..Default::default()
    })
    .expect("synthetic sky");
    (0..FRAMES)
        .map(|t| {
            let env = sky.frame_at(t as i64);
            let dist = EnvDistribution::new(&env);
            (env, dist)
        })
        .collect()
}

/// Every frame of `points` rendered by a fresh estimator, in sequence (through `submit` and
/// `drain`, so that the smoother's frames are its smoothed ones).
fn render(
    method: Method,
    cfg: EstimatorConfig,
    scene: &Scene,
    points: &ShadingPoints,
    frames: &[(EnvFrame, EnvDistribution)],
) -> Vec<Vec<Vec3>> {
    let mut e = estimator::estimator(method, cfg);
    let mut out = Vec::new();
    for (t, (env, distribution)) in frames.iter().enumerate() {
        let input = FrameInput {
            env,
            distribution,
            position: t as u32,
        };
        out.extend(e.submit(points, scene.bvh(), &input));
    }
    out.extend(e.drain(points, scene.bvh()));
    assert_eq!(out.len(), frames.len(), "{method:?}: frames out");
    out.into_iter()
        .map(|(frame, _)| {
            assert_eq!(
                (frame.width, frame.height),
                (points.width(), points.height())
            );
            frame.pixels
        })
        .collect()
}

/// The frames of each region pasted into whole images.
fn tiled(
    method: Method,
    cfg: EstimatorConfig,
    scene: &Scene,
    per_pixel: u32,
    regions: &[Region],
    frames: &[(EnvFrame, EnvDistribution)],
) -> Vec<Vec<Vec3>> {
    let (w, h) = (scene.camera().width() as usize, scene.camera().height());
    let mut whole = vec![vec![Vec3::NAN; w * h as usize]; frames.len()];
    for &r in regions {
        let points = ShadingPoints::build_region(scene, per_pixel, r).expect("a region");
        for (t, part) in render(method, cfg, scene, &points, frames)
            .iter()
            .enumerate()
        {
            for (row, src) in part.chunks(r.width() as usize).enumerate() {
                let start = (r.y0 as usize + row) * w + r.x0 as usize;
                whole[t][start..start + src.len()].copy_from_slice(src);
            }
        }
    }
    whole
}

fn bits(v: Vec3) -> [u32; 3] {
    v.to_array().map(f32::to_bits)
}

/// Rows of three bands and a 2×2 grid of rectangles with an odd column split.
fn partitions(w: u32, h: u32) -> Vec<Vec<Region>> {
    let bands = (0..3).map(|i| Region::tile(i, 3, w, h).unwrap()).collect();
    let (xs, ys) = (17, 13);
    let grid = vec![
        Region {
            x0: 0,
            y0: 0,
            x1: xs,
            y1: ys,
        },
        Region {
            x0: xs,
            y0: 0,
            x1: w,
            y1: ys,
        },
        Region {
            x0: 0,
            y0: ys,
            x1: xs,
            y1: h,
        },
        Region {
            x0: xs,
            y0: ys,
            x1: w,
            y1: h,
        },
    ];
    vec![bands, grid]
}

/// A region traces exactly the whole image's points for its pixels, and keys them by their
/// index in the whole image.
#[test]
fn a_region_has_the_whole_images_points_and_keys() {
    let scene = scene(40, 30);
    let whole = ShadingPoints::build(&scene, 3);
    let r = Region {
        x0: 5,
        y0: 7,
        x1: 23,
        y1: 19,
    };
    let part = ShadingPoints::build_region(&scene, 3, r).unwrap();
    assert_eq!((part.width(), part.height()), (18, 12));
    assert_eq!(part.image_size(), (40, 30));
    for (i, p) in part.points().iter().enumerate() {
        let key = part.key(i);
        assert_eq!(part.index_of_key(key), Some(i));
        assert_eq!(
            format!("{p:?}"),
            format!("{:?}", whole.points()[key as usize])
        );
    }
    assert_eq!(part.index_of_key(0), None);
    for i in [0, 77, whole.points().len() - 1] {
        assert_eq!(whole.key(i), i as u32);
    }
    assert!(ShadingPoints::build_region(&scene, 1, Region::full(41, 30)).is_err());
}

/// Every method but restir's spatial reuse (the smoother over the whole sequence and with a
/// window of 2 included): tiles (bands and a grid, two shading points per
/// pixel) put together are the whole image's render, every bit of every frame. Filled with NaN
/// first, so a pixel no tile wrote fails too.
#[test]
fn tiles_are_bit_identical_to_the_whole_image_for_every_method() {
    let scene = scene(40, 30);
    let frames = sky();
    let whole_points = ShadingPoints::build(&scene, 2);
    let smoother = |window| {
        let mut cfg = config(4, 16, 5);
        cfg.smoother.window = window;
        cfg
    };
    let mut temporal_only = config(3, 12, 5);
    temporal_only.restir.spatial_neighbours = 0;
    let methods = [
        ("env", config(3, 12, 5)),
        ("brdf", config(3, 12, 5)),
        ("mis", config(3, 12, 5)),
        ("bir", config(3, 12, 5)),
        ("bir-env", config(3, 12, 5)),
        ("bir-brdf", config(3, 12, 5)),
        ("pf", config(4, 16, 5)),
        ("restir", temporal_only),
        ("restir-unbiased", temporal_only),
        ("smoother", smoother(None)),
        ("smoother", smoother(Some(2))),
    ];
    for (name, cfg) in methods {
        let method: Method = name.parse().unwrap();
        let whole = render(method, cfg, &scene, &whole_points, &frames);
        if method == Method::Smoother {
            // The smoothed frames are not the filter's: the comparison would hold for a
            // smoother that did nothing.
            let filter = render(Method::ParticleFilter, cfg, &scene, &whole_points, &frames);
            assert!(whole.iter().zip(&filter).skip(1).any(|(a, b)| a != b));
        }
        for regions in partitions(40, 30) {
            let parts = tiled(method, cfg, &scene, 2, &regions, &frames);
            for (t, (a, b)) in parts.iter().zip(&whole).enumerate() {
                if let Some(i) = (0..a.len()).find(|&i| bits(a[i]) != bits(b[i])) {
                    panic!(
                        "{name}, {} regions, frame {t}: pixel ({}, {}) is {} tiled, {} whole",
                        regions.len(),
                        i % 40,
                        i / 40,
                        a[i],
                        b[i]
                    );
                }
            }
        }
    }
}

/// restir with spatial reuse (the defaults: 3 neighbours within 3 pixels) stops at a tile's
/// edge. A pixel whose reuse cannot reach across an inner edge — more than `(t + 1) · 3` rows
/// from it at frame `t`, as reservoirs carry reuse forward — is bit for bit the whole image's;
/// pixels near an edge differ.
///
/// For the unbiased variant the difference is noise: over 12 seeds, the mean luminance
/// difference in the rows within reach of the edge (one number per seed, so the seeds are
/// independent) is within 4 standard errors of 0, which detects a relative bias of those rows
/// of about 1.5% (4 × the 0.37% standard error measured). The biased variant's bias depends on
/// how many neighbours a point combines, so fewer near an edge may shift it: its difference is
/// measured and printed (−0.43% ± 0.22% when written), not bounded.
#[test]
fn restir_spatial_reuse_stops_at_the_tile_edge() {
    let (w, h) = (48, 48);
    let scene = scene(w, h);
    let frames = sky();
    let points = ShadingPoints::build(&scene, 1);
    let bands: Vec<Region> = (0..2).map(|i| Region::tile(i, 2, w, h).unwrap()).collect();
    let edge = bands[0].y1;
    for name in ["restir-unbiased", "restir"] {
        let method: Method = name.parse().unwrap();
        let (mut per_seed, mut level) = (Vec::new(), 0f64);
        for seed in 0..12 {
            let cfg = config(2, 8, seed);
            let reach = cfg.restir.spatial_radius.ceil() as u32;
            assert!(cfg.restir.spatial_neighbours > 0);
            let whole = render(method, cfg, &scene, &points, &frames);
            let parts = tiled(method, cfg, &scene, 1, &bands, &frames);
            let (mut near_differ, mut far_same) = (0usize, 0usize);
            let (mut diff, mut sum, mut n) = (0f64, 0f64, 0f64);
            for t in 0..FRAMES {
                let band = (t as u32 + 1) * reach;
                for y in 0..h {
                    let far = y + band < edge || y >= edge + band;
                    for x in 0..w {
                        let i = (y * w + x) as usize;
                        let (a, b) = (parts[t][i], whole[t][i]);
                        if far {
                            assert_eq!(bits(a), bits(b), "{name} frame {t} pixel ({x}, {y})");
                            far_same += 1;
                        } else {
                            near_differ += usize::from(bits(a) != bits(b));
                            if y + reach >= edge && y < edge + reach {
                                diff += f64::from(luminance(a) - luminance(b));
                                sum += f64::from(luminance(b));
                                n += 1.0;
                            }
                        }
                    }
                }
            }
            assert!(far_same > 0);
            assert!(near_differ > 0, "{name}: no pixel near the edge differs");
            per_seed.push(diff / n);
            level += sum / n;
        }
        let k = per_seed.len() as f64;
        let mean = per_seed.iter().sum::<f64>() / k;
        let var = per_seed.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (k - 1.0);
        let se = (var / k).sqrt();
        level /= k;
        println!(
            "{name}: tiled − whole near the edge {mean:.5} ± {se:.5} ({:.2}% ± {:.2}% of {level:.4})",
            100.0 * mean / level,
            100.0 * se / level
        );
        if name == "restir-unbiased" {
            assert!(
                mean.abs() < 4.0 * se,
                "{name}: tiled − whole near the edge is {mean} ± {se} (level {level})"
            );
        }
    }
}

fn dynibl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dynibl"))
        .args(args)
        .output()
        .expect("the dynibl binary runs")
}

fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "dynibl failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn err(out: &Output) -> String {
    assert!(
        !out.status.success(),
        "dynibl succeeded where it should not"
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn path(dir: &Path, rel: &str) -> String {
    dir.join(rel).to_str().unwrap().to_owned()
}

/// `render --tile` × 3 and `assemble` give the whole render's frames bit for bit (checked with
/// `compare --exact`, which is itself seen to fail on different images); tiles that are
/// missing, missing a frame, overlapping or rendered differently are refused by name.
#[test]
fn render_tiles_and_assemble_from_the_command_line() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let common = "render --size 40x30 --frame-count 4 --env-size 64x32 --method pf --spp 4 \
                  --pixel-samples 2 --half --compression piz";
    let common: Vec<&str> = common.split_whitespace().collect();
    let run = |extra: &[&str], out: &str| {
        let mut args: Vec<&str> = common.clone();
        args.extend_from_slice(extra);
        args.extend_from_slice(&["-o", out]);
        dynibl(&args)
    };
    ok(&run(&[], &path(d, "whole/f.%04d.exr")));
    let tiles: Vec<String> = (0..3)
        .map(|i| path(d, &format!("t{i}/f.%04d.exr")))
        .collect();
    for (i, t) in tiles.iter().enumerate() {
        ok(&run(&["--tile", &format!("{i}/3")], t));
    }
    let assemble = |tiles: &[&str], out: &str| {
        let mut args = vec!["assemble", "-o", out];
        args.extend_from_slice(tiles);
        dynibl(&args)
    };
    let t: Vec<&str> = tiles.iter().map(String::as_str).collect();
    let out = assemble(&t, &path(d, "asm/f.%04d.exr"));
    assert!(String::from_utf8_lossy(&out.stderr).contains("assembled 4 frames of 40x30"));
    ok(&out);
    let same = ok(&dynibl(&[
        "compare",
        "--exact",
        &path(d, "asm/f.%04d.exr"),
        &path(d, "whole/f.%04d.exr"),
    ]));
    assert!(
        same.contains("bit-identical: every pixel of 4 frames"),
        "{same}"
    );
    // The whole frames keep the tiles' encoding and attributes, with the whole image as region.
    let info = exr_info(d.join("asm/f.0003.exr")).unwrap();
    assert_eq!(info.compression, Some(Compression::Piz));
    assert!(info.channels.iter().all(|c| c.sample == SampleKind::Half));
    let attr = |name: &str| {
        let a = info.attributes.iter().find(|(n, _)| n == name);
        a.map(|(_, v)| v.clone())
    };
    assert_eq!(attr("dynibl.region").as_deref(), Some("0,0,40,30"));
    assert_eq!(attr("dynibl.imageSize").as_deref(), Some("40x30"));
    assert_eq!(attr("dynibl.method").as_deref(), Some("pf"));

    // A whole render with another seed is not bit-identical.
    ok(&run(&["--seed", "1"], &path(d, "other/f.%04d.exr")));
    let e = err(&dynibl(&[
        "compare",
        "--exact",
        &path(d, "other/f.%04d.exr"),
        &path(d, "whole/f.%04d.exr"),
    ]));
    assert!(e.contains("not bit-identical"), "{e}");

    // A tile left out: a gap, named by a pixel.
    let e = err(&assemble(&t[..2], &path(d, "gap/f.%04d.exr")));
    assert!(
        e.contains("a tile is missing") && e.contains("pixel (0, 20)"),
        "{e}"
    );
    // A tile twice: an overlap, naming both.
    let e = err(&assemble(
        &[t[0], t[1], t[2], t[1]],
        &path(d, "twice/f.%04d.exr"),
    ));
    assert!(e.contains("overlap"), "{e}");
    // A tile with another seed: the attribute and both files are named.
    let seed2 = path(d, "s/f.%04d.exr");
    ok(&run(&["--tile", "1/3", "--seed", "2"], &seed2));
    let e = err(&assemble(
        &[t[0], &seed2, t[2]],
        &path(d, "seed/f.%04d.exr"),
    ));
    assert!(e.contains("dynibl.seed is `2` here and `0` there"), "{e}");
    // A tile missing a frame.
    std::fs::remove_file(d.join("t2/f.0002.exr")).unwrap();
    let e = err(&assemble(&t, &path(d, "lost/f.%04d.exr")));
    assert!(
        e.contains("lacks 1 frame(s)") && e.contains("t2/f.0002.exr"),
        "{e}"
    );
    // Frames that are not tiles (an environment sequence).
    let env = path(d, "env/e.%04d.exr");
    ok(&dynibl(&[
        "synth", "-o", &env, "--frames", "0-3", "--size", "40x30",
    ]));
    let e = err(&assemble(&[&env], &path(d, "env-asm/f.%04d.exr")));
    assert!(e.contains("no dynibl.region attribute"), "{e}");

    // Bad tiles on the command line.
    let e = err(&run(&["--tile", "3/3"], &path(d, "bad/f.%04d.exr")));
    assert!(e.contains("0 ≤ I < N"), "{e}");
    let e = err(&run(&["--region", "0,0,41,10"], &path(d, "bad/f.%04d.exr")));
    assert!(e.contains("reaches outside the 40x30 image"), "{e}");
    let e = err(&run(
        &["--tile", "0/2", "--device", "gpu"],
        &path(d, "bad/f.%04d.exr"),
    ));
    assert!(e.contains("whole images only"), "{e}");
}
