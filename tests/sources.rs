//! Environment sources and the filter stage: sequence patterns and frame ranges, sequence
//! discovery, bad input (each error's variant and that its message names the file), the
//! synthetic sky's determinism and content, the animated image's rotation and exposure, and
//! the filter's sanitising, smoothing and integral-preserving downsampling.

use std::path::{Path, PathBuf};

use dynibl::Error;
use dynibl::filter::{FilterConfig, FrameFilter, downsample_area};
use dynibl::frame::{EnvFrame, luminance};
use dynibl::io::exr::{Compression, ExrWriteOptions, Precision, read_exr, write_exr};
use dynibl::io::hdr::write_hdr;
use dynibl::io::read_image;
use dynibl::sampling::latlong::{rotate_y, row_solid_angle, uv_to_direction};
use dynibl::sampling::rng::SampleRng;
use dynibl::source::animated::{AnimatedImage, AnimationConfig, rotate_about_y};
use dynibl::source::exr_sequence::ExrSequence;
use dynibl::source::pattern::{FrameRange, SequencePattern};
use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};
use dynibl::source::{EnvSource, SourceOptions, open};
use glam::{DVec3, Vec2, Vec3};

/// `∫ L dω` per channel under the piecewise-constant texel model.
fn integral(frame: &EnvFrame) -> DVec3 {
    let (w, h) = (frame.width(), frame.height());
    (0..h)
        .map(|j| {
            let texel_solid_angle = row_solid_angle(j, h) as f64 / w as f64;
            frame.row(j).iter().map(|t| t.as_dvec3()).sum::<DVec3>() * texel_solid_angle
        })
        .sum()
}

fn power(frame: &EnvFrame) -> f64 {
    let i = integral(frame);
    0.2126 * i.x + 0.7152 * i.y + 0.0722 * i.z
}

fn small_sky(seed: u32) -> SyntheticConfig {
    SyntheticConfig {
        width: 128,
        height: 64,
        seed,
        ..Default::default()
    }
}

fn write_frame(path: &Path, frame: &EnvFrame) {
    write_exr(path, frame, &ExrWriteOptions::default()).unwrap();
}

fn assert_names(e: &Error, path: &Path) {
    let name = path.file_name().unwrap().to_string_lossy().into_owned();
    assert!(e.to_string().contains(&name), "`{e}` does not name {name}");
}

// ---------------------------------------------------------------------------------------------
// Patterns and frame ranges

#[test]
fn patterns_parse_format_and_match() {
    for (pattern, seven) in [
        ("env.%04d.exr", "env.0007.exr"),
        ("env.####.exr", "env.0007.exr"),
        ("env.%d.exr", "env.7.exr"),
        ("shots/a/env_##.hdr", "shots/a/env_07.hdr"),
        ("/abs/%06d.exr", "/abs/000007.exr"),
    ] {
        let p = SequencePattern::parse(pattern).unwrap();
        assert_eq!(p.path(7), PathBuf::from(seven), "{pattern}");
        assert!(SequencePattern::looks_like_pattern(pattern));
    }
    let p = SequencePattern::parse("env.%04d.exr").unwrap();
    assert_eq!(p.frame_of("env.1001.exr"), Some(1001));
    assert_eq!(p.frame_of("env.10001.exr"), Some(10001));
    assert_eq!(p.frame_of("env.01001.exr"), None);
    assert_eq!(p.frame_of("env.101.exr"), None);
    assert_eq!(p.frame_of("env.1001.exr.bak"), None);
    let unpadded = SequencePattern::parse("env.%d.exr").unwrap();
    assert_eq!(unpadded.frame_of("env.0.exr"), Some(0));
    assert_eq!(unpadded.frame_of("env.07.exr"), None);
    assert!(!SequencePattern::looks_like_pattern("sky.exr"));
    assert!(!SequencePattern::looks_like_pattern("100%.exr"));

    for bad in [
        "env.exr",
        "env.%04d.%04d.exr",
        "env.####.%d.exr",
        "env.%4d.exr",
        "env.%x.exr",
        "shot%02d/env.exr",
    ] {
        let e = SequencePattern::parse(bad).unwrap_err();
        assert!(matches!(e, Error::Pattern { .. }), "{bad}: {e}");
        assert!(e.to_string().contains(bad), "{e}");
    }
}

