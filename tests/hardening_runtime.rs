//! Runtime safety of the `dynibl` binary: sizes past their limits and allocations that cannot be
//! made are clear errors; SIGINT and SIGTERM finish every output; outputs never overwrite the
//! inputs or each other, nor the files of a second run; output folders are made before the
//! first frame; numbers and frame lists are checked when parsed; a hole in a sequence is an
//! error; logs are plain text off a terminal, summarise invalid texels once and name frames by
//! their own numbers.

use dynibl::estimator::{self, EstimatorConfig, Method, ShadingPoints};
use dynibl::frame::{EnvFrame, RenderedFrame};
use dynibl::io::exr::{ExrWriteOptions, read_exr, write_exr};
use dynibl::output::FrameSink;
use dynibl::pipeline::{self, EnvPreparer, PipelineConfig, RenderJob, Stage};
use dynibl::scene::{LoadOptions, Scene};
use dynibl::source::exr_sequence::ExrSequence;
use dynibl::source::synthetic::{SyntheticConfig, SyntheticSource};
use glam::Vec3;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_dynibl");

fn dynibl(args: &[&str]) -> Output {
    let child = Command::new(BIN)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("the dynibl binary runs");
    wait_output(child, 120, args)
}

/// Waits for `child` at most `secs` seconds; a child still running then is killed and the test
/// fails (a hang is a failure, not a stuck test).
fn wait_output(mut child: Child, secs: u64, what: &[&str]) -> Output {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        if child.try_wait().unwrap().is_some() {
            return child.wait_with_output().unwrap();
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let o = child.wait_with_output().unwrap();
            panic!(
                "dynibl {what:?} still running after {secs} s: {}",
                String::from_utf8_lossy(&o.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Asserts a clean failure: exit status 1, no abort or panic, and a message with every one of
/// `needles`.
fn assert_fails_with(o: &Output, needles: &[&str]) {
    let e = stderr(o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(
        !e.contains("panicked") && !e.contains("memory allocation of"),
        "{e}"
    );
    for n in needles {
        assert!(e.contains(n), "`{n}` not in: {e}");
    }
}

fn write_frames(dir: &Path, name: impl Fn(i64) -> String, frames: &[i64], value: Vec3) {
    for &n in frames {
        let mut f = EnvFrame::constant(16, 8, value);
        f.number = n;
        write_exr(dir.join(name(n)), &f, &ExrWriteOptions::default()).unwrap();
    }
}

/// Names in `dir` ending in `.tmp` (temporary files of interrupted writes).
fn temporary_files(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect()
}

fn files_ending(dir: &Path, suffix: &str) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.to_string_lossy().ends_with(suffix))
        .collect();
    v.sort();
    v
}

/// `sh -c "ulimit -v KB; exec dynibl ARGS"`, with one rayon thread and few malloc arenas so
/// that the address space the run starts with does not grow with the machine's cores.
fn dynibl_with_memory_limit(kib: u64, args: &[&str]) -> Output {
    let quoted: Vec<String> = args.iter().map(|a| format!("'{a}'")).collect();
    let script = format!("ulimit -v {kib} && exec '{BIN}' {}", quoted.join(" "));
    let child = Command::new("sh")
        .args(["-c", &script])
        .env("RAYON_NUM_THREADS", "1")
        .env("MALLOC_ARENA_MAX", "2")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_output(child, 120, args)
}

// ---- 1. size-derived allocations ----

#[test]
fn a_render_size_past_the_limit_is_refused_not_an_abort() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("c.%04d.exr");
    let o = dynibl_with_memory_limit(
        8_000_000,
        &[
            "render",
            "--size",
            "32768x32768",
            "--frame-count",
            "1",
            "--env-size",
            "64x32",
            "-o",
            s(&out),
        ],
    );
    assert_fails_with(&o, &["--size", "32768x32768", "67108864"]);
}

#[test]
fn a_render_that_needs_more_memory_than_allowed_stops_before_allocating() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("c.%04d.exr");
    for command in ["render", "stream"] {
        let o = dynibl_with_memory_limit(
            4_000_000,
            &[
                command,
                "--size",
                "8192x8192",
                "--method",
                "pf",
                "--spp",
                "16",
                "--frame-count",
                "1",
                "--env-size",
                "64x32",
                "-o",
                s(&out),
            ],
        );
        assert_fails_with(&o, &["not enough memory", "8192x8192", "MiB", "--size"]);
        assert!(files_ending(dir.path(), ".exr").is_empty());
    }
}

// ---- 2 and 3. queues and stage threads ----

#[test]
fn queue_and_stage_threads_are_bounded() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("q.%04d.exr");
    let base = [
        "stream",
        "--frame-count",
        "2",
        "--size",
        "32x24",
        "--env-size",
        "64x32",
        "-o",
        s(&out),
    ];
    let mut args = base.to_vec();
    args.extend(["--queue", "1000000000"]);
    assert_fails_with(&dynibl(&args), &["--queue", "64"]);
    let mut args = base.to_vec();
    args.extend(["--stage-threads", "10000"]);
    assert_fails_with(&dynibl(&args), &["--stage-threads", "256"]);
    let mut args = base.to_vec();
    args.extend(["--queue", "64", "--stage-threads", "256"]);
    let o = dynibl(&args);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn a_stage_pool_the_system_refuses_is_an_error_not_a_hang() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("q.%04d.exr");
    // Too little address space for 256 thread stacks, enough for the rest of the run.
    let o = dynibl_with_memory_limit(
        500_000,
        &[
            "stream",
            "--stage-threads",
            "256",
            "--frame-count",
            "2",
            "--size",
            "32x24",
            "--env-size",
            "64x32",
            "-o",
            s(&out),
        ],
    );
    assert_fails_with(
        &o,
        &["cannot start a pool of 256 threads", "fewer stage threads"],
    );
    assert!(files_ending(dir.path(), ".exr").is_empty());
}

