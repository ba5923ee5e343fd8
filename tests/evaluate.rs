//! End-to-end tests of `dynibl evaluate`: budgets calibrated to MIS's traced rays and time,
//! the time-ratio column, frame ranges, an EXR sequence as the environment, and the cached
//! reference.

use std::path::Path;
use std::process::{Command, Output};

fn dynibl(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dynibl"))
        .args(args)
        .output()
        .expect("the dynibl binary runs")
}

/// The CSV rows as (header → value) maps.
fn rows(path: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let text = std::fs::read_to_string(path).expect("the CSV is written");
    let mut lines = text.lines();
    let header: Vec<String> = lines
        .next()
        .expect("a header")
        .split(',')
        .map(str::to_string)
        .collect();
    lines
        .map(|l| {
            header
                .iter()
                .cloned()
                .zip(l.split(',').map(str::to_string))
                .collect()
        })
        .collect()
}

fn num(row: &std::collections::HashMap<String, String>, key: &str) -> f64 {
    row[key]
        .parse()
        .unwrap_or_else(|_| panic!("{key} is a number"))
}

#[test]
fn budgets_match_mis_in_rays_and_time_on_an_exr_sequence() {
    let dir = tempfile::tempdir().unwrap();
    let env = dir.path().join("env.%04d.exr");
    let env = env.to_str().unwrap();
    let o = dynibl(&["synth", "-o", env, "--frames", "10-15", "--size", "128x64"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = dir.path().join("eval");
    let args = [
        "evaluate",
        "--sequence",
        env,
        "--frames",
        "10-13",
        "--size",
        "24x24",
        "--spp",
        "4",
        "--reference-spp",
        "64",
        "--seeds",
        "2",
        "--methods",
        "mis,env,pf,restir-unbiased",
        "-o",
        out.to_str().unwrap(),
    ];
    let o = dynibl(&args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{err}");
    let table = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(table.contains("×time"), "{table}");
    // Named after the sequence's stem, with a hash of the sequence as given.
    let csv = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| {
            let name = p.file_name().unwrap().to_string_lossy();
            name.starts_with("env-") && name.ends_with(".csv")
        })
        .expect("env-HASH.csv is written");
    let rows = rows(&csv);
    assert_eq!(rows.len(), 8, "4 methods × 2 budgets");
    let mis: Vec<_> = rows.iter().filter(|r| r["method"] == "mis").collect();
    assert!(
        mis.iter()
            .all(|r| (num(r, "time_ratio") - 1.0).abs() < 1e-9)
    );
    let rays = num(mis[0], "rays_per_point");
    for r in &rows {
        assert!(num(r, "rmse").is_finite() && num(r, "trmse") >= 0.0);
        if r["budget"] == "equal-rays" && r["method"] == "env" {
            // env traces one ray per sample above the horizon, like MIS: whole sample counts
            // come within a ray of MIS's count.
            assert!(
                (num(r, "rays_per_point") - rays).abs() <= 1.0,
                "env traced {} rays/pt against MIS's {rays}",
                num(r, "rays_per_point")
            );
        }
        if r["budget"] == "equal-time" {
            assert!(num(r, "time_ratio") > 0.0);
        }
    }
    // The particle filter at equal rays runs more particles than MIS samples (it traces rays
    // only for particles that move).
    let pf = rows
        .iter()
        .find(|r| r["method"] == "pf" && r["budget"] == "equal-rays")
        .unwrap();
    assert!(num(pf, "spp") > 4.0, "pf at {} particles", pf["spp"]);
    // The reference is cached: a second run says so.
    let o = dynibl(&args);
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("cached"));
}

#[test]
fn bad_frame_ranges_and_methods_are_clean_errors() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().to_str().unwrap();
    for (args, needle) in [
        (vec!["--frames", "3"], "at least 2"),
        (vec!["--frames", "x-y"], "frames"),
        (vec!["--methods", "pf-vis"], "unknown method"),
        (vec!["--pf-move-fraction", "2"], "--pf-move-fraction"),
    ] {
        let mut all = vec![
            "evaluate",
            "--size",
            "8x8",
            "--reference-spp",
            "4",
            "-o",
            out,
        ];
        all.extend(args);
        let o = dynibl(&all);
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(!o.status.success(), "{all:?} succeeded");
        assert!(err.contains(needle), "{all:?}: {err}");
    }
}