#[test]
fn frame_ranges_parse_in_oiiotool_syntax() {
    let cases: [(&str, Vec<i64>); 9] = [
        ("7", vec![7]),
        ("1-5", vec![1, 2, 3, 4, 5]),
        ("1-10x3", vec![1, 4, 7, 10]),
        ("1-9x3", vec![1, 4, 7]),
        ("3,4,10-12", vec![3, 4, 10, 11, 12]),
        ("1-10y3", vec![2, 3, 5, 6, 8, 9]),
        ("10-1x-3", vec![10, 7, 4, 1]),
        (" 1-3 , 1001 ", vec![1, 2, 3, 1001]),
        ("5-5x2", vec![5]),
    ];
    for (spec, frames) in cases {
        let r: FrameRange = spec.parse().unwrap();
        assert_eq!(r.to_vec(), frames, "{spec}");
        assert_eq!(r.len(), frames.len(), "{spec}");
        assert_eq!(r.first(), frames[0]);
        assert_eq!(r.as_str(), spec);
    }
    assert_eq!(
        FrameRange::first_n(1001, 3).unwrap().to_vec(),
        vec![1001, 1002, 1003]
    );
    assert_eq!(FrameRange::new(0, 8, 4).unwrap().to_vec(), vec![0, 4, 8]);

    for bad in [
        "",
        " ",
        "1,,2",
        "1,",
        "5-1",
        "1-10x0",
        "abc",
        "1-",
        "-3",
        "1-10x",
        "1.5",
        "1-10x-1",
        "10-1x2",
        "7x2",
        "99999999999999999999",
        "0-100000000000",
        "1-2-3",
    ] {
        let e = bad.parse::<FrameRange>().unwrap_err();
        assert!(matches!(e, Error::FrameRange { .. }), "`{bad}`: {e}");
        assert!(e.to_string().contains(&format!("`{bad}`")), "{e}");
    }
    assert!(matches!(
        FrameRange::first_n(0, 0),
        Err(Error::FrameRange { .. })
    ));
}

// ---------------------------------------------------------------------------------------------
// Sequences

#[test]
fn discovers_a_sequence_starting_at_1001() {
    let dir = tempfile::tempdir().unwrap();
    for n in 1001..=1005 {
        write_frame(
            &dir.path().join(format!("env.{n:04}.exr")),
            &EnvFrame::constant(8, 4, Vec3::splat(n as f32)),
        );
    }
    // Distractors that must not be taken for frames.
    for name in [
        "env.0999.tmp",
        "env.1001.exr.bak",
        "env.01002.exr",
        "other.1001.exr",
        "env.abcd.exr",
    ] {
        std::fs::write(dir.path().join(name), b"x").unwrap();
    }
    std::fs::create_dir(dir.path().join("env.1006.exr")).unwrap();
    let pattern = format!("{}/env.%04d.exr", dir.path().display());
    assert_eq!(
        SequencePattern::parse(&pattern)
            .unwrap()
            .discover()
            .unwrap(),
        vec![1001, 1002, 1003, 1004, 1005]
    );

    let opts = SourceOptions {
        frame_rate: 24.0,
        ..Default::default()
    };
    let mut source = open(&pattern, &opts).unwrap();
    assert_eq!(source.size(), Some((8, 4)));
    assert_eq!(source.len_hint(), Some(5));
    assert!(source.describe().contains("1001"), "{}", source.describe());
    let mut seen = Vec::new();
    while let Some(frame) = source.next_frame().unwrap() {
        assert_eq!(frame.texel(0, 0), Vec3::splat(frame.number as f32));
        assert!((frame.time - (frame.number - 1001) as f64 / 24.0).abs() < 1e-12);
        seen.push(frame.number);
    }
    assert_eq!(seen, vec![1001, 1002, 1003, 1004, 1005]);
    assert_eq!(source.len_hint(), Some(0));

    // A range picks frames (the hash form of the same pattern works too).
    let hashes = format!("{}/env.####.exr", dir.path().display());
    let seq = ExrSequence::open(&hashes, Some("1005-1001x-2".parse().unwrap()), 30.0).unwrap();
    let frames: Vec<i64> = seq.into_frames().map(|f| f.unwrap().number).collect();
    assert_eq!(frames, vec![1005, 1003, 1001]);

    // No matching file at all.
    let e = SequencePattern::parse(&format!("{}/none.%04d.exr", dir.path().display()))
        .unwrap()
        .discover()
        .unwrap_err();
    assert!(matches!(e, Error::Pattern { .. }), "{e}");
}

