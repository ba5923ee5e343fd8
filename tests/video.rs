//! Video output and input through FFmpeg: every encoding is checked with `ffprobe` (codec,
//! pixel format, colour tags, frame count, exact duration, HDR10 side data), FFV1 round-trips
//! bit-exactly, PQ and HLG clips made by the `ffmpeg` CLI's `zscale` from known linear radiance
//! decode back to it within 10-bit quantisation, and truncated or non-video files fail with
//! errors naming them while the frames before a cut are still delivered.
//!
//! Needs the `ffmpeg` and `ffprobe` commands (scripts/install-deps installs them).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use dynibl::Error;
use dynibl::frame::RenderedFrame;
use dynibl::io::video::{colour, quantise_linear};
use dynibl::output::tonemap::{DisplayTransform, ToneCurve};
use dynibl::output::video::{
    ContentLightLevel, FrameRate, VideoCodec, VideoSinkOptions, open_sink,
};
use dynibl::source::EnvSource;
use dynibl::source::video::{VideoSource, VideoSourceOptions};
use glam::Vec3;
use serde_json::Value;

const TILE: u32 = 16;

/// Frame `k` of `n`: flat 16×16 tiles, tile `t` (row-major) showing `palette[t % len]` scaled
/// by `1 + k/10`.
fn tile_frames(n: usize, w: u32, h: u32, palette: &[Vec3], fps: f64) -> Vec<RenderedFrame> {
    (0..n)
        .map(|k| {
            let mut f = RenderedFrame::black(k as i64, k as f64 / fps, w, h);
            for y in 0..h {
                for x in 0..w {
                    f.pixels[(y * w + x) as usize] = tile_colour(palette, w, x, y) * gain(k);
                }
            }
            f
        })
        .collect()
}

fn gain(k: usize) -> f32 {
    1.0 + k as f32 / 10.0
}

fn tile_colour(palette: &[Vec3], w: u32, x: u32, y: u32) -> Vec3 {
    let t = (y / TILE) * (w / TILE) + x / TILE;
    palette[t as usize % palette.len()]
}

/// The pixels well inside each tile, away from chroma filtering at tile edges.
fn tile_interiors(w: u32, h: u32) -> impl Iterator<Item = (u32, u32)> {
    (0..h)
        .flat_map(move |y| (0..w).map(move |x| (x, y)))
        .filter(|&(x, y)| (4..12).contains(&(x % TILE)) && (4..12).contains(&(y % TILE)))
}

/// A deterministic noisy HDR frame (FFV1 and truncation tests).
fn noise_frame(k: usize, w: u32, h: u32) -> RenderedFrame {
    let mut f = RenderedFrame::black(k as i64, k as f64 / 25.0, w, h);
    for (i, p) in f.pixels.iter_mut().enumerate() {
        let hash = |c: usize| {
            let mut v = (i * 3 + c + k * 7919) as u64;
            v = v.wrapping_mul(0x9E37_79B9_7F4A_7C15);
            ((v >> 40) as f32 / (1u64 << 24) as f32) * 20.0
        };
        *p = Vec3::new(hash(0), hash(1), hash(2) * 0.5);
    }
    f.pixels[0] = Vec3::new(-1.0, f32::NAN, 30.0); // clamped to 0, 0 and the scale
    f
}

fn run(cmd: &mut Command, stdin: Option<&[u8]>) -> Vec<u8> {
    cmd.stdin(if stdin.is_some() {
        Stdio::piped()
    } else {
        Stdio::null()
    })
    .stdout(Stdio::piped())
    .stderr(Stdio::piped());
    let mut child = cmd
        .spawn()
        .unwrap_or_else(|e| panic!("cannot run {cmd:?} (install ffmpeg): {e}"));
    if let Some(data) = stdin {
        // Written from a thread so that a full stdout pipe cannot deadlock the test.
        let mut pipe = child.stdin.take().unwrap();
        let data = data.to_vec();
        std::thread::spawn(move || pipe.write_all(&data).unwrap());
    }
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{cmd:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

/// `ffprobe -show_streams -show_format -count_frames` as JSON: (first stream, format).
fn probe(path: &Path) -> (Value, Value) {
    let out = run(
        Command::new("ffprobe")
            .args([
                "-v",
                "error",
                "-show_streams",
                "-show_format",
                "-count_frames",
            ])
            .args(["-of", "json"])
            .arg(path),
        None,
    );
    let v: Value = serde_json::from_slice(&out).unwrap();
    (v["streams"][0].clone(), v["format"].clone())
}

/// The side data of the first frame, by type.
fn first_frame_side_data(path: &Path) -> Vec<Value> {
    let out = run(
        Command::new("ffprobe")
            .args(["-v", "error", "-show_frames", "-read_intervals", "%+#1"])
            .args(["-of", "json"])
            .arg(path),
        None,
    );
    let v: Value = serde_json::from_slice(&out).unwrap();
    v["frames"][0]["side_data_list"]
        .as_array()
        .cloned()
        .unwrap_or_default()
}

fn side_data<'a>(list: &'a [Value], kind: &str) -> &'a Value {
    list.iter()
        .find(|s| s["side_data_type"] == kind)
        .unwrap_or_else(|| panic!("no `{kind}` side data in {list:?}"))
}

