//! What a new user meets in the first hour, end to end through the `dynibl` binary: a still
//! HDRI renders one frame unless something animates it, the logging options close every
//! command's help, `--video` writes the containers its help names (`.mov` through FFmpeg's mov
//! muxer), and the README's ffmpeg pipe recipe hands dynibl linear light, as dynibl's own video
//! decoding does, not PQ code values.

use dynibl::source::EnvSource;
use dynibl::source::video::{VideoSource, VideoSourceOptions};
use std::io::Write;
use std::path::Path;
use std::process::{Command, Output, Stdio};

fn dynibl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dynibl"))
        .args(args)
        .output()
        .expect("the dynibl binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The fixture HDRI, from the crate root.
fn city() -> String {
    format!("{}/fixtures/hdri/city.exr", env!("CARGO_MANIFEST_DIR"))
}

/// The files in `dir` whose names start with `prefix`.
fn count_files(dir: &Path, prefix: &str) -> usize {
    std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok())
                .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
                .count()
        })
        .unwrap_or(0)
}

/// Runs `command` (`render` or `stream`) on the fixture HDRI with `extra` flags and returns
/// how many EXR frames it wrote.
fn frames_written(command: &str, extra: &[&str]) -> usize {
    let dir = tempfile::tempdir().unwrap();
    let pattern = dir.path().join("f.%04d.exr");
    let city = city();
    let mut args = vec![
        command,
        "--env",
        &city,
        "--size",
        "16x16",
        "--spp",
        "1",
        "-o",
        pattern.to_str().unwrap(),
        "-q",
    ];
    args.extend_from_slice(extra);
    let o = dynibl(&args);
    assert!(o.status.success(), "{args:?}: {}", stderr(&o));
    count_files(dir.path(), "f.")
}

#[test]
fn a_still_image_renders_one_frame_unless_something_animates_it() {
    for command in ["render", "stream"] {
        assert_eq!(frames_written(command, &[]), 1, "{command}, a still image");
        assert_eq!(
            frames_written(command, &["--spin", "10"]),
            24,
            "{command} --spin"
        );
        assert_eq!(
            frames_written(command, &["--exposure-ramp", "-1:1"]),
            24,
            "{command} --exposure-ramp"
        );
        assert_eq!(
            frames_written(command, &["--frame-count", "3"]),
            3,
            "{command} --frame-count 3"
        );
        assert_eq!(
            frames_written(command, &["--frames", "5-6"]),
            2,
            "{command} --frames 5-6"
        );
    }
}