#[test]
fn a_missing_frame_in_the_range_is_reported_before_the_first_frame() {
    let dir = tempfile::tempdir().unwrap();
    for n in [1001, 1002, 1003, 1005, 1006] {
        write_frame(
            &dir.path().join(format!("env.{n}.exr")),
            &EnvFrame::constant(8, 4, Vec3::ONE),
        );
    }
    let pattern = format!("{}/env.%04d.exr", dir.path().display());
    let e = ExrSequence::open(&pattern, Some("1001-1006".parse().unwrap()), 30.0).unwrap_err();
    match &e {
        Error::MissingFrame { path, frame } => {
            assert_eq!(*frame, 1004);
            assert_eq!(path, &dir.path().join("env.1004.exr"));
        }
        other => panic!("expected MissingFrame, got {other}"),
    }
    assert_names(&e, &dir.path().join("env.1004.exr"));
    assert!(e.to_string().contains("1004"));
    // Without a range the gap is an error naming the missing frame.
    let e = ExrSequence::open(&pattern, None, 30.0).unwrap_err();
    assert!(matches!(e, Error::SequenceGap { missing: 1004, .. }), "{e}");
}

#[test]
fn a_size_change_mid_sequence_is_a_size_mismatch() {
    let dir = tempfile::tempdir().unwrap();
    for n in 1..=3 {
        let size = if n == 3 { (16, 8) } else { (8, 4) };
        write_frame(
            &dir.path().join(format!("f{n}.exr")),
            &EnvFrame::constant(size.0, size.1, Vec3::ONE),
        );
    }
    let mut seq =
        ExrSequence::open(&format!("{}/f%d.exr", dir.path().display()), None, 30.0).unwrap();
    assert!(seq.next_frame().unwrap().is_some());
    assert!(seq.next_frame().unwrap().is_some());
    let e = seq.next_frame().unwrap_err();
    match &e {
        Error::SizeMismatch {
            frame,
            expected,
            actual,
            ..
        } => {
            assert_eq!((*frame, *expected, *actual), (3, (8, 4), (16, 8)));
        }
        other => panic!("expected SizeMismatch, got {other}"),
    }
    assert_names(&e, &dir.path().join("f3.exr"));
    assert!(seq.next_frame().unwrap().is_none());
}

/// A valid float EXR of a textured frame, as bytes.
fn exr_bytes(dir: &Path, compression: Compression) -> Vec<u8> {
    let path = dir.join(format!("valid-{compression}.exr"));
    let frame = SyntheticSource::new(SyntheticConfig {
        width: 64,
        height: 32,
        ..Default::default()
    })
    .unwrap()
    .frame_at(3);
    write_exr(
        &path,
        &frame,
        &ExrWriteOptions {
            compression,
            precision: Precision::Half,
            attributes: Vec::new(),
        },
    )
    .unwrap();
    std::fs::read(&path).unwrap()
}

