//! EXR and Radiance HDR input/output: round trips through every compression the `exr` crate
//! writes (all ten, DWAA/DWAB included, in exr 1.74.3), channel layouts other than RGB
//! (RGBA, Y, layer prefixes, uint samples, several parts, tiles), header information and
//! atomic writes.

use std::path::Path;

use dynibl::EnvFrame;
use dynibl::Error;
use dynibl::io::exr::{
    Compression, ExrWriteOptions, Precision, SampleKind, exr_info, read_exr, write_exr,
};
use dynibl::io::hdr::{read_hdr, write_hdr};
use dynibl::io::{image_size, read_image};
use exr::prelude::{
    AnyChannel, AnyChannels, Blocks, Encoding, FlatSamples, Image, ImageAttributes, IntegerBounds,
    Layer, LayerAttributes, LineOrder, SmallVec, SpecificChannels, Vec2, WritableImage, f16,
};
use glam::Vec3;

/// A smooth HDR test image (radiance from about 0.05 to 20) with some texel-level texture,
/// in the shape of a lat-long map.
fn test_frame(w: u32, h: u32) -> EnvFrame {
    let mut texels = Vec::with_capacity((w * h) as usize);
    for j in 0..h {
        for i in 0..w {
            let (x, y) = (i as f32 / w as f32, j as f32 / h as f32);
            let base = (3.0 * (6.0 * x).sin() * (4.0 * y).cos()).exp();
            let grain = ((i * 7919 + j * 104_729) % 1000) as f32 / 1000.0;
            texels.push(Vec3::new(
                base * (0.9 + 0.2 * grain),
                base * 0.8 + 0.1,
                base * (1.2 - 0.3 * y),
            ));
        }
    }
    EnvFrame::new(0, 0.0, w, h, texels)
}

fn options(compression: Compression, precision: Precision) -> ExrWriteOptions {
    ExrWriteOptions {
        compression,
        precision,
        attributes: Vec::new(),
    }
}

fn round_trip(
    dir: &Path,
    frame: &EnvFrame,
    compression: Compression,
    precision: Precision,
) -> EnvFrame {
    let path = dir.join(format!("{compression}-{precision:?}.exr"));
    write_exr(&path, frame, &options(compression, precision)).unwrap();
    let back = read_exr(&path).unwrap();
    assert_eq!(
        (back.width(), back.height()),
        (frame.width(), frame.height())
    );
    back
}

fn to_half(v: Vec3) -> Vec3 {
    Vec3::from_array(v.to_array().map(|c| f16::from_f32(c).to_f32()))
}

/// (largest, mean) relative error per channel, relative to max(|expected|, 1e-3).
fn relative_errors(expected: &[Vec3], actual: &[Vec3]) -> (f32, f64) {
    let (mut max, mut sum) = (0.0f32, 0.0f64);
    for (e, a) in expected.iter().zip(actual) {
        for k in 0..3 {
            let r = (e[k] - a[k]).abs() / e[k].abs().max(1e-3);
            max = max.max(r);
            sum += r as f64;
        }
    }
    (max, sum / (3 * expected.len()) as f64)
}

fn bits(t: &[Vec3]) -> Vec<u32> {
    t.iter()
        .flat_map(|v| v.to_array().map(f32::to_bits))
        .collect()
}

#[test]
fn lossless_compressions_are_bit_exact_in_float() {
    let dir = tempfile::tempdir().unwrap();
    let frame = test_frame(97, 61); // odd sizes: partial blocks for every block height
    // B44 and B44A leave float channels uncompressed, so they are lossless for float.
    let lossless = [
        Compression::None,
        Compression::Rle,
        Compression::Zips,
        Compression::Zip,
        Compression::Piz,
        Compression::B44,
        Compression::B44a,
    ];
    for c in lossless {
        assert!(c.is_lossless_for(Precision::Float), "{c}");
        let back = round_trip(dir.path(), &frame, c, Precision::Float);
        assert_eq!(bits(back.texels()), bits(frame.texels()), "{c}");
    }
    assert!(!Compression::Pxr24.is_lossless_for(Precision::Float));
}