/// Decodes the whole video with the ffmpeg CLI to raw frames of `pix_fmt`.
fn ffmpeg_decode(path: &Path, pix_fmt: &str, filter: Option<&str>) -> Vec<u8> {
    let mut cmd = Command::new("ffmpeg");
    cmd.args(["-v", "error", "-i"]).arg(path);
    if let Some(f) = filter {
        cmd.args(["-vf", f]);
    }
    cmd.args(["-f", "rawvideo", "-pix_fmt", pix_fmt, "-"]);
    run(&mut cmd, None)
}

fn str_field<'a>(v: &'a Value, key: &str) -> &'a str {
    v[key]
        .as_str()
        .unwrap_or_else(|| panic!("no string `{key}` in {v}"))
}

fn int_field(v: &Value, key: &str) -> i64 {
    match &v[key] {
        Value::Number(n) => n.as_i64().unwrap(),
        Value::String(s) => s.parse().unwrap(),
        other => panic!("no integer `{key}`: {other}"),
    }
}

/// `"a/b"` as (a, b).
fn fraction(s: &str) -> (i64, i64) {
    let (a, b) = s.split_once('/').unwrap();
    (a.parse().unwrap(), b.parse().unwrap())
}

/// Checks the colour tags and that the stream has `frames` frames lasting exactly
/// `frames / rate` (for MP4: the stream's duration in its time base, and the format's
/// duration as printed to the microsecond; for Matroska, whose clock ticks in milliseconds,
/// the format duration to the millisecond).
fn check_stream(path: &Path, expect: &[(&str, &str)], frames: i64, rate: FrameRate) {
    let (stream, format) = probe(path);
    for &(key, value) in expect {
        assert_eq!(
            str_field(&stream, key),
            value,
            "{key} of {}",
            path.display()
        );
    }
    assert_eq!(int_field(&stream, "nb_read_frames"), frames);
    let seconds = frames as f64 * rate.den as f64 / rate.num as f64;
    let format_duration: f64 = str_field(&format, "duration").parse().unwrap();
    if path.extension().unwrap() == "mp4" {
        // duration_ts · tb == frames · den / num, in integers.
        let (tb_num, tb_den) = fraction(str_field(&stream, "time_base"));
        let ts = int_field(&stream, "duration_ts");
        assert_eq!(
            ts * tb_num * rate.num as i64,
            frames * rate.den as i64 * tb_den,
            "stream duration {ts}·{tb_num}/{tb_den} s is not {frames} frames at {rate:?}"
        );
        assert!(
            (format_duration - seconds).abs() < 1e-6,
            "{format_duration}"
        );
        let start: f64 = str_field(&format, "start_time").parse().unwrap();
        assert_eq!(start, 0.0);
    } else {
        assert!(
            (format_duration - seconds).abs() < 1e-3 + 1e-9,
            "{format_duration}"
        );
    }
}

const PALETTE: [Vec3; 8] = [
    Vec3::new(0.02, 0.02, 0.02),
    Vec3::new(0.18, 0.18, 0.18),
    Vec3::new(1.0, 1.0, 1.0),
    Vec3::new(0.6, 0.25, 0.1),
    Vec3::new(0.1, 0.3, 0.7),
    Vec3::new(3.0, 2.5, 2.0),
    // The brightest tile, coloured so that the primaries conversion matters for MaxCLL.
    Vec3::new(4.7161, 1.0, 0.25),
    Vec3::new(0.0, 0.5, 0.0),
];

fn fast(codec: VideoCodec, rate: FrameRate) -> VideoSinkOptions {
    VideoSinkOptions {
        codec,
        frame_rate: rate,
        preset: "veryfast".into(),
        ..Default::default()
    }
}

fn write_video(
    path: &Path,
    frames: &[RenderedFrame],
    opts: &VideoSinkOptions,
) -> Option<ContentLightLevel> {
    let mut sink = open_sink(path, frames[0].width, frames[0].height, opts).unwrap();
    for f in frames {
        sink.write(f).unwrap();
    }
    sink.finish().unwrap();
    sink.finish().unwrap(); // idempotent
    sink.content_light_level()
}