#[test]
fn empty_truncated_and_foreign_files_are_invalid_and_named() {
    let dir = tempfile::tempdir().unwrap();
    let valid = exr_bytes(dir.path(), Compression::Piz);
    let cases: [(&str, Vec<u8>, &str); 5] = [
        ("empty.exr", Vec::new(), "empty"),
        (
            "truncated.exr",
            valid[..valid.len() / 2].to_vec(),
            "truncated",
        ),
        ("header-only.exr", valid[..40].to_vec(), ""),
        (
            "text.exr",
            b"this is not an image at all".to_vec(),
            "not an OpenEXR",
        ),
        ("three.exr", valid[..3].to_vec(), ""),
    ];
    for (name, bytes, says) in cases {
        let path = dir.path().join(name);
        std::fs::write(&path, &bytes).unwrap();
        for e in [read_exr(&path).unwrap_err(), read_image(&path).unwrap_err()] {
            assert!(matches!(e, Error::InvalidFile { .. }), "{name}: {e}");
            assert_names(&e, &path);
            assert!(e.to_string().contains(says), "{name}: {e}");
        }
    }
    // Inside a sequence the message also names the frame.
    std::fs::write(dir.path().join("seq.1.exr"), &valid).unwrap();
    std::fs::write(dir.path().join("seq.2.exr"), b"").unwrap();
    let mut seq =
        ExrSequence::open(&format!("{}/seq.%d.exr", dir.path().display()), None, 30.0).unwrap();
    assert!(seq.next_frame().unwrap().is_some());
    let e = seq.next_frame().unwrap_err();
    assert!(
        matches!(e, Error::InvalidFile { frame: Some(2), .. }),
        "{e}"
    );
    assert_names(&e, &dir.path().join("seq.2.exr"));
    assert!(e.to_string().contains("frame 2"), "{e}");
    // A file that does not exist is an Io error naming it.
    let e = read_exr(dir.path().join("absent.exr")).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e}");
    assert_names(&e, &dir.path().join("absent.exr"));
}

#[test]
fn corrupted_files_never_panic() {
    // Every truncation length on a coarse grid, and random byte corruptions: the reader
    // returns a frame or an error, never a panic (panics inside the exr crate are caught and
    // become InvalidFile). A corrupted file that still decodes must have the original size.
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("corrupt.exr");
    let mut outcomes = (0usize, 0usize);
    for (c, compression) in [
        Compression::Zip,
        Compression::Piz,
        Compression::B44,
        Compression::Dwaa,
    ]
    .into_iter()
    .enumerate()
    {
        let valid = exr_bytes(dir.path(), compression);
        for cut in (0..valid.len()).step_by(valid.len() / 23 + 1) {
            std::fs::write(&path, &valid[..cut]).unwrap();
            let e = read_exr(&path).unwrap_err();
            assert!(
                matches!(e, Error::InvalidFile { .. }),
                "{compression} cut at {cut}: {e}"
            );
        }
        for k in 0..60u32 {
            let mut bytes = valid.clone();
            let mut rng = SampleRng::new(99, c as u32, k, 0);
            for _ in 0..1 + k % 4 {
                let at = (rng.next_u32() as usize) % bytes.len();
                bytes[at] ^= 1 << (rng.next_u32() % 8);
            }
            std::fs::write(&path, &bytes).unwrap();
            match read_exr(&path) {
                Ok(frame) => {
                    assert_eq!((frame.width(), frame.height()), (64, 32));
                    outcomes.0 += 1;
                }
                Err(e) => {
                    assert_names(&e, &path);
                    outcomes.1 += 1;
                }
            }
        }
    }
    assert!(
        outcomes.1 > 0,
        "no corruption was detected at all: {outcomes:?}"
    );
}