#[test]
fn the_synthetic_sky_still_renders_24_frames_by_default() {
    let dir = tempfile::tempdir().unwrap();
    let pattern = dir.path().join("s.%04d.exr");
    let o = dynibl(&[
        "render",
        "--env",
        "synthetic",
        "--env-size",
        "64x32",
        "--size",
        "8x8",
        "--spp",
        "1",
        "-o",
        pattern.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(count_files(dir.path(), "s."), 24);
}

/// The option lines of a help text (`  -o, --output …`, `      --spp …`), in order.
fn option_lines(help: &str) -> Vec<String> {
    help.lines()
        .map(str::trim_start)
        .filter(|l| l.starts_with("--") || (l.starts_with('-') && l.contains(", --")))
        .map(str::to_owned)
        .collect()
}

#[test]
fn logging_options_close_every_commands_help_and_stay_global() {
    for command in ["render", "stream", "synth", "info", "compare", "evaluate"] {
        let o = dynibl(&[command, "--help"]);
        assert!(o.status.success(), "{command} --help: {}", stderr(&o));
        let help = String::from_utf8_lossy(&o.stdout).into_owned();
        let lines = option_lines(&help);
        let n = lines.len();
        assert!(n > 2, "{command}: {lines:?}");
        assert!(
            lines[n - 2].starts_with("-v, --verbose") && lines[n - 1].starts_with("-q, --quiet"),
            "{command}: the last options are {:?}",
            &lines[n - 2..]
        );
        assert!(
            help.contains("\nLogging:\n"),
            "{command}: no Logging heading"
        );
    }
    // Before or after the command, -q still parses (here it silences the summary's warnings).
    for args in [
        &["-q", "synth", "--help"][..],
        &["synth", "-q", "--help"][..],
        &["synth", "-vv", "--help"][..],
    ] {
        assert!(dynibl(args).status.success(), "{args:?}");
    }
}

/// Runs `program` with `args`, or `None` when it is not installed (outside CI, which must
/// have it).
fn tool(program: &str, args: &[&str], stdin: Option<&[u8]>) -> Option<Vec<u8>> {
    let child = Command::new(program)
        .args(args)
        .stdin(if stdin.is_some() {
            Stdio::piped()
        } else {
            Stdio::null()
        })
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn();
    let mut child = match child {
        Ok(c) => c,
        Err(_) => {
            assert!(
                std::env::var_os("CI").is_none(),
                "{program} must be installed in CI"
            );
            eprintln!("{program} not installed; skipping");
            return None;
        }
    };
    if let Some(bytes) = stdin {
        let mut pipe = child.stdin.take().unwrap();
        let bytes = bytes.to_vec();
        // Written from a thread of its own, so that a full stdout pipe cannot deadlock it.
        std::thread::spawn(move || pipe.write_all(&bytes).unwrap());
    }
    let o = child.wait_with_output().unwrap();
    assert!(
        o.status.success(),
        "{program} {args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    Some(o.stdout)
}

#[test]
fn video_writes_mov_through_the_mov_muxer_and_the_error_names_every_container() {
    let dir = tempfile::tempdir().unwrap();
    let mov = dir.path().join("lit.mov");
    let o = dynibl(&[
        "stream",
        "--env",
        "synthetic",
        "--env-size",
        "64x32",
        "--frame-count",
        "4",
        "--size",
        "32x32",
        "--spp",
        "1",
        "--video",
        mov.to_str().unwrap(),
        "--video-codec",
        "hevc",
        "-q",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let Some(probe) = tool(
        "ffprobe",
        &[
            "-v",
            "error",
            "-count_frames",
            "-show_entries",
            "format_tags=major_brand:stream=codec_name,color_transfer,nb_read_frames",
            "-of",
            "default=noprint_wrappers=1",
            mov.to_str().unwrap(),
        ],
        None,
    ) else {
        return;
    };
    let probe = String::from_utf8_lossy(&probe).into_owned();
    // QuickTime's brand: the mov muxer, not the mp4 one (whose brand is isom).
    assert!(probe.contains("major_brand=qt"), "{probe}");
    assert!(probe.contains("codec_name=hevc"), "{probe}");
    assert!(probe.contains("color_transfer=smpte2084"), "{probe}");
    assert!(probe.contains("nb_read_frames=4"), "{probe}");

    let avi = dir.path().join("lit.avi");
    let o = dynibl(&[
        "stream",
        "--env",
        "synthetic",
        "--frame-count",
        "1",
        "--size",
        "16x16",
        "--video",
        avi.to_str().unwrap(),
    ]);
    assert!(!o.status.success());
    let err = stderr(&o);
    for ext in [".mp4", ".mov", ".mkv"] {
        assert!(err.contains(ext), "the error does not name {ext}: {err}");
    }
    let help = String::from_utf8_lossy(&dynibl(&["stream", "--help"]).stdout).into_owned();
    for ext in [".mp4", ".mov", ".mkv"] {
        assert!(help.contains(ext), "--video's help does not name {ext}");
    }
}

/// Mean of each plane of headerless planar `gbrpf32le` frames, as (R, G, B).
fn planar_mean(raw: &[u8], w: usize, h: usize) -> [f64; 3] {
    let plane = w * h;
    let floats: Vec<f32> = raw
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    assert_eq!(floats.len() % (3 * plane), 0, "whole frames");
    let mut sums = [0.0f64; 3]; // G, B, R planes
    for frame in floats.chunks_exact(3 * plane) {
        for (p, sum) in sums.iter_mut().enumerate() {
            *sum += frame[p * plane..(p + 1) * plane]
                .iter()
                .map(|&v| f64::from(v))
                .sum::<f64>();
        }
    }
    let n = (floats.len() / 3) as f64;
    [sums[2] / n, sums[0] / n, sums[1] / n]
}

#[test]
fn the_readme_pipe_recipe_hands_dynibl_linear_light_as_its_own_decoding_does() {
    // A PQ HEVC clip of known linear radiance (a ramp from 0.01 to 20 units, 100 cd/m² each),
    // made the way a camera's HDR10 file is.
    let (w, h, frames) = (64usize, 32usize, 2usize);
    let mut raw = Vec::with_capacity(frames * 3 * w * h * 4);
    for _ in 0..frames {
        for tint in [0.9f32, 0.6, 1.0] {
            for j in 0..h {
                for i in 0..w {
                    let t = (i + j * w) as f32 / (w * h) as f32;
                    let v = tint * 0.01 * (2000.0f32).powf(t);
                    raw.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
    }
    let dir = tempfile::tempdir().unwrap();
    let clip = dir.path().join("capture.mkv");
    let size = format!("{w}x{h}");
    let made = tool(
        "ffmpeg",
        &[
            "-v",
            "error",
            "-f",
            "rawvideo",
            "-pix_fmt",
            "gbrpf32le",
            "-s",
            &size,
            "-r",
            "30",
            "-i",
            "-",
            "-vf",
            "zscale=tin=linear:npl=100:pin=bt709:t=smpte2084:p=bt2020:m=2020_ncl:r=limited,\
             format=yuv420p10le",
            "-c:v",
            "libx265",
            "-x265-params",
            "lossless=1:log-level=error",
            "-color_primaries",
            "bt2020",
            "-color_trc",
            "smpte2084",
            "-colorspace",
            "bt2020nc",
            clip.to_str().unwrap(),
        ],
        Some(&raw),
    );
    if made.is_none() {
        return;
    }
    // dynibl's own decoding (`--env capture.mkv`).
    let mut source = VideoSource::open(&clip, VideoSourceOptions::default()).unwrap();
    let mut own = [0.0f64; 3];
    let mut n = 0usize;
    while let Some(frame) = source.next_frame().unwrap() {
        for t in frame.texels() {
            own[0] += f64::from(t.x);
            own[1] += f64::from(t.y);
            own[2] += f64::from(t.z);
            n += 1;
        }
    }
    let own = own.map(|s| s / n as f64);
    let decode = |filter: &str| {
        let raw = tool(
            "ffmpeg",
            &[
                "-v",
                "error",
                "-i",
                clip.to_str().unwrap(),
                "-vf",
                filter,
                "-f",
                "rawvideo",
                "-",
            ],
            None,
        )
        .unwrap();
        planar_mean(&raw, w, h)
    };
    // The README's recipe: linear light, 100 cd/m² per unit, Rec. 709 primaries.
    let linear = decode("zscale=t=linear:npl=100:p=bt709,format=gbrpf32le");
    // The old recipe: planar float PQ code values.
    let codes = decode("format=gbrpf32le");
    eprintln!("means (R, G, B): dynibl {own:?}, zscale linear {linear:?}, PQ codes {codes:?}");
    for c in 0..3 {
        let rel = (linear[c] - own[c]).abs() / own[c];
        assert!(
            rel < 0.01,
            "channel {c}: the recipe's mean {} is not dynibl's {} (within 1%)",
            linear[c],
            own[c]
        );
        let off = (codes[c] - own[c]).abs() / own[c];
        assert!(
            off > 0.5,
            "channel {c}: PQ code values ({}) should be far from linear light ({})",
            codes[c],
            own[c]
        );
    }
}