#[test]
fn h264_sdr_mp4_is_bt709_tagged_with_an_exact_duration_and_the_tonemapped_image() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("sdr.mp4");
    let (w, h) = (128, 64);
    let rate = FrameRate::new(30000, 1001).unwrap();
    let frames = tile_frames(12, w, h, &PALETTE, rate.as_f64());
    let display = DisplayTransform {
        exposure: -1.0,
        curve: ToneCurve::Reinhard,
    };
    let opts = VideoSinkOptions {
        display,
        ..fast(VideoCodec::H264Sdr, rate)
    };
    assert_eq!(write_video(&path, &frames, &opts), None);
    check_stream(
        &path,
        &[
            ("codec_name", "h264"),
            ("pix_fmt", "yuv420p"),
            ("color_range", "tv"),
            ("color_space", "bt709"),
            ("color_transfer", "bt709"),
            ("color_primaries", "bt709"),
            ("avg_frame_rate", "30000/1001"),
        ],
        12,
        rate,
    );
    // The decoded picture is the display transform's sRGB image, to within coding noise.
    let rgb = ffmpeg_decode(
        &path,
        "rgb24",
        Some("scale=in_color_matrix=bt709:in_range=tv,format=rgb24"),
    );
    let frame_bytes = (w * h * 3) as usize;
    assert_eq!(rgb.len(), 12 * frame_bytes);
    let (mut worst, mut total, mut count) = (0i32, 0i64, 0i64);
    for (k, f) in frames.iter().enumerate() {
        for (x, y) in tile_interiors(w, h) {
            let want = display.to_srgb8(f.pixel(x, y));
            let at = k * frame_bytes + ((y * w + x) * 3) as usize;
            for c in 0..3 {
                let d = (rgb[at + c] as i32 - want[c] as i32).abs();
                worst = worst.max(d);
                total += d as i64;
                count += 1;
            }
        }
    }
    let mean = total as f64 / count as f64;
    eprintln!("H.264 tile interiors: worst {worst}, mean {mean:.3} levels");
    // 8-bit limited-range Y′CbCr alone costs up to ±2 levels of R′G′B′ (a chroma code is
    // about 1.6 levels of red); CRF 18 adds a few on some blocks.
    assert!(
        worst <= 8 && mean <= 1.5,
        "decoded sRGB differs by up to {worst} levels, {mean} on average"
    );
}

/// MaxCLL/MaxFALL of tile frames computed here independently: BT.2087's Rec. 709 → BT.2020
/// matrix, 100 cd/m² per unit, CTA-861.3's definitions.
fn expected_light_level(frames: &[RenderedFrame]) -> (f64, f64) {
    let m = [
        [0.6274, 0.3293, 0.0433],
        [0.0691, 0.9195, 0.0114],
        [0.0164, 0.0880, 0.8956],
    ];
    let (mut cll, mut fall) = (0.0f64, 0.0f64);
    for f in frames {
        let mut sum = 0.0;
        for p in &f.pixels {
            let c = [p.x as f64, p.y as f64, p.z as f64];
            let max_rgb = m
                .iter()
                .map(|r| 100.0 * (r[0] * c[0] + r[1] * c[1] + r[2] * c[2]))
                .fold(0.0, f64::max);
            cll = cll.max(max_rgb);
            sum += max_rgb;
        }
        fall = fall.max(sum / f.pixels.len() as f64);
    }
    (cll, fall)
}

#[test]
fn hevc_hdr10_is_tagged_and_carries_mastering_display_and_measured_light_level() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (128, 64);
    let frames = tile_frames(10, w, h, &PALETTE, 25.0);
    let (cll, fall) = expected_light_level(&frames);
    // The brightest pixel is 4.7161·1.9 = 8.96 units of a reddish colour: about 627 cd/m² in
    // BT.2020 red, not the 896 cd/m² of its Rec. 709 red.
    assert!((cll - 626.8).abs() < 0.5, "{cll}");
    for name in ["hdr10.mp4", "hdr10.mkv"] {
        let path = dir.path().join(name);
        let rate = FrameRate::new(25, 1).unwrap();
        let level = write_video(&path, &frames, &fast(VideoCodec::Hevc10Hdr10, rate)).unwrap();
        check_stream(
            &path,
            &[
                ("codec_name", "hevc"),
                ("profile", "Main 10"),
                ("pix_fmt", "yuv420p10le"),
                ("color_range", "tv"),
                ("color_space", "bt2020nc"),
                ("color_transfer", "smpte2084"),
                ("color_primaries", "bt2020"),
            ],
            10,
            rate,
        );
        let sd = first_frame_side_data(&path);
        let md = side_data(&sd, "Mastering display metadata");
        // Display P3, D65, 1000 / 0.0001 cd/m² (ST 2086 units of 0.00002 and 0.0001).
        for (key, value) in [
            ("red_x", "34000/50000"),
            ("red_y", "16000/50000"),
            ("green_x", "13250/50000"),
            ("green_y", "34500/50000"),
            ("blue_x", "7500/50000"),
            ("blue_y", "3000/50000"),
            ("white_point_x", "15635/50000"),
            ("white_point_y", "16450/50000"),
            ("max_luminance", "10000000/10000"),
            ("min_luminance", "1/10000"),
        ] {
            assert_eq!(str_field(md, key), value, "{name}: {key}");
        }
        let cl = side_data(&sd, "Content light level metadata");
        let (max_content, max_average) =
            (int_field(cl, "max_content"), int_field(cl, "max_average"));
        assert_eq!(
            (max_content as u16, max_average as u16),
            (level.max_cll, level.max_fall),
            "{name}: the file carries what the sink reports"
        );
        // Rounded up to whole cd/m² (and never to a multiple of 256, which these are not).
        assert_eq!(max_content, cll.ceil() as i64, "{name}: MaxCLL");
        assert!(
            (max_average as f64 - fall.ceil()).abs() <= 1.0,
            "{name}: MaxFALL {fall}"
        );
    }
}