#[test]
fn half_round_trips_are_exact_to_half_precision() {
    let dir = tempfile::tempdir().unwrap();
    let frame = test_frame(97, 61);
    let expected: Vec<Vec3> = frame.texels().iter().map(|&t| to_half(t)).collect();
    let lossless = [
        Compression::None,
        Compression::Rle,
        Compression::Zips,
        Compression::Zip,
        Compression::Piz,
        Compression::Pxr24,
    ];
    for c in lossless {
        assert!(c.is_lossless_for(Precision::Half), "{c}");
        let back = round_trip(dir.path(), &frame, c, Precision::Half);
        assert_eq!(bits(back.texels()), bits(&expected), "{c}");
    }
}

#[test]
fn pxr24_float_keeps_24_bits() {
    // PXR24 rounds float to 1 + 8 + 15 bits: relative error at most 2^-16.
    let dir = tempfile::tempdir().unwrap();
    let frame = test_frame(97, 61);
    let back = round_trip(dir.path(), &frame, Compression::Pxr24, Precision::Float);
    let (max, _) = relative_errors(frame.texels(), back.texels());
    assert!(max > 0.0 && max <= 2f32.powi(-16) * 1.001, "{max:e}");
}

#[test]
fn lossy_compressions_stay_within_tolerance() {
    // Tolerances (relative error per channel, floor 1e-3) on the smooth test image:
    // B44/B44A (half): max 1 %, mean 0.2 %. DWAA/DWAB at the default level 45: max 15 %,
    // mean 1 %, and the image mean within 0.5 %. Measured: B44 max 0.78 %, mean 0.11 %;
    // DWA max 9.3 %, mean 0.52 %.
    let dir = tempfile::tempdir().unwrap();
    let frame = test_frame(256, 128);
    let mean = |t: &[Vec3]| t.iter().map(|v| v.as_dvec3()).sum::<glam::DVec3>() / t.len() as f64;
    for c in [Compression::B44, Compression::B44a] {
        let expected: Vec<Vec3> = frame.texels().iter().map(|&t| to_half(t)).collect();
        let back = round_trip(dir.path(), &frame, c, Precision::Half);
        let (max, avg) = relative_errors(&expected, back.texels());
        assert!(
            max > 0.0 && max <= 0.01 && avg <= 0.002,
            "{c}: max {max:e}, mean {avg:e}"
        );
    }
    for c in [Compression::Dwaa, Compression::Dwab] {
        for p in [Precision::Half, Precision::Float] {
            let back = round_trip(dir.path(), &frame, c, p);
            let (max, avg) = relative_errors(frame.texels(), back.texels());
            assert!(
                max > 0.0 && max <= 0.15 && avg <= 0.01,
                "{c} {p:?}: max {max:e}, mean {avg:e}"
            );
            let (m0, m1) = (mean(frame.texels()), mean(back.texels()));
            assert!(
                ((m1 - m0) / m0).abs().max_element() < 0.005,
                "{c} {p:?}: mean {m0} -> {m1}"
            );
        }
    }
}