struct Count(usize, bool);

impl FrameSink for Count {
    fn write(&mut self, _: &RenderedFrame) -> dynibl::Result<()> {
        self.0 += 1;
        Ok(())
    }
    fn finish(&mut self) -> dynibl::Result<()> {
        self.1 = true;
        Ok(())
    }
}

#[test]
fn the_pipeline_refuses_configurations_past_its_limits_before_reading() {
    let scene = Scene::load(
        "builtin:sphere-plane",
        &LoadOptions {
            size: Some((16, 12)),
            ..Default::default()
        },
    )
    .unwrap();
    let points = ShadingPoints::build(&scene, 1);
    for config in [
        PipelineConfig {
            capacity: pipeline::MAX_CAPACITY + 1,
            ..Default::default()
        },
        PipelineConfig {
            stage_threads: pipeline::MAX_STAGE_THREADS + 1,
            ..Default::default()
        },
    ] {
        let sky = SyntheticSource::new(SyntheticConfig {
            width: 16,
            height: 8,
            frames: 2,
            ..Default::default()
        })
        .unwrap();
        let job = RenderJob {
            estimator: Box::new(estimator::estimator(
                Method::Mis,
                EstimatorConfig::default(),
            )),
            points: &points,
            bvh: scene.bvh(),
        };
        let prepare = EnvPreparer::new(Default::default(), 0.0, Default::default()).unwrap();
        let e = pipeline::run(
            Box::new(sky),
            prepare,
            job,
            vec![Box::new(Count(0, false))],
            &config,
        )
        .unwrap_err();
        assert_eq!(e.stage, Stage::Source);
        assert_eq!(e.report.frames, 0);
        assert!(e.to_string().contains("limit"), "{e}");
    }
}

// ---- 4. signals ----