#[test]
fn non_finite_and_negative_texels_are_counted_and_clamped() {
    let dir = tempfile::tempdir().unwrap();
    let mut frame = EnvFrame::constant(16, 8, Vec3::splat(0.5));
    let t = frame.texels_mut();
    t[0] = Vec3::new(f32::NAN, 1.0, 1.0);
    t[1] = Vec3::new(1.0, f32::INFINITY, 1.0);
    t[2] = Vec3::new(1.0, 1.0, f32::NEG_INFINITY);
    t[3] = Vec3::new(-1.0, 2.0, 3.0);
    t[4] = Vec3::new(-0.5, -0.5, -0.5);
    for n in 1..=2 {
        write_exr(
            dir.path().join(format!("nan.{n}.exr")),
            &frame,
            &ExrWriteOptions {
                compression: Compression::Zip,
                precision: Precision::Float,
                attributes: Vec::new(),
            },
        )
        .unwrap();
    }
    let seq =
        ExrSequence::open(&format!("{}/nan.%d.exr", dir.path().display()), None, 30.0).unwrap();
    let mut filter = FrameFilter::new(FilterConfig::default()).unwrap();
    for read in seq.into_frames() {
        let read = read.unwrap();
        assert!(
            read.texel(0, 0).x.is_nan(),
            "the reader keeps what the file holds"
        );
        let (clean, stats) = filter.process(read);
        assert_eq!((stats.non_finite, stats.negative), (3, 2));
        assert!(
            clean
                .texels()
                .iter()
                .all(|t| t.is_finite() && t.min_element() >= 0.0)
        );
        assert_eq!(
            &clean.texels()[..5],
            &[
                Vec3::ZERO,
                Vec3::ZERO,
                Vec3::ZERO,
                Vec3::new(0.0, 2.0, 3.0),
                Vec3::ZERO
            ]
        );
        assert!(clean.texels()[5..].iter().all(|&t| t == Vec3::splat(0.5)));
    }
}

// ---------------------------------------------------------------------------------------------
// The synthetic sky

#[test]
fn synthetic_is_deterministic_per_seed_and_differs_between_seeds() {
    let a = SyntheticSource::new(small_sky(7)).unwrap();
    let b = SyntheticSource::new(small_sky(7)).unwrap();
    let c = SyntheticSource::new(small_sky(8)).unwrap();
    for index in [0, 17, 119] {
        assert_eq!(a.frame_at(index), b.frame_at(index));
        let (fa, fc) = (a.frame_at(index), c.frame_at(index));
        let differing = fa
            .texels()
            .iter()
            .zip(fc.texels())
            .filter(|(x, y)| x != y)
            .count();
        assert!(
            differing > fa.texels().len() / 10,
            "seeds 7 and 8 differ in only {differing} texels"
        );
    }
    // Streaming yields exactly the random-access frames, with index/fps as time.
    let mut stream = SyntheticSource::new(SyntheticConfig {
        frames: 5,
        ..small_sky(7)
    })
    .unwrap();
    assert_eq!(stream.len_hint(), Some(5));
    for index in 0..5 {
        let f = stream.next_frame().unwrap().unwrap();
        assert_eq!(f, a.frame_at(index));
        assert!((f.time - index as f64 / 30.0).abs() < 1e-12);
    }
    assert!(stream.next_frame().unwrap().is_none());
    // A frame range selects frames of the same clock.
    let ranged = SyntheticSource::with_frames(small_sky(7), "40-42".parse().unwrap()).unwrap();
    assert_eq!(
        ranged.into_frames().next().unwrap().unwrap(),
        a.frame_at(40)
    );
}

#[test]
fn synthetic_config_is_validated() {
    let bad = [
        SyntheticConfig {
            width: 0,
            ..Default::default()
        },
        SyntheticConfig {
            height: 0,
            ..Default::default()
        },
        SyntheticConfig {
            frame_rate: 0.0,
            ..Default::default()
        },
        SyntheticConfig {
            frames: 0,
            ..Default::default()
        },
        SyntheticConfig {
            cloud_cover: 1.5,
            ..Default::default()
        },
        SyntheticConfig {
            sun_intensity: -1.0,
            ..Default::default()
        },
        SyntheticConfig {
            sun_radius_deg: f32::NAN,
            ..Default::default()
        },
        SyntheticConfig {
            sun_speed: f32::INFINITY,
            ..Default::default()
        },
    ];
    for cfg in bad {
        assert!(
            matches!(SyntheticSource::new(cfg.clone()), Err(Error::Config { .. })),
            "{cfg:?}"
        );
    }
    let d = SyntheticConfig::default();
    assert_eq!(
        (d.width, d.height, d.frames, d.frame_rate),
        (1024, 512, 120, 30.0)
    );
    assert!((1.0e4..=1.0e5).contains(&d.sun_intensity) && (0.5..=1.0).contains(&d.sun_radius_deg));
}