#[test]
fn info_reports_compression_channels_and_attributes() {
    let dir = tempfile::tempdir().unwrap();
    let frame = test_frame(40, 20);
    for c in Compression::ALL {
        for p in [Precision::Half, Precision::Float] {
            let path = dir.path().join(format!("{c}-{p:?}.exr"));
            let opts = ExrWriteOptions {
                compression: c,
                precision: p,
                attributes: vec![
                    ("dynibl:frame".into(), "17".into()),
                    ("note".into(), "sky".into()),
                ],
            };
            write_exr(&path, &frame, &opts).unwrap();
            let info = exr_info(&path).unwrap();
            assert_eq!(info.compression, Some(c));
            assert_eq!(info.compression_name, c.name());
            assert_eq!((info.width, info.height), (40, 20));
            assert_eq!(image_size(&path).unwrap(), (40, 20));
            let sample = if p == Precision::Half {
                SampleKind::Half
            } else {
                SampleKind::Float
            };
            let names: Vec<&str> = info.channels.iter().map(|ch| ch.name.as_str()).collect();
            assert_eq!(names, ["B", "G", "R"]);
            assert!(info.channels.iter().all(|ch| ch.sample == sample));
            assert_eq!(info.colour_channels, ["R", "G", "B"]);
            assert_eq!((info.part, info.part_count, info.tiled), (0, 1, false));
            assert!(
                info.attributes
                    .contains(&("dynibl:frame".into(), "17".into())),
                "{:?}",
                info.attributes
            );
            assert!(info.attributes.contains(&("note".into(), "sky".into())));
        }
    }
    for name in [
        "none", "RLE", "zip", "zips", "piz", "pxr24", "b44", "b44a", "dwaa", "DWAB",
    ] {
        let c: Compression = name.parse().unwrap();
        assert!(c.name().eq_ignore_ascii_case(name));
    }
    assert!(matches!(
        "zstd".parse::<Compression>(),
        Err(Error::Config { .. })
    ));
}

/// Writes one part with the given channels through the exr crate.
fn write_channels(
    path: &Path,
    size: (usize, usize),
    channels: Vec<AnyChannel<FlatSamples>>,
    blocks: Blocks,
) {
    let layer = Layer::new(
        size,
        LayerAttributes::named("test"),
        Encoding {
            compression: exr::compression::Compression::ZIP16,
            blocks,
            line_order: LineOrder::Increasing,
        },
        AnyChannels::sort(SmallVec::from_vec(channels)),
    );
    Image::from_layer(layer).write().to_file(path).unwrap();
}

fn plane(frame: &EnvFrame, k: usize) -> Vec<f32> {
    frame.texels().iter().map(|t| t[k]).collect()
}

#[test]
fn rgba_input_ignores_alpha() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("rgba.exr");
    let frame = test_frame(33, 17);
    let w = 33;
    let t = frame.texels().to_vec();
    let layer = Layer::new(
        (33, 17),
        LayerAttributes::named("rgba"),
        Encoding::FAST_LOSSLESS,
        SpecificChannels::rgba(|p: Vec2<usize>| {
            let v = t[p.y() * w + p.x()];
            (v.x, v.y, v.z, 0.25f32)
        }),
    );
    Image::from_layer(layer).write().to_file(&path).unwrap();
    let back = read_exr(&path).unwrap();
    assert_eq!(bits(back.texels()), bits(frame.texels()));
    let info = exr_info(&path).unwrap();
    assert_eq!(info.channels.len(), 4);
    assert_eq!(info.colour_channels, ["R", "G", "B"]);
}

#[test]
fn luminance_only_reads_as_grey() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("y.exr");
    let frame = test_frame(30, 15);
    let y: Vec<f16> = plane(&frame, 1).into_iter().map(f16::from_f32).collect();
    write_channels(
        &path,
        (30, 15),
        vec![AnyChannel::new("Y", FlatSamples::F16(y.clone()))],
        Blocks::ScanLines,
    );
    let back = read_exr(&path).unwrap();
    for (t, v) in back.texels().iter().zip(&y) {
        assert_eq!(*t, Vec3::splat(v.to_f32()));
    }
    assert_eq!(exr_info(&path).unwrap().colour_channels, ["Y"]);
}

#[test]
fn luminance_chroma_is_not_supported_and_named() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ryby.exr");
    let n = 8 * 4;
    let ch = |name: &str| AnyChannel::new(name, FlatSamples::F32(vec![0.5; n]));
    write_channels(
        &path,
        (8, 4),
        vec![ch("Y"), ch("RY"), ch("BY")],
        Blocks::ScanLines,
    );
    let e = read_exr(&path).unwrap_err();
    assert!(matches!(e, Error::NotSupported { .. }), "{e}");
    assert!(
        e.to_string().contains("ryby.exr") && e.to_string().contains("chroma"),
        "{e}"
    );
}