/// Starts `dynibl ARGS` and sends it `signal` once `ready` holds (polled), then waits for it.
fn interrupt_when(args: &[&str], signal: &str, ready: impl Fn() -> bool) -> Output {
    let child = Command::new(BIN)
        .args(args)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(120);
    while !ready() {
        assert!(Instant::now() < deadline, "the run never became ready");
        std::thread::sleep(Duration::from_millis(20));
    }
    let status = Command::new("kill")
        .args([&format!("-{signal}"), &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    wait_output(child, 120, args)
}

/// Frames of a video by `ffprobe -count_frames`; `None` (with a message) without ffprobe.
fn ffprobe_frames(path: &Path) -> Option<u64> {
    let o = match Command::new("ffprobe")
        .args([
            "-v",
            "error",
            "-select_streams",
            "v:0",
            "-count_frames",
            "-show_entries",
            "stream=nb_read_frames",
            "-of",
            "csv=p=0",
        ])
        .arg(path)
        .output()
    {
        Ok(o) => o,
        Err(_) => {
            eprintln!(
                "ffprobe not installed; skipping the check of {}",
                path.display()
            );
            return None;
        }
    };
    assert!(
        o.status.success(),
        "ffprobe rejects {}: {}",
        path.display(),
        String::from_utf8_lossy(&o.stderr)
    );
    let text = String::from_utf8_lossy(&o.stdout);
    Some(
        text.trim()
            .parse()
            .unwrap_or_else(|_| panic!("ffprobe said `{text}`")),
    )
}

fn check_interrupted_stream(signal: &str, status: i32, video_name: &str, codec: &str) {
    let dir = tempfile::tempdir().unwrap();
    let frames = dir.path().join("f.%04d.exr");
    let video = dir.path().join(video_name);
    let d = dir.path().to_path_buf();
    let o = interrupt_when(
        &[
            "stream",
            "--frame-count",
            "100000",
            "--size",
            "64x48",
            "--env-size",
            "128x64",
            "--spp",
            "2",
            "-o",
            s(&frames),
            "--video",
            s(&video),
            "--video-codec",
            codec,
        ],
        signal,
        move || files_ending(&d, ".exr").len() >= 3,
    );
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(status), "{e}");
    assert!(e.contains(&format!("interrupted by SIG{signal}")), "{e}");
    let exrs = files_ending(dir.path(), ".exr");
    assert!(exrs.len() >= 3 && exrs.len() < 100000, "{}", exrs.len());
    for p in &exrs {
        let f = read_exr(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert_eq!((f.width(), f.height()), (64, 48));
    }
    assert_eq!(temporary_files(dir.path()), Vec::<String>::new());
    assert!(files_ending(dir.path(), ".dynibl-lock").is_empty());
    if let Some(n) = ffprobe_frames(&video) {
        assert_eq!(n, exrs.len() as u64, "every frame written is in the video");
    }
}

#[test]
fn sigint_during_stream_finishes_the_mp4_and_leaves_no_temporary_file() {
    check_interrupted_stream("INT", 130, "out.mp4", "h264");
}

#[test]
fn sigterm_during_stream_finishes_the_mkv() {
    check_interrupted_stream("TERM", 143, "out.mkv", "ffv1");
}

#[test]
fn sigint_during_render_stops_after_the_frame_in_flight() {
    let dir = tempfile::tempdir().unwrap();
    let pngs = dir.path().join("r.%04d.png");
    let exrs = dir.path().join("r.%04d.exr");
    let d = dir.path().to_path_buf();
    let o = interrupt_when(
        &[
            "render",
            "--frame-count",
            "100000",
            "--size",
            "64x48",
            "--env-size",
            "128x64",
            "-o",
            s(&exrs),
            "--png",
            s(&pngs),
        ],
        "INT",
        move || files_ending(&d, ".png").len() >= 2,
    );
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    let (e, p) = (
        files_ending(dir.path(), ".exr"),
        files_ending(dir.path(), ".png"),
    );
    assert_eq!(
        e.len(),
        p.len(),
        "every frame rendered went to both outputs"
    );
    for f in &e {
        read_exr(f).unwrap();
    }
    assert_eq!(temporary_files(dir.path()), Vec::<String>::new());
}

#[test]
fn sigint_during_synth_leaves_complete_frames_only() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s.%04d.exr");
    let d = dir.path().to_path_buf();
    let o = interrupt_when(
        &[
            "synth",
            "-o",
            s(&out),
            "--frames",
            "1-100000",
            "--size",
            "64x32",
        ],
        "INT",
        move || files_ending(&d, ".exr").len() >= 3,
    );
    assert_eq!(o.status.code(), Some(130), "{}", stderr(&o));
    for f in files_ending(dir.path(), ".exr") {
        read_exr(&f).unwrap();
    }
    assert_eq!(temporary_files(dir.path()), Vec::<String>::new());
}

// ---- 5 and 6. outputs over inputs and over each other ----

#[test]
fn an_output_that_would_overwrite_the_input_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    write_frames(
        dir.path(),
        |n| format!("in.{n:04}.exr"),
        &[1, 2, 3],
        Vec3::ONE,
    );
    let before: Vec<Vec<u8>> = (1..=3)
        .map(|n| std::fs::read(dir.path().join(format!("in.{n:04}.exr"))).unwrap())
        .collect();
    let env = dir.path().join("in.%04d.exr");
    let dot = format!("{}/./in.####.exr", dir.path().display());
    for (command, flag, out) in [
        ("render", "-o", s(&env).to_owned()),
        ("render", "-o", dot.clone()),
        ("render", "--png", dot.clone()),
        ("stream", "-o", dot.clone()),
    ] {
        let o = dynibl(&[command, "--env", s(&env), "--size", "16x12", flag, &out]);
        assert_fails_with(&o, &["in.0001.exr", "would overwrite this input", flag]);
    }
    // Through a symbolic link to the input's folder.
    #[cfg(unix)]
    {
        let link = dir.path().join("link");
        std::os::unix::fs::symlink(dir.path(), &link).unwrap();
        let o = dynibl(&[
            "render",
            "--env",
            s(&env),
            "--size",
            "16x12",
            "-o",
            s(&link.join("in.%04d.exr")),
        ]);
        assert_fails_with(&o, &["in.0001.exr", "would overwrite this input"]);
    }
    for n in 1..=3 {
        let now = std::fs::read(dir.path().join(format!("in.{n:04}.exr"))).unwrap();
        assert_eq!(now, before[n - 1], "input frame {n} changed");
    }
    // A single image and a scene file are inputs too.
    let image = dir.path().join("in.0001.exr");
    let o = dynibl(&[
        "render",
        "--env",
        s(&image),
        "--frames",
        "1",
        "--size",
        "16x12",
        "-o",
        s(&env),
    ]);
    assert_fails_with(&o, &["in.0001.exr", "would overwrite"]);
}