#[test]
fn the_sun_is_over_ten_thousand_times_the_sky() {
    let source = SyntheticSource::new(SyntheticConfig::default()).unwrap();
    // The frames where no cloud covers the sun's centre.
    let clear: Vec<i64> = (0..120)
        .filter(|&k| source.sun_transmittance(k as f64 / 30.0) > 0.99)
        .collect();
    assert!(
        clear.len() > 10,
        "the sun is clear in only {} frames",
        clear.len()
    );
    for &k in clear.iter().step_by(8) {
        let f = source.frame_at(k);
        let h = f.height();
        let mut sky: Vec<f32> = (0..h / 2)
            .flat_map(|j| f.row(j).iter().map(|&t| luminance(t)))
            .collect();
        sky.sort_by(f32::total_cmp);
        let median_sky = sky[sky.len() / 2];
        let brightest = sky[sky.len() - 1];
        assert!(
            brightest >= 1.0e4 * median_sky,
            "frame {k}: sun {brightest} vs sky {median_sky}"
        );
        // The brightest texel is in the sun's direction.
        let i = f
            .texels()
            .iter()
            .position(|&t| luminance(t) == brightest)
            .unwrap() as u32;
        let centre = Vec2::new((i % f.width()) as f32 + 0.5, (i / f.width()) as f32 + 0.5)
            / Vec2::new(f.width() as f32, h as f32);
        let sun = source.sun_direction(f.time);
        assert!(
            uv_to_direction(centre).dot(sun) > (1.0f32).to_radians().cos(),
            "frame {k}"
        );
    }
    // In a cloudless sky the sun's power is its luminance times its solid angle 2π(1 − cos r)
    // (the disk's rim is supersampled; 1 % tolerance, measured 0.4 % at this size).
    let clear_sky = |intensity: f32| SyntheticConfig {
        width: 512,
        height: 256,
        cloud_cover: 0.0,
        lights: false,
        sun_intensity: intensity,
        ..Default::default()
    };
    let r = SyntheticConfig::default().sun_radius_deg.to_radians() as f64;
    let expected = (3.0e4 - 1.0) * 2.0 * std::f64::consts::PI * (1.0 - r.cos());
    for k in [0, 50, 119] {
        let bright = SyntheticSource::new(clear_sky(3.0e4)).unwrap().frame_at(k);
        let dim = SyntheticSource::new(clear_sky(1.0)).unwrap().frame_at(k);
        let sun_power = power(&bright) - power(&dim);
        assert!(
            (sun_power / expected - 1.0).abs() < 0.01,
            "frame {k}: {sun_power} vs {expected}"
        );
    }
}

/// Relative change of the total power between consecutive frames of the default clip.
fn power_changes(cfg: SyntheticConfig) -> Vec<f64> {
    let source = SyntheticSource::new(cfg).unwrap();
    let powers: Vec<f64> = (0..120).map(|k| power(&source.frame_at(k))).collect();
    powers
        .windows(2)
        .map(|p| (p[1] - p[0]).abs() / p[0])
        .collect()
}

#[test]
fn clouds_and_lights_make_sudden_changes_in_the_default_clip() {
    // Mostly gradual motion with sudden jumps: the largest change between consecutive frames
    // is over 10 % of the total power and over 10 times the median change.
    let changes = power_changes(SyntheticConfig::default());
    let mut sorted = changes.clone();
    sorted.sort_by(f64::total_cmp);
    let (median, largest) = (sorted[sorted.len() / 2], sorted[sorted.len() - 1]);
    assert!(
        largest > 0.10 && largest > 10.0 * median,
        "median {median}, largest {largest}"
    );
    // Without the lights the jumps come from clouds crossing the sun: its transmittance goes
    // from clear to covered within the clip, and the power drops by over 10 % in one frame.
    let source = SyntheticSource::new(SyntheticConfig::default()).unwrap();
    let transmittance: Vec<f32> = (0..120)
        .map(|k| source.sun_transmittance(k as f64 / 30.0))
        .collect();
    assert!(transmittance.iter().any(|&t| t > 0.9) && transmittance.iter().any(|&t| t < 0.1));
    let no_lights = power_changes(SyntheticConfig {
        lights: false,
        width: 512,
        height: 256,
        ..Default::default()
    });
    let largest = no_lights.iter().copied().fold(0.0, f64::max);
    assert!(largest > 0.10, "largest cloud-driven change {largest}");
    // Every light switches at least once in the clip.
    let states: Vec<Vec<bool>> = (0..120)
        .map(|k| source.lights_on(k as f64 / 30.0))
        .collect();
    assert_eq!(states[0].len(), 3);
    for light in 0..3 {
        assert!(
            states.windows(2).any(|s| s[0][light] != s[1][light]),
            "light {light} never switches"
        );
    }
}

