//! End-to-end tests of the `dynibl` binary: synth → info, render → EXR + PNG readable by other
//! tools, compare on images with known errors, and clean failures on bad input.

use dynibl::frame::EnvFrame;
use dynibl::io::exr::{ExrWriteOptions, exr_info, read_exr, write_exr};
use glam::Vec3;
use std::path::Path;
use std::process::{Command, Output};

fn dynibl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dynibl"))
        .args(args)
        .output()
        .expect("the dynibl binary runs")
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// `exrheader` from OpenEXR's own tools, required where CI installs it.
fn exrheader(path: &Path) -> Option<String> {
    match Command::new("exrheader").arg(path).output() {
        Ok(o) => {
            assert!(
                o.status.success(),
                "exrheader rejects {}: {}",
                path.display(),
                stderr(&o)
            );
            Some(stdout(&o))
        }
        Err(_) => {
            assert!(
                std::env::var_os("CI").is_none(),
                "exrheader (package openexr) must be installed in CI"
            );
            eprintln!("exrheader not installed; skipping the OpenEXR cross-check");
            None
        }
    }
}

#[test]
fn synth_writes_a_sequence_that_info_and_openexr_read() {
    let dir = tempfile::tempdir().unwrap();
    let pattern = dir.path().join("env.####.exr");
    let pattern = pattern.to_str().unwrap();
    let o = dynibl(&[
        "synth",
        "-o",
        pattern,
        "--frames",
        "1001-1003",
        "--size",
        "128x64",
        "--seed",
        "3",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for n in 1001..=1003 {
        let p = dir.path().join(format!("env.{n}.exr"));
        let f = read_exr(&p).unwrap();
        assert_eq!((f.width(), f.height()), (128, 64));
        if let Some(h) = exrheader(&p) {
            assert!(h.contains("zip"), "{h}");
            assert!(h.contains("dynibl.seed"), "{h}");
        }
    }
    let o = dynibl(&["info", pattern]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    assert_eq!(text.matches("128 x 64").count(), 3, "{text}");
    assert!(text.contains("0 non-finite, 0 negative"), "{text}");
    // The sun is 10⁴–10⁵ times the sky: well over 13 stops of range.
    let stops: f64 = text
        .lines()
        .find_map(|l| l.trim().strip_prefix("range"))
        .and_then(|r| r.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .unwrap();
    assert!(stops > 13.0, "{text}");
}

#[test]
fn env_cosine_renders_on_the_cpu_and_is_refused_on_the_gpu() {
    let dir = tempfile::tempdir().unwrap();
    let exr = dir.path().join("c.%04d.exr");
    let base = [
        "render",
        "--scene",
        "builtin:sphere-plane",
        "--method",
        "mis",
        "--spp",
        "4",
        "--size",
        "32x24",
        "--frame-count",
        "1",
        "--env-size",
        "128x64",
        "--env-cosine",
        "-o",
        exr.to_str().unwrap(),
    ];
    let o = dynibl(&base);
    assert!(o.status.success(), "{}", stderr(&o));
    let info = exr_info(dir.path().join("c.0000.exr")).unwrap();
    let options = info
        .attributes
        .iter()
        .find(|(n, _)| n == "dynibl.methodOptions")
        .map(|(_, v)| v.clone());
    assert_eq!(options.as_deref(), Some("env cosine"));
    // The flag reaches the sampler: the same render without it draws other samples.
    let plain_exr = dir.path().join("p.%04d.exr");
    let mut plain: Vec<&str> = base
        .iter()
        .copied()
        .filter(|a| *a != "--env-cosine")
        .collect();
    *plain.last_mut().unwrap() = plain_exr.to_str().unwrap();
    let o = dynibl(&plain);
    assert!(o.status.success(), "{}", stderr(&o));
    let (a, b) = (
        read_exr(dir.path().join("c.0000.exr")).unwrap(),
        read_exr(dir.path().join("p.0000.exr")).unwrap(),
    );
    assert_ne!(a.texels(), b.texels());
    // The GPU has no kernel for the tables: an error naming the flag, before any work.
    let gpu_dir = tempfile::tempdir().unwrap();
    let gpu_exr = gpu_dir.path().join("g.%04d.exr");
    let mut args = base.to_vec();
    *args.last_mut().unwrap() = gpu_exr.to_str().unwrap();
    args.extend(["--device", "gpu"]);
    let gpu = dynibl(&args);
    assert_eq!(gpu.status.code(), Some(1), "{}", stderr(&gpu));
    assert!(stderr(&gpu).contains("--env-cosine"), "{}", stderr(&gpu));
    assert!(!gpu_dir.path().join("g.0000.exr").exists());
}

#[test]
fn render_writes_exr_with_attributes_and_png() {
    let dir = tempfile::tempdir().unwrap();
    let exr = dir.path().join("r.%04d.exr");
    let png = dir.path().join("r.%04d.png");
    let o = dynibl(&[
        "render",
        "--scene",
        "builtin:sphere-plane",
        "--method",
        "bir",
        "--spp",
        "2",
        "--size",
        "48x32",
        "--frames",
        "5-6",
        "--env-size",
        "128x64",
        "-o",
        exr.to_str().unwrap(),
        "--png",
        png.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    for n in [5, 6] {
        let p = dir.path().join(format!("r.{n:04}.exr"));
        let info = exr_info(&p).unwrap();
        assert_eq!((info.width, info.height), (48, 32));
        let attr = |k: &str| {
            info.attributes
                .iter()
                .find(|(n, _)| n == k)
                .map(|(_, v)| v.clone())
        };
        assert_eq!(attr("dynibl.method").as_deref(), Some("bir"));
        assert_eq!(attr("dynibl.spp").as_deref(), Some("2"));
        assert_eq!(attr("dynibl.seed").as_deref(), Some("0"));
        let frame = read_exr(&p).unwrap();
        assert!(
            frame
                .texels()
                .iter()
                .all(|c| c.is_finite() && c.min_element() >= 0.0)
        );
        exrheader(&p);
        let img = image::open(dir.path().join(format!("r.{n:04}.png"))).unwrap();
        assert_eq!((img.width(), img.height()), (48, 32));
    }
}

#[test]
fn compare_reports_known_errors() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, frame: &EnvFrame| {
        let p = dir.path().join(name);
        write_exr(&p, frame, &ExrWriteOptions::default()).unwrap();
    };
    // Reference: all ones. Frame 1 of A: every value 1.5 (RMSE 0.5, relMSE 0.25/(1+1e-4));
    // frame 2 of A: exact. Flicker: the difference A2 − A1 = −0.5 against 0 for the reference.
    let ones = EnvFrame::constant(4, 2, Vec3::ONE);
    write("ref.0001.exr", &ones);
    write("ref.0002.exr", &ones);
    write("a.0001.exr", &EnvFrame::constant(4, 2, Vec3::splat(1.5)));
    write("a.0002.exr", &ones);
    let a = dir.path().join("a.%04d.exr");
    let r = dir.path().join("ref.%04d.exr");
    let o = dynibl(&["compare", a.to_str().unwrap(), r.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = stdout(&o);
    let row = |key: &str| -> Vec<f64> {
        let line = text
            .lines()
            .find(|l| l.split_whitespace().next() == Some(key))
            .unwrap_or_else(|| panic!("{text}"));
        line.split_whitespace()
            .skip(1)
            .filter_map(|v| v.parse().ok())
            .collect()
    };
    let f1 = row("1");
    assert!(
        (f1[0] - 0.5).abs() < 1e-6 && (f1[1] - 0.25 / 1.0001).abs() < 1e-6,
        "{text}"
    );
    assert!((f1[2] - 20.0 * 2f64.log10()).abs() < 1e-3, "PSNR: {text}");
    assert_eq!(row("2")[0], 0.0, "{text}");
    let overall = row("overall");
    assert!((overall[0] - (0.125f64).sqrt()).abs() < 1e-6, "{text}");
    assert!((row("tRMSE")[0] - 0.5).abs() < 1e-6, "{text}");
}

#[test]
fn bad_input_fails_cleanly_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let empty = dir.path().join("empty.exr");
    std::fs::write(&empty, b"").unwrap();
    let o = dynibl(&["info", empty.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("empty.exr"), "{}", stderr(&o));

    let missing = dir.path().join("env.%04d.exr");
    let o = dynibl(&[
        "render",
        "--env",
        missing.to_str().unwrap(),
        "--frames",
        "1-3",
        "--png",
        "x.%04d.png",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("env.0001.exr"), "{}", stderr(&o));

    let o = dynibl(&["render", "--scene", "builtin:nope", "--png", "x.%04d.png"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(stderr(&o).contains("builtin:nope"), "{}", stderr(&o));

    let o = dynibl(&["synth", "-o", "x.exr"]);
    assert_eq!(
        o.status.code(),
        Some(1),
        "a pattern without a frame number: {}",
        stderr(&o)
    );
}
