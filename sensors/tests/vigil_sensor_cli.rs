//! The `vigil-sensor` command line: `export-tum` writes a sequence that `tum:DIR` reads back,
//! and the flat, subcommand-less form that scripts and `vigil demo` use keeps working.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::process::{Command, Output};

use sensors::source::FrameSource;
use sensors::tum::TumSource;

fn vigil_sensor(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vigil-sensor")).args(args).env("RUST_LOG", "warn").output().unwrap()
}

fn json(out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{}\n{stdout}\n{}", out.status, String::from_utf8_lossy(&out.stderr));
    serde_json::from_str(stdout.trim()).unwrap()
}

struct TempDir(PathBuf);

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn export_tum_writes_a_sequence_that_reads_back() {
    let tmp = TempDir(std::env::temp_dir().join(format!("vigil-sensor-cli-{}", std::process::id())));
    let (a, b) = (tmp.0.join("a"), tmp.0.join("b"));
    let (a_s, b_s) = (a.to_str().unwrap(), b.to_str().unwrap());
    let s = json(&vigil_sensor(&[
        "export-tum",
        "--source",
        "simple",
        "--frames",
        "4",
        "--out",
        a_s,
        "--width",
        "32",
        "--height",
        "24",
        "--seed",
        "5",
    ]));
    assert_eq!((s["frames_written"].as_u64(), s["width_px"].as_u64()), (Some(4), Some(32)));
    let src = TumSource::open(&a).unwrap();
    assert_eq!((src.len(), src.layout().width_px, src.layout().height_px), (4, 32, 24));

    // A TUM sequence is a source like any other; it ends before --frames.
    let tum = format!("tum:{a_s}");
    let s = json(&vigil_sensor(&["export-tum", "--source", &tum, "--frames", "10", "--out", b_s]));
    assert_eq!(s["frames_written"].as_u64(), Some(4));
    assert_eq!(std::fs::read(a.join("rgb.txt")).unwrap(), std::fs::read(b.join("rgb.txt")).unwrap());

    // Errors exit non-zero with the file in the message.
    let missing = format!("tum:{}", tmp.0.join("nope").display());
    let out = vigil_sensor(&["export-tum", "--source", &missing, "--frames", "1", "--out", b_s]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("rgb.txt"));
    assert!(
        !vigil_sensor(&["export-tum", "--source", "simple", "--frames", "0", "--out", b_s]).status.success()
    );
    // Publishing flags do not mix with a subcommand.
    assert!(
        !vigil_sensor(&["--fps", "5", "export-tum", "--source", "simple", "--frames", "1", "--out", b_s])
            .status
            .success()
    );
}

#[test]
fn the_flat_form_still_publishes() {
    let prefix = format!("vigil/test-sensor-cli-{}", std::process::id());
    let flags =
        ["--fps", "0", "--frames", "3", "--width", "16", "--height", "16", "--log-every", "0", "--prefix"];
    let s = json(&vigil_sensor(&[&flags[..], &[&prefix]].concat()));
    assert_eq!((s["frames_published"].as_u64(), s["stop_reason"].as_str()), (Some(3), Some("end_of_source")));
    let explicit = format!("{prefix}-run");
    let s = json(&vigil_sensor(&[&["run"], &flags[..], &[&explicit]].concat()));
    assert_eq!(s["frames_published"].as_u64(), Some(3));
}