// ---------------------------------------------------------------------------------------------
// The animated image

fn textured(w: u32, h: u32) -> EnvFrame {
    SyntheticSource::new(SyntheticConfig {
        width: w,
        height: h,
        ..Default::default()
    })
    .unwrap()
    .frame_at(11)
}

#[test]
fn rotation_by_a_full_turn_returns_the_original() {
    let image = textured(64, 32);
    let cfg = AnimationConfig {
        rotation_deg_per_s: 90.0,
        exposure_ev: (0.0, 0.0),
        frames: FrameRange::first_n(0, 17).unwrap(),
        frame_rate: 4.0,
    };
    let animated = AnimatedImage::new(image.clone(), cfg, "test").unwrap();
    let start = animated.frame_at(0).unwrap();
    let turned = animated.frame_at(16).unwrap(); // t = 4 s: 360°
    assert_eq!(start.texels(), image.texels());
    assert_eq!(turned.texels(), image.texels());
    assert!((turned.time - 4.0).abs() < 1e-12);
    // A quarter turn is a whole number of texel columns, so it is an exact shift that looks up
    // the original at rotate_y(d, -angle).
    let quarter = animated.frame_at(4).unwrap();
    for j in 0..32u32 {
        for i in 0..64u32 {
            let d = uv_to_direction(Vec2::new((i as f32 + 0.5) / 64.0, (j as f32 + 0.5) / 32.0));
            let src = rotate_y(d, -std::f32::consts::FRAC_PI_2);
            assert_eq!(quarter.texel(i, j), image.radiance(src), "texel ({i}, {j})");
        }
    }
    assert!(animated.frame_at(17).is_none());
}

#[test]
fn fractional_rotation_preserves_each_row_integral() {
    let image = textured(64, 32);
    let rotated = rotate_about_y(&image, 0.37);
    for j in 0..32 {
        let a: DVec3 = image.row(j).iter().map(|t| t.as_dvec3()).sum();
        let b: DVec3 = rotated.row(j).iter().map(|t| t.as_dvec3()).sum();
        assert!(
            (a - b).abs().max_element() <= 1e-5 * a.abs().max_element().max(1e-3),
            "row {j}: {a} vs {b}"
        );
    }
    assert_ne!(rotated.texels(), image.texels());
}

#[test]
fn exposure_ramp_scales_by_two_to_the_ev() {
    let image = EnvFrame::constant(8, 4, Vec3::new(1.0, 0.5, 0.25));
    let cfg = AnimationConfig {
        rotation_deg_per_s: 0.0,
        exposure_ev: (-1.0, 2.0),
        frames: "10-13".parse().unwrap(),
        frame_rate: 30.0,
    };
    let frames: Vec<EnvFrame> = AnimatedImage::new(image, cfg, "ramp")
        .unwrap()
        .into_frames()
        .map(Result::unwrap)
        .collect();
    let scales: Vec<f32> = frames.iter().map(|f| f.texel(3, 2).x).collect();
    assert_eq!(scales, vec![0.5, 1.0, 2.0, 4.0]);
    assert_eq!(
        frames.iter().map(|f| f.number).collect::<Vec<_>>(),
        vec![10, 11, 12, 13]
    );
}