#[test]
fn ffv1_is_lossless_16_bit_linear_and_decodes_back_bit_exact() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("linear.mkv");
    let (w, h) = (48, 20); // odd multiples are fine for 4:4:4 RGB
    let rate = FrameRate::new(25, 1).unwrap();
    let frames: Vec<RenderedFrame> = (0..6).map(|k| noise_frame(k, w, h)).collect();
    let opts = VideoSinkOptions {
        linear_scale: 8.0,
        ..fast(VideoCodec::Ffv1, rate)
    };
    write_video(&path, &frames, &opts);
    check_stream(
        &path,
        &[
            ("codec_name", "ffv1"),
            ("pix_fmt", "gbrp16le"),
            ("color_range", "pc"),
            ("color_space", "gbr"),
            ("color_transfer", "linear"),
            ("color_primaries", "bt709"),
        ],
        6,
        rate,
    );
    let (stream, _) = probe(&path);
    assert_eq!(str_field(&stream["tags"], "DYNIBL_LINEAR_SCALE"), "8");
    // The codes, computed here from the documented formula.
    let code = |v: f32| -> u16 {
        if v.is_finite() {
            ((v / 8.0).clamp(0.0, 1.0) * 65535.0).round() as u16
        } else {
            0
        }
    };
    assert_eq!(code(frames[0].pixels[0].z), 65535);
    // ffmpeg's own decoder: planes G, B, R of little-endian u16.
    let raw = ffmpeg_decode(&path, "gbrp16le", None);
    let n = (w * h) as usize;
    assert_eq!(raw.len(), 6 * 3 * n * 2);
    for (k, f) in frames.iter().enumerate() {
        for (plane, channel) in [(0usize, 1usize), (1, 2), (2, 0)] {
            for (i, p) in f.pixels.iter().enumerate() {
                let at = 2 * ((k * 3 + plane) * n + i);
                let got = u16::from_le_bytes([raw[at], raw[at + 1]]);
                assert_eq!(
                    got,
                    code(p[channel]),
                    "frame {k} pixel {i} channel {channel}"
                );
                assert_eq!(got, quantise_linear(p[channel], 8.0));
            }
        }
    }
    // dynibl's decoder gives back exactly code / 65535 · scale, with frame numbers and times.
    let mut source = VideoSource::open(&path, VideoSourceOptions::default()).unwrap();
    assert_eq!(source.size(), Some((w, h)));
    assert_eq!(source.frame_rate(), 25.0);
    assert_eq!(source.len_hint(), Some(6));
    assert_eq!(source.linear_scale(), 8.0);
    for (k, f) in frames.iter().enumerate() {
        let e = source.next_frame().unwrap().unwrap();
        assert_eq!(e.number, k as i64);
        assert!((e.time - k as f64 / 25.0).abs() < 1e-9);
        for (t, p) in e.texels().iter().zip(&f.pixels) {
            for c in 0..3 {
                assert_eq!(t[c], code(p[c]) as f32 / 65535.0 * 8.0);
            }
        }
    }
    assert!(source.next_frame().unwrap().is_none());
    assert!(source.next_frame().unwrap().is_none());
}

#[test]
fn hdr10_output_decodes_back_to_the_rendered_radiance() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("round.mkv");
    let (w, h) = (128, 32);
    let frames = tile_frames(3, w, h, &PALETTE, 30.0);
    let opts = VideoSinkOptions {
        crf: Some(8.0),
        ..fast(VideoCodec::Hevc10Hdr10, FrameRate::new(30, 1).unwrap())
    };
    write_video(&path, &frames, &opts);
    let source = VideoSource::open(&path, VideoSourceOptions::default()).unwrap();
    assert!(source.describe().contains("hevc"), "{}", source.describe());
    let decoded: Vec<_> = source.into_frames().collect::<Result<_, _>>().unwrap();
    assert_eq!(decoded.len(), 3);
    for (f, e) in frames.iter().zip(&decoded) {
        assert_eq!(e.number, f.number);
        let (mut total, mut count) = (0.0f64, 0usize);
        for (x, y) in tile_interiors(w, h) {
            let (want, got) = (f.pixel(x, y), e.texel(x, y));
            // One chroma code moves R′ by 1.47/896 in PQ, about 1.5 % of the light at a few
            // hundred cd/m²: allow four codes anywhere and a bit over one on average.
            let err = (got - want).abs().max_element() / (want.max_element() + 0.03);
            assert!(
                err <= 0.06,
                "frame {} ({x}, {y}): {got} vs {want}",
                f.number
            );
            total += err as f64;
            count += 1;
        }
        let mean = total / count as f64;
        eprintln!(
            "HDR10 round trip frame {}: mean relative error {mean:.4}",
            f.number
        );
        assert!(
            mean <= 0.015,
            "frame {}: mean relative error {mean}",
            f.number
        );
    }
}