#[test]
fn no_colour_channels_is_not_supported() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("depth.exr");
    write_channels(
        &path,
        (8, 4),
        vec![AnyChannel::new("Z", FlatSamples::F32(vec![1.0; 32]))],
        Blocks::ScanLines,
    );
    let e = read_exr(&path).unwrap_err();
    assert!(matches!(e, Error::NotSupported { .. }), "{e}");
    assert!(
        e.to_string().contains("depth.exr") && e.to_string().contains("Z"),
        "{e}"
    );
}

#[test]
fn prefixed_uint_channels_and_unprefixed_preference() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (21, 11);
    let n = w * h;
    let ramp = |k: u32| (0..n as u32).map(|i| i * 3 + k).collect::<Vec<u32>>();
    // Only prefixed channels, in uint: read as floats.
    let path = dir.path().join("prefixed.exr");
    let channels = vec![
        AnyChannel::new("diffuse.R", FlatSamples::U32(ramp(0))),
        AnyChannel::new("diffuse.G", FlatSamples::U32(ramp(1))),
        AnyChannel::new("diffuse.B", FlatSamples::U32(ramp(2))),
        AnyChannel::new("depth.Z", FlatSamples::F32(vec![9.0; n])),
    ];
    write_channels(&path, (w, h), channels, Blocks::ScanLines);
    let back = read_exr(&path).unwrap();
    for (i, t) in back.texels().iter().enumerate() {
        let b = (i * 3) as f32;
        assert_eq!(*t, Vec3::new(b, b + 1.0, b + 2.0));
    }
    let info = exr_info(&path).unwrap();
    assert_eq!(
        info.colour_channels,
        ["diffuse.R", "diffuse.G", "diffuse.B"]
    );
    assert!(
        info.channels
            .iter()
            .any(|c| c.name == "diffuse.R" && c.sample == SampleKind::Uint)
    );
    // Unprefixed RGB wins over a prefixed layer that sorts before it.
    let path = dir.path().join("both.exr");
    let f = |v: f32| FlatSamples::F32(vec![v; n]);
    let channels = vec![
        AnyChannel::new("A.R", f(1.0)),
        AnyChannel::new("A.G", f(1.0)),
        AnyChannel::new("A.B", f(1.0)),
        AnyChannel::new("R", f(2.0)),
        AnyChannel::new("G", f(3.0)),
        AnyChannel::new("B", f(4.0)),
    ];
    write_channels(&path, (w, h), channels, Blocks::ScanLines);
    let back = read_exr(&path).unwrap();
    assert!(back.texels().iter().all(|&t| t == Vec3::new(2.0, 3.0, 4.0)));
}

#[test]
fn first_part_with_colour_is_read_and_tiles_are_assembled() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("parts.exr");
    let (w, h) = (100usize, 50usize); // not a multiple of the 32×32 tiles
    let frame = test_frame(w as u32, h as u32);
    let depth = Layer::new(
        (w, h),
        LayerAttributes::named("depth"),
        Encoding::FAST_LOSSLESS,
        AnyChannels::sort(SmallVec::from_vec(vec![AnyChannel::new(
            "Z",
            FlatSamples::F32(vec![5.0; w * h]),
        )])),
    );
    let t = frame.texels().to_vec();
    let colour = Layer::new(
        (w, h),
        LayerAttributes::named("beauty"),
        Encoding {
            compression: exr::compression::Compression::PIZ,
            blocks: Blocks::Tiles(Vec2(32, 32)),
            line_order: LineOrder::Increasing,
        },
        SpecificChannels::rgb(|p: Vec2<usize>| {
            let v = t[p.y() * w + p.x()];
            (v.x, v.y, v.z)
        }),
    );
    let image = Image::empty(ImageAttributes::new(IntegerBounds::from_dimensions((w, h))))
        .with_layer(depth)
        .with_layer(colour);
    image.write().to_file(&path).unwrap();
    let back = read_exr(&path).unwrap();
    assert_eq!(bits(back.texels()), bits(frame.texels()));
    let info = exr_info(&path).unwrap();
    assert_eq!((info.part, info.part_count, info.tiled), (1, 2, true));
    assert_eq!(info.part_name.as_deref(), Some("beauty"));
    assert_eq!(info.compression, Some(Compression::Piz));
}

