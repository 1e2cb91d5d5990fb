//! The evaluation matrix's fixed CI subset: `vigil-bench change --matrix` on the office, seed
//! 11, one change run and one lighting-only run, in two cells — today's conditions and the
//! field light (shadows, exposure, noise, JPEG). The whole matrix takes hours here; this keeps
//! its code path, its files and its refusal to report on the tuning seeds honest in CI.
//!
//! What a user of the figures cares about: the files are written and agree with each other, the
//! figures are of the agent's decisions at its operating point, today's conditions still find
//! the office's new objects, and nothing is reported on a tuning seed.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

use serde_json::Value;
use tests::{Scratch, bin};

#[test]
fn the_matrix_subset_writes_consistent_figures_of_the_agents_decisions() {
    let dir = Scratch::new("matrix");
    let out_dir = dir.join("out");
    let out = Command::new(bin("vigil-bench"))
        .args(["change", "--matrix", "--cells", "today,lighting", "--env", "office", "--seeds", "11"])
        .args(["--change-runs", "1", "--lighting-runs", "1", "--json", "--out"])
        .arg(&out_dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "vigil-bench failed: {stderr}");
    let printed: Value = serde_json::from_slice(&out.stdout).unwrap();
    let written: Value =
        serde_json::from_slice(&std::fs::read(out_dir.join("matrix.json")).unwrap()).unwrap();
    assert_eq!(printed["cells"], written["cells"], "stdout and matrix.json agree");
    assert_eq!(written["config"]["seeds"], serde_json::json!([11]));
    assert_eq!(written["config"]["tuned_on_seeds"], serde_json::json!([1]));
    let cells = written["cells"].as_object().unwrap();
    assert_eq!(cells.keys().map(String::as_str).collect::<Vec<_>>(), ["lighting", "today"]);
    for (name, cell) in cells {
        let office = &cell["environments"]["office"];
        let d = &office["decisions"];
        for k in ["sensitivity", "specificity", "hm"] {
            let v = d[k].as_f64().unwrap_or_else(|| panic!("{name}: {k} missing: {d}"));
            assert!((0.0..=1.0).contains(&v), "{name}: {k} = {v}");
        }
        let flagged = d["flagged"].as_u64().unwrap();
        assert_eq!(flagged, d["true_flags"].as_u64().unwrap() + d["false_flags"].as_u64().unwrap());
        assert_eq!(office["lighting_only"]["runs"], 1, "{name}: one lighting-only run");
        assert!(office["lighting_only"]["false_changes_per_run"].is_number(), "{name}");
        let runs: Vec<&str> =
            office["runs"].as_array().unwrap().iter().map(|r| r["run"].as_str().unwrap()).collect();
        assert_eq!(runs, ["baseline", "change1", "change1-lighting-only"], "{name}");
        assert_eq!(cell["all"]["hm"], d["hm"], "{name}: one environment, so `all` is the office");
    }
    // Today's conditions (the patrol retraces its baseline): the office's new objects are
    // found and flagged; this is the kindest cell, so a miss here is a broken pipeline.
    let today = &cells["today"]["environments"]["office"];
    assert!(today["changed_clusters"].as_u64().unwrap() > 0, "{today}");
    assert!(today["decisions"]["true_flags"].as_u64().unwrap() > 0, "{today}");
    // The CSV: a header, then per cell a row for the office and one for all environments.
    let csv = std::fs::read_to_string(out_dir.join("matrix.csv")).unwrap();
    let rows: Vec<Vec<&str>> = csv.lines().map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 5, "{csv}");
    assert_eq!(rows[0][0], "cell");
    assert!(rows[0].contains(&"false_changes_per_lighting_only_run"));
    let hm_col = rows[0].iter().position(|c| *c == "hm").unwrap();
    let today_row = rows.iter().find(|r| r[0] == "today" && r[1] == "office").unwrap();
    assert_eq!(today_row[hm_col].parse::<f64>().unwrap(), today["decisions"]["hm"].as_f64().unwrap());
    // The heat map: 2 cells × (office + all) squares of 104 × 24 px, names in 8 px glyphs.
    let png = std::fs::File::open(out_dir.join("matrix-hm.png")).unwrap();
    let info = png::Decoder::new(std::io::BufReader::new(png)).read_info().unwrap();
    // The row names' margin: "lighting" (8 glyphs) and one glyph of space.
    assert_eq!((info.info().width, info.info().height), (8 * 8 + 8 + 2 * 104, 16 + 2 * 24));

    // Seeds 1–3 are where the parameters were tuned: the matrix refuses to report on them.
    let refused = Command::new(bin("vigil-bench"))
        .args(["change", "--matrix", "--cells", "today", "--env", "office", "--seeds", "2", "--out"])
        .arg(dir.join("refused"))
        .output()
        .unwrap();
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("seeds"), "{refused:?}");
}