/// Linear Rec. 709 tiles written as raw `gbrpf32le` (planes G, B, R) for ffmpeg's stdin.
fn raw_gbrpf32(w: u32, h: u32, palette: &[Vec3], frames: usize) -> Vec<u8> {
    let mut out = Vec::new();
    for _ in 0..frames {
        for channel in [1, 2, 0] {
            for y in 0..h {
                for x in 0..w {
                    out.extend_from_slice(&tile_colour(palette, w, x, y)[channel].to_le_bytes());
                }
            }
        }
    }
    out
}

/// The lossless 10-bit encoder of a test clip.
#[derive(Clone, Copy, Debug)]
enum LosslessCodec {
    /// libx265 with `lossless=1`.
    Hevc,
    /// libaom with `lossless=1` (FFmpeg 5.1's `-lossless 1` is not lossless at 10 bits);
    /// decoded by whichever AV1 decoder FFmpeg prefers (dav1d).
    Av1,
}

/// How a test clip's 10-bit codes are made from linear tiles.
enum ClipMaker {
    /// ffmpeg's `zscale` (zimg), 100 cd/m² per unit, from raw `gbrpf32le`.
    Zscale,
    /// [`hlg_yuv420p10`] here.
    OwnHlgCodes,
}

/// Makes a 2-frame clip of `palette` tiles with `transfer`, BT.2020, 10-bit limited-range
/// Y′CbCr (x265 lossless, so only the 10-bit quantisation is lost), decodes it with
/// [`VideoSource`] and compares with the known radiance, allowing `codes` steps of the
/// transfer at each tile's brightest channel.
fn check_clip(
    maker: ClipMaker,
    codec: LosslessCodec,
    transfer: &str,
    palette: &[Vec3],
    step: impl Fn(f32) -> f32,
    codes: f32,
) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join(format!("{transfer}.mkv"));
    let (w, h) = (128, 64);
    let mut cmd = Command::new("ffmpeg");
    cmd.args([
        "-v",
        "error",
        "-y",
        "-f",
        "rawvideo",
        "-s",
        &format!("{w}x{h}"),
    ])
    .args(["-r", "30"]);
    let raw = match maker {
        ClipMaker::Zscale => {
            cmd.args(["-pix_fmt", "gbrpf32le", "-i", "-", "-vf"])
                .arg(format!(
                    "zscale=tin=linear:pin=bt709:t={transfer}:p=bt2020:m=2020_ncl:r=limited:\
                 npl=100,format=yuv420p10le"
                ));
            raw_gbrpf32(w, h, palette, 2)
        }
        ClipMaker::OwnHlgCodes => {
            cmd.args(["-pix_fmt", "yuv420p10le", "-i", "-"]);
            hlg_yuv420p10(w, h, palette, 2)
        }
    };
    match codec {
        LosslessCodec::Hevc => cmd.args(["-c:v", "libx265", "-x265-params", "lossless=1"]),
        LosslessCodec::Av1 => cmd.args([
            "-c:v",
            "libaom-av1",
            "-aom-params",
            "lossless=1",
            "-cpu-used",
            "8",
        ]),
    };
    run(
        cmd.args(["-color_primaries", "bt2020", "-color_trc", transfer])
            .args(["-colorspace", "bt2020nc", "-color_range", "tv"])
            .arg(&path),
        Some(&raw),
    );
    let mut source = VideoSource::open(&path, VideoSourceOptions::default()).unwrap();
    let described = source.describe();
    assert!(described.contains("yuv420p10le"), "{described}");
    let mut count = 0;
    while let Some(e) = source.next_frame().unwrap() {
        count += 1;
        for (x, y) in tile_interiors(w, h) {
            let want = tile_colour(palette, w, x, y);
            let got = e.texel(x, y);
            let tol = codes * step(want.max_element()) + 2e-5;
            assert!(
                (got - want).abs().max_element() <= tol,
                "{transfer} ({x}, {y}): decoded {got}, encoded {want}, tolerance {tol}"
            );
        }
    }
    assert_eq!(count, 2);
}

