//! Streams on standard input and output: PFM and raw gbrpf32le streams made by the ffmpeg CLI
//! are read frame-exact (the two layouts of the same frames agree bit for bit, rows and planes in
//! the right order); a stream cut mid-frame is an error naming the frame while the frames before
//! it are rendered and written; `dynibl stream` reads stdin and writes PFM to stdout.

use dynibl::error::Error;
use dynibl::estimator::{self, EstimatorConfig, Method, ShadingPoints};
use dynibl::filter::FilterConfig;
use dynibl::frame::EnvFrame;
use dynibl::io::exr::{ExrWriteOptions, read_exr};
use dynibl::output::ExrSequenceSink;
use dynibl::pipeline::{self, EnvPreparer, PipelineConfig, RenderJob, Stage, StageError};
use dynibl::scene::{LoadOptions, Scene};
use dynibl::source::EnvSource;
use dynibl::source::pattern::SequencePattern;
use dynibl::source::stream::{PfmStream, RawStream, STDIN_NAME};
use std::io::{Cursor, Write};
use std::path::Path;
use std::process::{Command, Stdio};

mod common;

const FRAMES: usize = 5;
const TESTSRC: &str = "testsrc2=size=64x32:rate=10";

/// Runs ffmpeg with `args` and returns what it wrote to stdout; `None` when ffmpeg is not
/// installed (outside CI, which must have it).
fn ffmpeg(args: &[&str]) -> Option<Vec<u8>> {
    let mut full = vec!["-hide_banner", "-loglevel", "error", "-nostdin"];
    full.extend_from_slice(args);
    match Command::new("ffmpeg").args(&full).output() {
        Ok(o) => {
            assert!(
                o.status.success(),
                "ffmpeg {args:?} failed: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            Some(o.stdout)
        }
        Err(_) => {
            assert!(
                std::env::var_os("CI").is_none(),
                "ffmpeg must be installed in CI"
            );
            eprintln!("ffmpeg not installed; skipping");
            None
        }
    }
}

/// Runs ffmpeg with `stdin` piped in (ffmpeg must be installed: only called after [`ffmpeg`]
/// found it).
fn ffmpeg_filter(args: &[&str], stdin: Vec<u8>) -> Vec<u8> {
    let mut full = vec!["-hide_banner", "-loglevel", "error"];
    full.extend_from_slice(args);
    let mut child = Command::new("ffmpeg")
        .args(&full)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut input = child.stdin.take().unwrap();
    let writer = std::thread::spawn(move || input.write_all(&stdin));
    let out = child.wait_with_output().unwrap();
    writer.join().unwrap().unwrap();
    assert!(
        out.status.success(),
        "ffmpeg {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

/// `FRAMES` frames of ffmpeg's testsrc2 encoded with `output_args`.
fn testsrc(output_args: &[&str]) -> Option<Vec<u8>> {
    let mut args = vec!["-f", "lavfi", "-i", TESTSRC, "-frames:v", "5"];
    args.extend_from_slice(output_args);
    ffmpeg(&args)
}

fn read_all(mut s: impl EnvSource) -> Vec<EnvFrame> {
    let mut out = Vec::new();
    while let Some(f) = s.next_frame().unwrap() {
        out.push(f);
    }
    out
}

fn bits(f: &EnvFrame) -> Vec<[u32; 3]> {
    f.texels()
        .iter()
        .map(|t| t.to_array().map(f32::to_bits))
        .collect()
}

/// Length of the header of the PFM frame that starts `bytes`: three lines.
fn pfm_header_len(bytes: &[u8]) -> usize {
    let mut newlines = 0;
    for (k, &b) in bytes.iter().enumerate() {
        if b == b'\n' {
            newlines += 1;
            if newlines == 3 {
                return k + 1;
            }
        }
    }
    panic!("no PFM header");
}

#[test]
fn ffmpeg_pfm_and_raw_streams_are_read_frame_exact() {
    let Some(raw) = testsrc(&["-pix_fmt", "gbrpf32le", "-f", "rawvideo", "-"]) else {
        return;
    };
    // ffmpeg's default PFM is big-endian (scale 1); ask for little-endian too (scale -1).
    let pfm_be = testsrc(&["-c:v", "pfm", "-f", "image2pipe", "-"]).unwrap();
    let pfm_le = testsrc(&[
        "-pix_fmt",
        "gbrpf32le",
        "-c:v",
        "pfm",
        "-f",
        "image2pipe",
        "-",
    ])
    .unwrap();
    assert_eq!(raw.len(), FRAMES * 64 * 32 * 12);
    for (pfm, scale) in [(&pfm_be, "1.000000"), (&pfm_le, "-1.000000")] {
        let header = format!("PF\n64 32\n{scale}\n");
        assert_eq!(&pfm[..header.len()], header.as_bytes());
        assert_eq!(pfm_header_len(pfm), header.len());
        assert_eq!(pfm.len(), FRAMES * (header.len() + 64 * 32 * 12));
    }

    let from_raw = read_all(RawStream::new(Cursor::new(raw), STDIN_NAME, (64, 32), 10.0).unwrap());
    let be = PfmStream::new(Cursor::new(pfm_be), STDIN_NAME, 10.0).unwrap();
    assert_eq!(be.size(), Some((64, 32)));
    let from_be = read_all(be);
    let from_le = read_all(PfmStream::new(Cursor::new(pfm_le), STDIN_NAME, 10.0).unwrap());
    assert_eq!(from_raw.len(), FRAMES);
    assert_eq!(from_be.len(), FRAMES);
    assert_eq!(from_le.len(), FRAMES);
    for k in 0..FRAMES {
        let (r, b, l) = (&from_raw[k], &from_be[k], &from_le[k]);
        assert_eq!((r.width(), r.height()), (64, 32));
        assert_eq!(
            (r.number, b.number, l.number),
            (k as i64, k as i64, k as i64)
        );
        assert!((r.time - k as f64 / 10.0).abs() < 1e-12 && b.time == r.time);
        // Rows bottom-to-top (PFM) and top-to-bottom (raw), interleaved RGB and planar GBR:
        // any slip in either layout breaks the equality.
        assert!(
            bits(r) == bits(b),
            "frame {k}: raw and big-endian PFM differ"
        );
        assert!(
            bits(r) == bits(l),
            "frame {k}: raw and little-endian PFM differ"
        );
    }
    // The frames are real pictures that move: not constant, not all equal.
    assert_ne!(bits(&from_raw[0]), bits(&from_raw[4]));
    let t = from_raw[0].texels();
    assert!(t.iter().any(|&p| p != t[0]));
}

#[test]
fn rows_and_channels_land_where_ffmpeg_put_them() {
    // Red above blue: the top rows must come out red in both layouts.
    let graph = "color=c=red:s=8x2:r=10[a];color=c=blue:s=8x2:r=10[b];[a][b]vstack";
    let base = [
        "-f",
        "lavfi",
        "-i",
        graph,
        "-frames:v",
        "1",
        "-pix_fmt",
        "gbrpf32le",
    ];
    let Some(raw) = ffmpeg(&[&base[..], &["-f", "rawvideo", "-"]].concat()) else {
        return;
    };
    let pfm = ffmpeg(&[&base[..], &["-c:v", "pfm", "-f", "image2pipe", "-"]].concat()).unwrap();
    for frame in [
        RawStream::new(Cursor::new(raw), "raw", (8, 4), 10.0)
            .unwrap()
            .next_frame()
            .unwrap()
            .unwrap(),
        PfmStream::new(Cursor::new(pfm), "pfm", 10.0)
            .unwrap()
            .next_frame()
            .unwrap()
            .unwrap(),
    ] {
        let (top, bottom) = (frame.texel(3, 0), frame.texel(3, 3));
        assert!(top.x > 0.9 && top.y < 0.1 && top.z < 0.1, "top {top}");
        assert!(
            bottom.z > 0.9 && bottom.x < 0.1 && bottom.y < 0.1,
            "bottom {bottom}"
        );
    }
}

#[test]
fn grey_pfm_from_ffmpeg_is_replicated_to_rgb() {
    let Some(raw) = testsrc(&["-pix_fmt", "grayf32le", "-f", "rawvideo", "-"]) else {
        return;
    };
    let pfm = testsrc(&[
        "-pix_fmt",
        "grayf32le",
        "-c:v",
        "pfm",
        "-f",
        "image2pipe",
        "-",
    ])
    .unwrap();
    assert!(pfm.starts_with(b"Pf\n64 32\n"));
    let frames = read_all(PfmStream::new(Cursor::new(pfm), STDIN_NAME, 10.0).unwrap());
    assert_eq!(frames.len(), FRAMES);
    let n = 64 * 32;
    for (k, f) in frames.iter().enumerate() {
        let plane = &raw[k * n * 4..(k + 1) * n * 4];
        for (t, c) in f.texels().iter().zip(plane.chunks_exact(4)) {
            let v = f32::from_le_bytes(c.try_into().unwrap());
            assert!(t.x.to_bits() == v.to_bits() && t.y == v && t.z == v);
        }
    }
}

/// A PFM stream of `frames` frames of `w`×`h` with distinct values, written by hand.
fn synthetic_pfm(frames: usize, w: usize, h: usize) -> Vec<u8> {
    let mut out = Vec::new();
    for k in 0..frames {
        out.extend(format!("PF\n{w} {h}\n-1.0\n").as_bytes());
        for i in 0..w * h * 3 {
            out.extend(((k * 1000 + i) as f32 * 0.01).to_le_bytes());
        }
    }
    out
}

#[test]
fn a_stream_cut_mid_frame_is_an_error_naming_the_frame_and_zero_bytes_is_a_clean_end() {
    let frame_bytes = 12 + 4 * 2 * 3 * 4;
    let full = synthetic_pfm(4, 4, 2);
    assert_eq!(full.len(), 4 * frame_bytes);
    // Cut inside frame 3's pixels, inside its header, and right after its magic number.
    for cut in [
        3 * frame_bytes + 20,
        3 * frame_bytes + 5,
        3 * frame_bytes + 2,
    ] {
        let mut s = PfmStream::new(Cursor::new(full[..cut].to_vec()), STDIN_NAME, 30.0).unwrap();
        for k in 0..3 {
            assert_eq!(s.next_frame().unwrap().unwrap().number, k);
        }
        let e = s.next_frame().unwrap_err();
        assert!(
            matches!(&e, Error::InvalidFile { frame: Some(3), path, .. } if path == Path::new(STDIN_NAME)),
            "cut at {cut}: {e}"
        );
        assert!(e.to_string().starts_with("<stdin> (frame 3): "), "{e}");
        assert!(
            s.next_frame().unwrap().is_none(),
            "the stream ends after the error"
        );
    }
    // Raw: three and a half frames (bytes below 0x3f, so that every sample is a small float:
    // radiance beyond `MAX_RADIANCE` is refused).
    let raw: Vec<u8> = (0..(3 * 24 + 12) * 4).map(|b| (b % 61) as u8).collect();
    let mut s = RawStream::new(Cursor::new(raw), STDIN_NAME, (4, 2), 30.0).unwrap();
    for _ in 0..3 {
        assert!(s.next_frame().unwrap().is_some());
    }
    let e = s.next_frame().unwrap_err();
    assert!(e.to_string().contains("<stdin> (frame 3)") && e.to_string().contains("cut short"));
    // Zero bytes, and the end exactly at a frame boundary, end the stream cleanly.
    let empty = PfmStream::new(Cursor::new(Vec::new()), STDIN_NAME, 30.0).unwrap();
    assert!(read_all(empty).is_empty());
    assert!(
        read_all(RawStream::new(Cursor::new(Vec::new()), STDIN_NAME, (4, 2), 30.0).unwrap())
            .is_empty()
    );
    assert_eq!(
        read_all(PfmStream::new(Cursor::new(full), STDIN_NAME, 30.0).unwrap()).len(),
        4
    );
    // Not PFM at all.
    let e =
        PfmStream::new(Cursor::new(b"P6\n1 1\n255\n...".to_vec()), STDIN_NAME, 30.0).unwrap_err();
    assert!(e.to_string().contains("not a PFM frame"), "{e}");
}

#[test]
fn a_cut_stream_stops_the_pipeline_after_writing_the_frames_before_the_cut() {
    let dir = tempfile::tempdir().unwrap();
    let full = synthetic_pfm(6, 32, 16);
    let frame_bytes = full.len() / 6;
    let cut = full[..4 * frame_bytes + frame_bytes / 2].to_vec();
    let pattern = dir.path().join("cut.%04d.exr");
    let pattern = SequencePattern::parse(pattern.to_str().unwrap()).unwrap();
    let scene = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some((24, 16)),
            ..Default::default()
        },
    )
    .unwrap();
    let points = ShadingPoints::build(&scene, 1);
    let job = RenderJob {
        estimator: Box::new(estimator::estimator(
            Method::Mis,
            EstimatorConfig {
                spp: 2,
                ..Default::default()
            },
        )),
        points: &points,
        bvh: scene.bvh(),
    };
    let e = pipeline::run(
        Box::new(PfmStream::new(Cursor::new(cut), STDIN_NAME, 30.0).unwrap()),
        EnvPreparer::new(FilterConfig::default(), 0.0, Default::default()).unwrap(),
        job,
        vec![Box::new(ExrSequenceSink::new(
            pattern.clone(),
            ExrWriteOptions::default(),
        ))],
        &PipelineConfig::default(),
    )
    .unwrap_err();
    assert_eq!((e.stage, e.position), (Stage::Source, 4));
    assert!(
        matches!(
            &e.cause,
            StageError::Failed(Error::InvalidFile { frame: Some(4), .. })
        ),
        "{e}"
    );
    assert!(
        e.to_string().contains("<stdin> (frame 4): frame cut short"),
        "{e}"
    );
    assert_eq!(e.report.frames, 4);
    for k in 0..4 {
        let image = read_exr(pattern.path(k)).unwrap();
        assert_eq!((image.width(), image.height()), (24, 16));
    }
    assert!(!pattern.path(4).exists());
}

// ---- the command line ----

const RENDER: [&str; 6] = ["--size", "32x24", "--spp", "2", "--method", "mis"];

#[test]
fn dynibl_stream_reads_stdin_and_writes_pfm_to_stdout() {
    let Some(raw) = testsrc(&["-pix_fmt", "gbrpf32le", "-f", "rawvideo", "-"]) else {
        return;
    };
    let pfm = testsrc(&["-c:v", "pfm", "-f", "image2pipe", "-"]).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("profile.json");
    let json_s = json.to_str().unwrap();

    // Raw frames in, PFM out on stdout.
    let mut args = vec![
        "stream",
        "--env",
        "-",
        "--video-size",
        "64x32",
        "--framerate",
        "10",
        "-o",
        "-",
        "--profile",
        "--profile-json",
        json_s,
    ];
    args.extend(RENDER);
    let o = common::dynibl_with_stdin(&args, raw);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stderr}");
    assert!(stderr.contains("bottleneck:"), "no profile table: {stderr}");
    let piped =
        read_all(PfmStream::new(Cursor::new(o.stdout.clone()), "<dynibl stdout>", 10.0).unwrap());
    assert_eq!(piped.len(), FRAMES);
    assert!(piped.iter().all(|f| (f.width(), f.height()) == (32, 24)));
    // ffmpeg decodes dynibl's PFM stream to the same floats, the right way up.
    let decoded = ffmpeg_filter(
        &[
            "-f",
            "image2pipe",
            "-c:v",
            "pfm",
            "-i",
            "-",
            "-pix_fmt",
            "gbrpf32le",
            "-f",
            "rawvideo",
            "-",
        ],
        o.stdout.clone(),
    );
    let by_ffmpeg =
        read_all(RawStream::new(Cursor::new(decoded), "ffmpeg", (32, 24), 10.0).unwrap());
    assert_eq!(by_ffmpeg.len(), FRAMES);
    for (a, b) in by_ffmpeg.iter().zip(&piped) {
        assert!(
            bits(a) == bits(b),
            "frame {}: ffmpeg reads the PFM output differently",
            a.number
        );
    }
    let profile: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(profile["frames"], FRAMES as u64);
    assert_eq!(profile["stages"].as_array().unwrap().len(), 4);

    // The same frames as PFM in, EXRs out: the same images, bit for bit.
    let pattern = dir.path().join("r.%04d.exr");
    let mut args = vec![
        "stream",
        "--env",
        "-",
        "--fps",
        "10",
        "-o",
        pattern.to_str().unwrap(),
    ];
    args.extend(RENDER);
    let o = common::dynibl_with_stdin(&args, pfm.clone());
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let pattern = SequencePattern::parse(pattern.to_str().unwrap()).unwrap();
    for (k, f) in piped.iter().enumerate() {
        let exr = read_exr(pattern.path(k as i64)).unwrap();
        assert!(
            bits(&exr) == bits(f),
            "frame {k}: PFM output differs from the EXR"
        );
    }

    // Cut mid-frame: a failure naming stdin and the frame, the earlier frames written.
    let cut_dir = dir.path().join("cut");
    std::fs::create_dir(&cut_dir).unwrap();
    let cut_pattern = cut_dir.join("c.%04d.exr");
    let frame_bytes = pfm.len() / FRAMES;
    let video = dir.path().join("cut.mkv");
    let mut args = vec![
        "stream",
        "--env",
        "-",
        "-o",
        cut_pattern.to_str().unwrap(),
        "--video",
        video.to_str().unwrap(),
        "--video-codec",
        "ffv1",
    ];
    args.extend(RENDER);
    let o = common::dynibl_with_stdin(&args, pfm[..3 * frame_bytes + 100].to_vec());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        stderr.contains("source stage failed") && stderr.contains("<stdin> (frame 3)"),
        "{stderr}"
    );
    let mut files: Vec<_> = std::fs::read_dir(&cut_dir)
        .unwrap()
        .map(|f| f.unwrap().file_name().into_string().unwrap())
        .collect();
    files.sort();
    assert_eq!(files, ["c.0000.exr", "c.0001.exr", "c.0002.exr"]);
    // The video was finalised with the three frames encoded before the failure.
    let probe = Command::new("ffprobe")
        .args(["-v", "error", "-count_frames", "-select_streams", "v:0"])
        .args(["-show_entries", "stream=nb_read_frames", "-of", "csv=p=0"])
        .arg(&video)
        .output()
        .unwrap();
    assert!(
        probe.status.success(),
        "{}",
        String::from_utf8_lossy(&probe.stderr)
    );
    assert_eq!(String::from_utf8_lossy(&probe.stdout).trim(), "3");
}