#[test]
fn half_output_saturates_instead_of_overflowing() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bright.exr");
    let mut frame = EnvFrame::constant(4, 2, Vec3::new(1.0e6, 70000.0, 1.0));
    frame.texels_mut()[0] = Vec3::new(-1.0e6, 0.5, 2.0);
    write_exr(&path, &frame, &options(Compression::Zip, Precision::Half)).unwrap();
    let back = read_exr(&path).unwrap();
    assert_eq!(back.texel(1, 0), Vec3::new(65504.0, 65504.0, 1.0));
    assert_eq!(back.texel(0, 0), Vec3::new(-65504.0, 0.5, 2.0));
}

#[test]
fn writes_are_atomic() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("out.exr");
    let first = EnvFrame::constant(8, 4, Vec3::splat(1.0));
    write_exr(&path, &first, &ExrWriteOptions::default()).unwrap();
    // A rejected write (reserved attribute name) leaves the old file as it was.
    let bad = ExrWriteOptions {
        attributes: vec![("compression".into(), "x".into())],
        ..Default::default()
    };
    let e = write_exr(&path, &EnvFrame::constant(8, 4, Vec3::splat(2.0)), &bad).unwrap_err();
    assert!(matches!(e, Error::Config { .. }), "{e}");
    assert_eq!(read_exr(&path).unwrap().texel(0, 0), Vec3::splat(1.0));
    // A write into a missing folder fails with Io naming the path and leaves nothing.
    let nowhere = dir.path().join("missing").join("out.exr");
    let e = write_exr(&nowhere, &first, &ExrWriteOptions::default()).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e}");
    // A successful overwrite replaces the file; no temporary file remains in the folder.
    write_exr(
        &path,
        &EnvFrame::constant(8, 4, Vec3::splat(3.0)),
        &ExrWriteOptions::default(),
    )
    .unwrap();
    assert_eq!(read_exr(&path).unwrap().texel(0, 0), Vec3::splat(3.0));
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names, ["out.exr"]);
}

#[test]
fn radiance_hdr_round_trip_and_dispatch() {
    let dir = tempfile::tempdir().unwrap();
    let frame = test_frame(48, 24);
    let path = dir.path().join("sky.hdr");
    write_hdr(&path, &frame).unwrap();
    // RGBE: an 8-bit mantissa per channel with a shared exponent, so each channel is exact
    // to about 2^-7 of the texel's largest channel.
    for back in [read_hdr(&path).unwrap(), read_image(&path).unwrap()] {
        assert_eq!((back.width(), back.height()), (48, 24));
        for (a, b) in frame.texels().iter().zip(back.texels()) {
            assert!(
                (*a - *b).abs().max_element() <= a.max_element() * 2f32.powi(-7),
                "{a} vs {b}"
            );
        }
    }
    assert_eq!(image_size(&path).unwrap(), (48, 24));
    // Dispatch goes by magic bytes, not by extension.
    let exr_named_hdr = dir.path().join("actually-exr.hdr");
    write_exr(&exr_named_hdr, &frame, &ExrWriteOptions::default()).unwrap();
    assert_eq!(
        bits(read_image(&exr_named_hdr).unwrap().texels()),
        bits(frame.texels())
    );
    let e = read_hdr(&exr_named_hdr).unwrap_err();
    assert!(
        matches!(e, Error::InvalidFile { .. }) && e.to_string().contains("actually-exr.hdr"),
        "{e}"
    );
    // Neither EXR nor HDR, by contents or by name.
    let png = dir.path().join("image.png");
    std::fs::write(&png, b"\x89PNG\r\n\x1a\n0000").unwrap();
    let e = read_image(&png).unwrap_err();
    assert!(
        matches!(e, Error::NotSupported { .. }) && e.to_string().contains("image.png"),
        "{e}"
    );
}