/// BT.2100 HLG written out here, independently of dynibl: linear Rec. 709 tiles (100 cd/m² per
/// unit) → BT.2020 (BT.2087's matrix) → the inverse OOTF of a 1000 cd/m² display (γ = 1.2, on
/// luminance) → the OETF → Y′CbCr → 10-bit limited-range codes, 4:2:0 (the tiles are flat
/// over every 2×2 block), as raw `yuv420p10le` frames.
fn hlg_yuv420p10(w: u32, h: u32, palette: &[Vec3], frames: usize) -> Vec<u8> {
    let m = [
        [0.6274, 0.3293, 0.0433],
        [0.0691, 0.9195, 0.0114],
        [0.0164, 0.0880, 0.8956],
    ];
    let (a, b) = (0.178_832_77f64, 1.0 - 4.0 * 0.178_832_77);
    let c = 0.5 - a * (4.0 * a).ln();
    let oetf = |e: f64| {
        if e <= 1.0 / 12.0 {
            (3.0 * e).sqrt()
        } else {
            a * (12.0 * e - b).ln() + c
        }
    };
    let codes = |v: Vec3| -> [u16; 3] {
        let v = [v.x as f64, v.y as f64, v.z as f64];
        let f: Vec<f64> = m
            .iter()
            .map(|r| 100.0 * (r[0] * v[0] + r[1] * v[1] + r[2] * v[2]))
            .collect();
        let yd = 0.2627 * f[0] + 0.6780 * f[1] + 0.0593 * f[2];
        let ys = (yd / 1000.0).powf(1.0 / 1.2);
        let e: Vec<f64> = f
            .iter()
            .map(|&fi| {
                if ys > 0.0 {
                    oetf(fi / (1000.0 * ys.powf(0.2)))
                } else {
                    0.0
                }
            })
            .collect();
        let y = 0.2627 * e[0] + 0.6780 * e[1] + 0.0593 * e[2];
        let (cb, cr) = ((e[2] - y) / 1.8814, (e[0] - y) / 1.4746);
        [
            (64.0 + 876.0 * y).round() as u16,
            (512.0 + 896.0 * cb).round() as u16,
            (512.0 + 896.0 * cr).round() as u16,
        ]
    };
    let mut out = Vec::new();
    for _ in 0..frames {
        for plane in 0..3 {
            let s = if plane == 0 { 1 } else { 2 };
            for y in (0..h).step_by(s) {
                for x in (0..w).step_by(s) {
                    out.extend_from_slice(
                        &codes(tile_colour(palette, w, x, y))[plane].to_le_bytes(),
                    );
                }
            }
        }
    }
    out
}

/// Radiance (100 cd/m² per unit) → radiance one 10-bit limited-range code (1/876) higher in PQ.
fn pq_step(v: f32) -> f32 {
    let e = colour::pq_inverse_eotf(v * 100.0);
    (colour::pq_eotf(e + 1.0 / 876.0) - v * 100.0) / 100.0
}

/// The same for a grey in HLG, through the inverse OETF and the 1000 cd/m² OOTF (γ = 1.2).
fn hlg_step(v: f32) -> f32 {
    let to_units = |e: f32| 10.0 * colour::hlg_inverse_oetf(e).powf(1.2);
    let e = colour::hlg_oetf((v / 10.0).powf(1.0 / 1.2));
    to_units(e + 1.0 / 876.0) - to_units(e)
}

#[test]
fn pq_hevc_and_av1_clips_made_by_zscale_decode_to_the_known_radiance() {
    let mut palette = vec![
        Vec3::new(0.5, 0.2, 0.1),
        Vec3::new(0.1, 0.4, 0.8),
        Vec3::new(1.0, 0.0, 0.0),
        Vec3::new(0.0, 1.0, 0.0),
        Vec3::new(0.0, 0.0, 1.0),
        Vec3::new(20.0, 15.0, 3.0),
    ];
    // Greys from 0.1 cd/m² to PQ's 10 000 cd/m² ceiling (100.0).
    for v in [
        0.001, 0.01, 0.05, 0.18, 0.5, 1.0, 2.0, 5.0, 10.0, 40.0, 100.0,
    ] {
        palette.push(Vec3::splat(v));
    }
    // Luma and two chroma codes each contribute up to half a code per channel.
    for codec in [LosslessCodec::Hevc, LosslessCodec::Av1] {
        check_clip(
            ClipMaker::Zscale,
            codec,
            "smpte2084",
            &palette,
            pq_step,
            2.0,
        );
    }
}

#[test]
fn hlg_clips_decode_to_the_known_radiance() {
    // HLG's nominal peak at 100 cd/m² per unit is 10.0. zimg applies the HLG OOTF's gamma to
    // each channel rather than to luminance as BT.2100 does, so only greys (where the two
    // agree) are compared with zscale; colours are checked against codes made here.
    let greys: Vec<Vec3> = [0.002, 0.01, 0.05, 0.18, 0.5, 1.0, 2.0, 5.0, 9.5]
        .into_iter()
        .map(Vec3::splat)
        .collect();
    check_clip(
        ClipMaker::Zscale,
        LosslessCodec::Hevc,
        "arib-std-b67",
        &greys,
        hlg_step,
        2.0,
    );
    let mut colours = vec![
        Vec3::new(0.5, 0.2, 0.1),
        Vec3::new(0.1, 0.4, 0.8),
        Vec3::new(1.0, 0.0, 0.0),
        Vec3::new(0.0, 0.0, 1.0),
        Vec3::new(6.0, 4.5, 1.0),
    ];
    colours.extend_from_slice(&greys);
    // Saturated colours spread a code's error over the OOTF's luminance term: allow three.
    check_clip(
        ClipMaker::OwnHlgCodes,
        LosslessCodec::Hevc,
        "arib-std-b67",
        &colours,
        hlg_step,
        3.0,
    );
}

