//! End-to-end tests of `dynibl evaluate`: budgets calibrated to MIS's traced rays and time,
//! the time-ratio column, frame ranges, an EXR sequence as the environment, the cached
//! reference (two halves and the unshadowed reference), and the metrics of what a viewer sees
//! (outliers, bias by shadowing, FLIP and its error maps, ratios to mis and to the best
//! per-frame row).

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

#[test]
fn viewer_metrics_ratios_and_flip_maps_are_written() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("eval");
    let args = [
        "evaluate",
        "--sequence",
        "sun-slow",
        "--env-size",
        "128x64",
        "--frames",
        "0-2",
        "--size",
        "32x32",
        "--spp",
        "4",
        "--reference-spp",
        "64",
        "--seeds",
        "2",
        "--methods",
        "mis,mis-best,pf",
        "--error-map-frame",
        "1",
        "-o",
        out.to_str().unwrap(),
    ];
    let o = dynibl(&args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{err}");
    let table = String::from_utf8_lossy(&o.stdout).into_owned();
    for needle in [
        "noise-corrected",
        "LDR-ꟻ",
        "×best",
        "penumbra",
        "umbra",
        "open",
    ] {
        assert!(table.contains(needle), "{needle}: {table}");
    }

    // The CSV: every column of every row, the first twelve where they were.
    let text = std::fs::read_to_string(out.join("sun-slow.csv")).unwrap();
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    assert_eq!(header[7], "rmse");
    for column in [
        "rmse_raw",
        "trmse_raw",
        "outlier_share",
        "p99_rel_error",
        "ldr_flip",
        "hdr_flip",
        "umbra_bias",
        "penumbra_bias_stderr",
        "open_bias_reference_stderr",
        "open_light",
        "rmse_vs_mis",
        "trmse_vs_best",
        "best",
    ] {
        assert!(header.contains(&column), "{column} missing: {header:?}");
    }
    let rows = rows(&out.join("sun-slow.csv"));
    assert_eq!(rows.len(), 6, "3 methods × 2 budgets");
    for r in &rows {
        assert_eq!(r.len(), header.len());
        assert!(num(r, "rmse") <= num(r, "rmse_raw"), "{r:?}");
        assert!(num(r, "trmse") <= num(r, "trmse_raw"), "{r:?}");
        for key in ["ldr_flip", "hdr_flip", "outlier_share"] {
            assert!(
                (0.0..=1.0).contains(&num(r, key)) && num(r, key) > 0.0,
                "{key}: {r:?}"
            );
        }
        assert!(num(r, "p99_rel_error") > 0.0);
        let light = num(r, "umbra_light") + num(r, "penumbra_light") + num(r, "open_light");
        assert!((light - 1.0).abs() < 1e-9, "{light}");
        assert!(["mis", "mis-best"].contains(&r["best"].as_str()), "{r:?}");
        if r["method"] == "mis" {
            assert!((num(r, "rmse_vs_mis") - 1.0).abs() < 1e-12);
        }
        // The best per-frame row of the budget has ratio 1; no per-frame row beats it.
        let best = rows
            .iter()
            .find(|b| b["method"] == r["best"] && b["budget"] == r["budget"])
            .unwrap();
        assert!((num(best, "rmse_vs_best") - 1.0).abs() < 1e-12);
        if r["method"] != "pf" {
            assert!(num(r, "rmse_vs_best") >= 1.0 - 1e-12, "{r:?}");
        }
    }

    // The JSON: raw and corrected errors, the bins, the ratios, the reference's noise.
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sun-slow.json")).unwrap()).unwrap();
    assert!(json["reference"]["noise_rmse"].as_f64().unwrap() > 0.0);
    assert_eq!(json["flip"]["frames"], serde_json::json!([0, 1, 2]));
    assert_eq!(json["error_map_frame"], 1);
    let row = &json["rows"][0];
    for key in [
        "rmse",
        "rmse_raw",
        "trmse_raw",
        "ldr_flip",
        "hdr_flip",
        "best",
    ] {
        assert!(!row[key].is_null(), "{key}: {row}");
    }
    assert!(row["shadow"]["penumbra"]["bias"].is_number(), "{row}");
    assert!(
        row["shadow"]["open"]["reference_stderr"].is_number(),
        "{row}"
    );
    assert!(row["vs_best"]["ldr_flip"].is_number(), "{row}");
    assert_eq!(row["rmse_per_frame_raw"].as_array().unwrap().len(), 3);

    // The error maps of frame 1 (equal time), the renders and the reference, 32×32 PNGs.
    let mut pngs = vec!["sun-slow-reference.png".to_string()];
    for m in ["mis", "mis-best", "pf"] {
        pngs.push(format!("sun-slow-{m}-equal-time-flip.png"));
        pngs.push(format!("sun-slow-{m}-equal-time-render.png"));
    }
    for name in &pngs {
        let img = image::open(out.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!((img.width(), img.height()), (32, 32), "{name}");
    }
    assert!(!out.join("sun-slow-mis-equal-rays-flip.png").exists());

    // The cache holds both halves and the unshadowed reference of every frame.
    let cache = std::fs::read_dir(out.join("reference"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    for part in ["ref-a", "ref-b", "unshadowed"] {
        for k in 0..3 {
            assert!(
                cache.join(format!("{part}.{k:04}.exr")).is_file(),
                "{part} {k}"
            );
        }
    }
    // A frame not evaluated cannot be the error map's.
    let mut bad = args.to_vec();
    let at = bad.iter().position(|a| *a == "--error-map-frame").unwrap();
    bad[at + 1] = "7";
    let o = dynibl(&bad);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("--error-map-frame"));
}