#[test]
fn open_picks_the_source_from_the_spec() {
    let dir = tempfile::tempdir().unwrap();
    let hdr = dir.path().join("sky.hdr");
    write_hdr(&hdr, &textured(32, 16)).unwrap();
    let opts = SourceOptions {
        frame_count: 6,
        rotation_deg_per_s: 10.0,
        ..Default::default()
    };
    let animated = open(hdr.to_str().unwrap(), &opts).unwrap();
    assert_eq!(
        (animated.len_hint(), animated.size()),
        (Some(6), Some((32, 16)))
    );
    assert!(
        animated.describe().contains("sky.hdr"),
        "{}",
        animated.describe()
    );

    let synthetic = open(
        "synthetic",
        &SourceOptions {
            size: (64, 32),
            frame_count: 3,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(
        (synthetic.len_hint(), synthetic.size()),
        (Some(3), Some((64, 32)))
    );
    assert!(synthetic.describe().contains("synthetic"));

    let e = open(dir.path().join("absent.exr").to_str().unwrap(), &opts)
        .err()
        .unwrap();
    assert!(matches!(e, Error::Io { .. }), "{e}");
    assert_names(&e, &dir.path().join("absent.exr"));
    let text = dir.path().join("notes.txt");
    std::fs::write(&text, "hello").unwrap();
    let e = open(text.to_str().unwrap(), &opts).err().unwrap();
    assert!(matches!(e, Error::NotSupported { .. }), "{e}");
    assert_names(&e, &text);
    let e = open("env.%04d.%04d.exr", &opts).err().unwrap();
    assert!(matches!(e, Error::Pattern { .. }), "{e}");
    let e = open(
        "synthetic",
        &SourceOptions {
            frame_rate: 0.0,
            ..Default::default()
        },
    )
    .err()
    .unwrap();
    assert!(matches!(e, Error::Config { .. }), "{e}");
}

// ---------------------------------------------------------------------------------------------
// The filter

#[test]
fn downsampling_preserves_the_integral() {
    let frame = textured(256, 128);
    let total = integral(&frame);
    for (w, h) in [(64, 32), (128, 64), (50, 27), (7, 3), (1, 1), (300, 150)] {
        let small = downsample_area(&frame, w, h).unwrap();
        let i = integral(&small);
        assert!(
            ((i - total) / total).abs().max_element() < 1e-5,
            "{w}x{h}: {i} vs {total}"
        );
    }
    // A constant map stays constant, at any size.
    let flat =
        downsample_area(&EnvFrame::constant(90, 45, Vec3::new(1.0, 2.0, 3.0)), 16, 7).unwrap();
    assert!(
        flat.texels()
            .iter()
            .all(|t| (*t - Vec3::new(1.0, 2.0, 3.0)).abs().max_element() < 1e-5)
    );
    // Through the filter, with the sampling size configured.
    let filter = FrameFilter::new(FilterConfig {
        ema: None,
        sampling_size: Some((64, 32)),
    })
    .unwrap();
    let sampled = filter.sampling_frame(&frame).unwrap();
    assert_eq!((sampled.width(), sampled.height()), (64, 32));
    assert!(((integral(&sampled) - total) / total).abs().max_element() < 1e-5);
    assert!(matches!(
        downsample_area(&frame, 0, 4),
        Err(Error::Config { .. })
    ));
}

#[test]
fn the_moving_average_blends_frames() {
    let mut filter = FrameFilter::new(FilterConfig {
        ema: Some(0.25),
        sampling_size: None,
    })
    .unwrap();
    let (first, _) = filter.process(EnvFrame::constant(4, 2, Vec3::splat(4.0)));
    assert_eq!(first.texel(0, 0), Vec3::splat(4.0));
    let mut next = EnvFrame::constant(4, 2, Vec3::splat(8.0));
    next.number = 1;
    let (second, _) = filter.process(next);
    assert_eq!(second.texel(1, 1), Vec3::splat(0.25 * 8.0 + 0.75 * 4.0));
    assert_eq!(second.number, 1);
    for ema in [0.0, -0.5, 1.5, f32::NAN] {
        assert!(matches!(
            FrameFilter::new(FilterConfig {
                ema: Some(ema),
                sampling_size: None
            }),
            Err(Error::Config { .. })
        ));
    }
    assert!(
        FrameFilter::new(FilterConfig {
            ema: None,
            sampling_size: Some((0, 8))
        })
        .is_err()
    );
}