#[test]
fn a_truncated_video_delivers_the_frames_before_the_cut_then_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let (w, h) = (64, 32);
    let frames: Vec<RenderedFrame> = (0..12).map(|k| noise_frame(k, w, h)).collect();
    let rate = FrameRate::new(25, 1).unwrap();

    let mkv = dir.path().join("cut.mkv");
    write_video(&mkv, &frames, &fast(VideoCodec::Ffv1, rate));
    let bytes = std::fs::read(&mkv).unwrap();
    std::fs::write(&mkv, &bytes[..bytes.len() * 55 / 100]).unwrap();
    let mut source = VideoSource::open(&mkv, VideoSourceOptions::default()).unwrap();
    let (mut delivered, mut errors) = (0usize, Vec::new());
    for _ in 0..40 {
        match source.next_frame() {
            Ok(Some(e)) => {
                assert!(errors.is_empty(), "a frame after the error");
                assert_eq!(e.number, delivered as i64);
                let f = &frames[delivered];
                for (t, p) in e.texels().iter().zip(&f.pixels) {
                    for c in 0..3 {
                        assert_eq!(t[c], quantise_linear(p[c], 16.0) as f32 / 65535.0 * 16.0);
                    }
                }
                delivered += 1;
            }
            Ok(None) => break,
            Err(e) => errors.push(e),
        }
    }
    eprintln!("truncated FFV1: {delivered} frames, then {errors:?}");
    assert!(
        (3..12).contains(&delivered),
        "{delivered} frames before the cut"
    );
    assert!(!errors.is_empty(), "no error for the truncated file");
    for e in &errors {
        let msg = e.to_string();
        assert!(msg.contains("cut.mkv"), "{msg}");
        assert!(
            matches!(e, Error::InvalidFile { frame: Some(_), .. }),
            "{e:?}"
        );
    }
    assert!(source.next_frame().unwrap().is_none());

    // An MP4 cut before its index (written last) cannot be opened at all.
    let mp4 = dir.path().join("cut.mp4");
    let sdr: Vec<RenderedFrame> = tile_frames(4, w, h, &PALETTE, 25.0);
    write_video(&mp4, &sdr, &fast(VideoCodec::H264Sdr, rate));
    let bytes = std::fs::read(&mp4).unwrap();
    std::fs::write(&mp4, &bytes[..bytes.len() / 2]).unwrap();
    let e = VideoSource::open(&mp4, VideoSourceOptions::default()).unwrap_err();
    assert!(e.to_string().contains("cut.mp4"), "{e}");
}