#[test]
fn outputs_that_would_overwrite_each_other_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let x = dir.path().join("x.%04d.exr");
    let x2 = format!("{}/x.####.exr", dir.path().display());
    let o = dynibl(&[
        "render",
        "--frame-count",
        "2",
        "--size",
        "16x12",
        "--env-size",
        "32x16",
        "-o",
        s(&x),
        "--png",
        &x2,
    ]);
    assert_fails_with(&o, &["x.0000.exr", "-o", "--png", "would both write"]);
    // A video named like a frame of an image sequence.
    let png = dir.path().join("v.%04d.mp4");
    let video = dir.path().join("v.0001.mp4");
    let o = dynibl(&[
        "stream",
        "--frame-count",
        "2",
        "--size",
        "16x12",
        "--env-size",
        "32x16",
        "--png",
        s(&png),
        "--video",
        s(&video),
    ]);
    assert_fails_with(&o, &["v.0001.mp4", "--video", "--png", "would both write"]);
    assert!(!video.exists());
    assert!(files_ending(dir.path(), ".exr").is_empty());
}

// ---- 7. two runs, one output ----

#[test]
fn a_second_run_writing_the_same_frames_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let first = dir.path().join("f.%04d.exr");
    let mut child = Command::new(BIN)
        .args([
            "stream",
            "--frame-count",
            "100000",
            "--size",
            "32x24",
            "--env-size",
            "64x32",
            "-o",
            s(&first),
        ])
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let deadline = Instant::now() + Duration::from_secs(120);
    while files_ending(dir.path(), ".exr").is_empty() {
        assert!(Instant::now() < deadline);
        std::thread::sleep(Duration::from_millis(20));
    }
    let second = format!("{}/f.####.exr", dir.path().display());
    let o = dynibl(&[
        "render",
        "--frames",
        "5000-5001",
        "--size",
        "32x24",
        "--env-size",
        "64x32",
        "-o",
        &second,
    ]);
    let _ = child.kill();
    let _ = child.wait();
    assert_fails_with(
        &o,
        &[
            "another dynibl run",
            &format!("pid {}", child.id()),
            ".dynibl-lock",
        ],
    );
    assert!(!dir.path().join("f.5000.exr").exists());
    // Once the first run is gone the lock is free.
    let o = dynibl(&[
        "render",
        "--frames",
        "5000",
        "--size",
        "32x24",
        "--env-size",
        "64x32",
        "-o",
        &second,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(dir.path().join("f.5000.exr").exists());
}

// ---- 8. output folders ----

#[test]
fn output_folders_are_made_and_checked_before_rendering() {
    let dir = tempfile::tempdir().unwrap();
    let exr = dir.path().join("a/b/f.%04d.exr");
    let png = dir.path().join("c/f.%04d.png");
    let o = dynibl(&[
        "render",
        "--frame-count",
        "2",
        "--size",
        "16x12",
        "--env-size",
        "32x16",
        "-o",
        s(&exr),
        "--png",
        s(&png),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(dir.path().join("a/b/f.0001.exr").is_file());
    assert!(dir.path().join("c/f.0001.png").is_file());
    assert!(files_ending(&dir.path().join("a/b"), ".dynibl-lock").is_empty());

    // A folder that cannot be made: the error names it before anything is rendered.
    let file = dir.path().join("plain.txt");
    std::fs::write(&file, b"x").unwrap();
    let bad = file.join("sub/f.%04d.exr");
    let good = dir.path().join("d/f.%04d.png");
    for command in ["render", "stream"] {
        let o = dynibl(&[
            command,
            "--frame-count",
            "2",
            "--size",
            "16x12",
            "--env-size",
            "32x16",
            "--png",
            s(&good),
            "-o",
            s(&bad),
        ]);
        assert_fails_with(&o, &["plain.txt", "cannot create the folder of -o"]);
        assert!(!dir.path().join("d/f.0000.png").exists());
    }
}

// ---- 9. numbers checked when parsed ----

#[test]
fn bad_numbers_are_refused_when_parsed() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("x.%04d.png");
    let base = [
        "render",
        "--frame-count",
        "1",
        "--size",
        "16x12",
        "--env-size",
        "32x16",
        "--png",
        s(&png),
    ];
    for (flag, value, message) in [
        ("--exposure", "NaN", "not a finite number"),
        ("--pixel-samples", "0", "from 1 to 256"),
        ("--candidates", "0", "from 1 to"),
        ("--spp", "0", "from 1 to"),
        ("--sun-intensity", "inf", "not a finite number"),
        ("--sun-intensity", "0", "more than 0 and at most 1e9"),
        ("--fps", "NaN", "not a finite number"),
    ] {
        let mut args = base.to_vec();
        args.extend([flag, value]);
        let o = dynibl(&args);
        assert_fails_with(&o, &[flag, message]);
        assert!(!stderr(&o).contains("0.0000000"), "{}", stderr(&o));
    }
    assert!(files_ending(dir.path(), ".png").is_empty());
}

// ---- 10. repeated frames ----

#[test]
fn a_frame_listed_twice_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("x.%04d.png");
    for command in ["render", "stream"] {
        let o = dynibl(&[
            command,
            "--frames",
            "3,3,3",
            "--size",
            "16x12",
            "--env-size",
            "32x16",
            "--png",
            s(&png),
        ]);
        assert_fails_with(&o, &["--frames", "frame 3", "more than once"]);
    }
    let o = dynibl(&[
        "synth",
        "-o",
        s(&png),
        "--frames",
        "1-3,2",
        "--size",
        "16x8",
    ]);
    assert_fails_with(&o, &["--frames", "frame 2"]);
    assert!(files_ending(dir.path(), ".png").is_empty());
}

// ---- 11. holes in a sequence ----

#[test]
fn a_hole_in_a_sequence_is_an_error_unless_the_frames_are_given() {
    let dir = tempfile::tempdir().unwrap();
    write_frames(
        dir.path(),
        |n| format!("env.{n:04}.exr"),
        &[1, 2, 4, 5],
        Vec3::ONE,
    );
    let env = dir.path().join("env.%04d.exr");
    let e = ExrSequence::open(s(&env), None, 30.0)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("frame 3 is missing") && e.contains("--frames"),
        "{e}"
    );
    let out = dir.path().join("out.%04d.exr");
    let o = dynibl(&["render", "--env", s(&env), "--size", "16x12", "-o", s(&out)]);
    assert_fails_with(&o, &["frame 3 is missing", "--frames"]);
    assert!(files_ending(dir.path(), ".exr").len() == 4);
    let o = dynibl(&[
        "render",
        "--env",
        s(&env),
        "--frames",
        "1,2,4,5",
        "--size",
        "16x12",
        "-o",
        s(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(dir.path().join("out.0005.exr").is_file());
}

// ---- 12 and 13. log output ----

#[test]
fn invalid_texels_are_summarised_once_in_plain_text() {
    let dir = tempfile::tempdir().unwrap();
    let frames = [1, 2, 3, 4, 5];
    write_frames(
        dir.path(),
        |n| format!("neg.{n:04}.exr"),
        &frames,
        Vec3::new(-1.0, 0.5, 0.5),
    );
    let env = dir.path().join("neg.%04d.exr");
    let out = dir.path().join("out.%04d.png");
    for command in ["render", "stream"] {
        let o = Command::new(BIN)
            .args([
                command,
                "--env",
                s(&env),
                "--size",
                "16x12",
                "--png",
                s(&out),
            ])
            .env_remove("NO_COLOR")
            .env_remove("RUST_LOG")
            .output()
            .unwrap();
        let e = stderr(&o);
        assert!(o.status.success(), "{e}");
        assert!(!e.contains('\u{1b}'), "colour codes off a terminal: {e:?}");
        let lines: Vec<&str> = e.lines().filter(|l| l.contains("negative")).collect();
        assert_eq!(lines.len(), 1, "{e}");
        // 16 × 8 texels per frame, every one negative.
        assert!(lines[0].contains("5 of 5 environment frames"), "{e}");
        assert!(lines[0].contains("640 negative"), "{e}");
        assert!(lines[0].contains("first at frame 1"), "{e}");
    }
}

// ---- 14. frame numbers in messages ----

#[test]
fn errors_name_frames_by_their_own_number() {
    let dir = tempfile::tempdir().unwrap();
    write_frames(
        dir.path(),
        |n| format!("env.{n:04}.exr"),
        &[1, 2, 3, 5],
        Vec3::ONE,
    );
    std::fs::write(dir.path().join("env.0004.exr"), b"not an EXR").unwrap();
    let env = dir.path().join("env.%04d.exr");
    let out = dir.path().join("out.%04d.exr");
    let o = dynibl(&["stream", "--env", s(&env), "--size", "16x12", "-o", s(&out)]);
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(1), "{e}");
    assert!(e.contains("frame 4"), "{e}");
    assert!(!e.contains("stream frame") && !e.contains("frame 3"), "{e}");
    assert!(dir.path().join("out.0003.exr").is_file());
}