#[test]
fn non_video_inputs_and_bad_outputs_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| -> PathBuf { dir.path().join(name) };
    let open = |path: &Path| VideoSource::open(path, VideoSourceOptions::default()).unwrap_err();

    std::fs::write(
        p("notes.mkv"),
        b"this is not a video, just some text\n".repeat(20),
    )
    .unwrap();
    let e = open(&p("notes.mkv"));
    assert!(matches!(e, Error::InvalidFile { .. }), "{e:?}");
    assert!(e.to_string().contains("notes.mkv"), "{e}");

    let e = open(&p("missing.mp4"));
    assert!(
        matches!(e, Error::Io { .. }) && e.to_string().contains("missing.mp4"),
        "{e}"
    );

    // Audio only: a valid file without a video stream.
    run(
        Command::new("ffmpeg")
            .args(["-v", "error", "-f", "lavfi", "-i", "sine=duration=0.1"])
            .arg(p("tone.mkv")),
        None,
    );
    let e = open(&p("tone.mkv"));
    assert!(
        e.to_string().contains("tone.mkv") && e.to_string().contains("no video stream"),
        "{e}"
    );

    // Untagged 10-bit Y′CbCr: the transfer is unknown, so the file is refused at open…
    run(
        Command::new("ffmpeg")
            .args([
                "-v",
                "error",
                "-f",
                "lavfi",
                "-i",
                "testsrc=size=64x32:rate=10",
            ])
            .args(["-frames:v", "2", "-pix_fmt", "yuv420p10le", "-c:v", "ffv1"])
            .arg(p("untagged.mkv")),
        None,
    );
    let e = open(&p("untagged.mkv"));
    assert!(
        matches!(e, Error::NotSupported { .. }) && e.to_string().contains("transfer"),
        "{e}"
    );
    // … unless the caller names it.
    let opts = VideoSourceOptions {
        transfer: Some(dynibl::io::video::Transfer::Pq),
        ..Default::default()
    };
    let frames: Vec<_> = VideoSource::open(p("untagged.mkv"), opts)
        .unwrap()
        .into_frames()
        .collect::<Result<_, _>>()
        .unwrap();
    assert_eq!(frames.len(), 2);

    // A pixel format dynibl does not convert.
    run(
        Command::new("ffmpeg")
            .args([
                "-v",
                "error",
                "-f",
                "lavfi",
                "-i",
                "testsrc=size=64x32:rate=10",
            ])
            .args(["-frames:v", "2", "-pix_fmt", "yuv410p", "-c:v", "ffv1"])
            .args(["-color_trc", "smpte2084"])
            .arg(p("yuv410p.mkv")),
        None,
    );
    let e = open(&p("yuv410p.mkv"));
    assert!(matches!(e, Error::NotSupported { .. }), "{e:?}");
    assert!(
        e.to_string()
            .contains("yuv410p.mkv: not supported: pixel format yuv410p"),
        "{e}"
    );

    // Outputs.
    let o = VideoSinkOptions::default();
    let config = |r: dynibl::Result<_>| matches!(r, Err(Error::Config { .. }));
    assert!(config(open_sink(p("odd.mp4"), 63, 32, &o)));
    assert!(config(open_sink(p("x.avi"), 64, 32, &o)));
    let ffv1 = VideoSinkOptions {
        codec: VideoCodec::Ffv1,
        ..Default::default()
    };
    assert!(config(open_sink(p("ffv1.mp4"), 64, 32, &ffv1)));
    let e = open_sink(p("no/such/dir/out.mp4"), 64, 32, &o).unwrap_err();
    assert!(e.to_string().contains("out.mp4"), "{e}");
    let mut sink = open_sink(p("size.mkv"), 64, 32, &ffv1).unwrap();
    let e = sink
        .write(&RenderedFrame::black(7, 0.0, 32, 32))
        .unwrap_err();
    assert!(matches!(e, Error::SizeMismatch { frame: 7, .. }), "{e:?}");
    sink.finish().unwrap();
    let e = sink
        .write(&RenderedFrame::black(8, 0.0, 64, 32))
        .unwrap_err();
    assert!(e.to_string().contains("finished"), "{e}");
}

#[test]
fn an_unfinished_sink_is_finalised_when_dropped_and_opens_through_source_open() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("dropped.mkv");
    let rate = FrameRate::new(25, 1).unwrap();
    {
        let mut sink = open_sink(&path, 64, 32, &fast(VideoCodec::Hevc10Hdr10, rate)).unwrap();
        for f in tile_frames(5, 64, 32, &PALETTE, 25.0) {
            sink.write(&f).unwrap();
        }
        // Dropped without finish, as when a pipeline stage fails.
    }
    check_stream(&path, &[("codec_name", "hevc")], 5, rate);
    let sd = first_frame_side_data(&path);
    assert_ne!(
        int_field(
            side_data(&sd, "Content light level metadata"),
            "max_content"
        ),
        0xA5A5,
        "the placeholder level was left in the file"
    );
    let opts = dynibl::source::SourceOptions {
        frames: Some(dynibl::source::pattern::FrameRange::new(1, 3, 2).unwrap()),
        ..Default::default()
    };
    let source = dynibl::source::open(path.to_str().unwrap(), &opts).unwrap();
    assert!(
        source.describe().starts_with("video "),
        "{}",
        source.describe()
    );
    let indices: Vec<i64> = source.into_frames().map(|f| f.unwrap().number).collect();
    assert_eq!(indices, [1, 3]);
    // Frames asked for past the end are missing frames.
    let opts = VideoSourceOptions {
        frames: Some(dynibl::source::pattern::FrameRange::new(3, 7, 1).unwrap()),
        ..Default::default()
    };
    let mut source = VideoSource::open(&path, opts).unwrap();
    assert_eq!(source.next_frame().unwrap().unwrap().number, 3);
    assert_eq!(source.next_frame().unwrap().unwrap().number, 4);
    let e = source.next_frame().unwrap_err();
    assert!(matches!(e, Error::MissingFrame { frame: 5, .. }), "{e:?}");
    assert!(source.next_frame().unwrap().is_none());
}

#[test]
fn single_frame_videos_have_a_valid_timeline() {
    let dir = tempfile::tempdir().unwrap();
    let rate = FrameRate::new(24, 1).unwrap();
    let frames = tile_frames(1, 32, 16, &PALETTE, 24.0);
    for (codec, name) in [
        (VideoCodec::H264Sdr, "one.mp4"),
        (VideoCodec::Hevc10Hdr10, "one_hdr.mp4"),
    ] {
        let path = dir.path().join(name);
        write_video(&path, &frames, &fast(codec, rate));
        check_stream(&path, &[], 1, rate);
    }
    // x265 refuses pictures under 16×16; dynibl says so before trying.
    let e = open_sink(
        dir.path().join("tiny.mp4"),
        8,
        8,
        &fast(VideoCodec::Hevc10Hdr10, rate),
    );
    assert!(matches!(e, Err(Error::Config { .. })));
}
