//! `vigil report` on a real recorded run: `vigil demo` drives the real processes through a
//! short office baseline and a change-1 patrol; the patrol's MCAP log becomes the report, whose
//! verdicts must agree with the live agent's cluster table; a truncated copy still reports; and
//! headless Chromium renders the page: a non-blank screenshot, every image decoded.
//!
//! Without a `chromium` binary the browser part prints a loud SKIP, unless
//! `VIGIL_REQUIRE_CHROMIUM=1` (set by `.ci/run`), which makes it a failure.
//! `VIGIL_REPORT_SCREENSHOT=FILE` keeps a copy of the screenshot.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::Write as _;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use tests::{Scratch, bin};

fn vigil(args: &[&std::ffi::OsStr]) -> (bool, String, String) {
    let out = Command::new(bin("vigil")).args(args).output().unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into(),
        String::from_utf8_lossy(&out.stderr).into(),
    )
}

fn os<S: AsRef<std::ffi::OsStr> + ?Sized>(s: &S) -> &std::ffi::OsStr {
    s.as_ref()
}

fn chromium() -> Option<PathBuf> {
    let path = std::env::var_os("PATH")?;
    std::env::split_paths(&path)
        .flat_map(|d| ["chromium", "chromium-browser"].map(|n| d.join(n)))
        .find(|p| p.is_file())
}

/// Runs headless Chromium with `args` on `page`, killed after 90 s; returns stdout.
fn run_chromium(exe: &Path, profile: &Path, args: &[String], page: &Path) -> String {
    let mut child = Command::new(exe)
        .args(["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--no-first-run"])
        .arg(format!("--user-data-dir={}", profile.display()))
        .args(args)
        .arg(format!("file://{}", page.display()))
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut out = String::new();
    let mut stdout = child.stdout.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut stdout, &mut s);
        s
    });
    let deadline = Instant::now() + Duration::from_secs(90);
    loop {
        if child.try_wait().unwrap().is_some() {
            break;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("chromium did not finish within 90 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    out.push_str(&reader.join().unwrap());
    out
}

/// An attribute of the first element with `id="ID"` in an HTML text.
fn attr(html: &str, id: &str, name: &str) -> Option<String> {
    let at = html.find(&format!("id=\"{id}\""))?;
    let tag_start = html[..at].rfind('<')?;
    let tag = &html[tag_start..tag_start + html[tag_start..].find('>')?];
    let key = format!("{name}=\"");
    let v = &tag[tag.find(&key)? + key.len()..];
    Some(v[..v.find('"')?].to_owned())
}

#[test]
fn report_of_a_recorded_run_renders_in_chromium() {
    let dir = Scratch::new("test-report");
    let _ = std::fs::remove_dir_all(&dir.0);
    let (ok, out, err) = vigil(&[
        os("demo"),
        os("--frames"),
        os("300"),
        os("--fps"),
        os("60"),
        os("--out"),
        dir.0.as_os_str(),
    ]);
    assert!(ok, "demo failed:\n{out}\n{err}");
    let mcap: Vec<PathBuf> = std::fs::read_dir(dir.0.join("mcap"))
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| p.file_name().is_some_and(|n| n.to_string_lossy().starts_with("office-patrol-")))
        .collect();
    assert_eq!(mcap.len(), 1, "one patrol log: {mcap:?}");
    let truth = dir.0.join("clusters.json");
    let page = dir.0.join("report.html");
    let (ok, out, err) = vigil(&[
        os("report"),
        mcap[0].as_os_str(),
        os("-o"),
        page.as_os_str(),
        os("--truth"),
        truth.as_os_str(),
        os("--json"),
    ]);
    assert!(ok, "report failed:\n{out}\n{err}");
    let summary: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(summary["log_ok"], true, "{summary}");

    // The report, read from the log alone, agrees with the agent's live table.
    let table: serde_json::Value = serde_json::from_slice(&std::fs::read(&truth).unwrap()).unwrap();
    let live: BTreeMap<(String, u64), String> = table
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            let key = (r["query"].as_str().unwrap().to_owned(), r["cluster_id"].as_u64().unwrap());
            (key, r["state"].as_str().unwrap().to_lowercase())
        })
        .collect();
    let reported: BTreeMap<(String, u64), String> = summary["verdicts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let key = (c["query"].as_str().unwrap().to_owned(), c["cluster_id"].as_u64().unwrap());
            (key, c["state"].as_str().unwrap().to_owned())
        })
        .collect();
    assert!(!live.is_empty());
    assert_eq!(reported, live, "the report's clusters and states are the agent's");
    let changed = live.values().filter(|s| *s == "changed").count();
    let p = &summary["page"];
    assert_eq!(p["listed"][0][0].as_u64(), Some(changed as u64));
    let embedded = p["images_embedded"].as_u64().unwrap();
    assert!(embedded > 0, "{p}");
    let labelled = p["truth"][0].as_u64().unwrap();
    assert_eq!(labelled, live.len() as u64, "every cluster of the table is labelled");
    let html = std::fs::read_to_string(&page).unwrap();
    assert_eq!(html.matches("<img ").count() as u64, embedded);
    assert!(html.contains("<h2>Changed"));
    let size = html.len() as u64;
    assert!(size < 32 << 20, "the page is bounded: {size} bytes");
    if p["roc"].is_object() {
        assert!(html.contains("<polyline"), "the ROC is drawn");
    }

    // A log cut mid-file (a crashed agent) still makes a report of what it holds.
    let bytes = std::fs::read(&mcap[0]).unwrap();
    let cut = dir.0.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let cut_page = dir.0.join("cut.html");
    let (ok, out, err) = vigil(&[os("report"), cut.as_os_str(), os("-o"), cut_page.as_os_str()]);
    assert!(ok, "report of a truncated log:\n{out}\n{err}");
    assert!(out.contains("the log is not finished"), "{out}");
    assert!(std::fs::read_to_string(&cut_page).unwrap().contains("not a finished file"));
    // Not a log at all: a clear error, no page.
    let (ok, _, err) = vigil(&[os("report"), truth.as_os_str(), os("-o"), dir.0.join("x.html").as_os_str()]);
    assert!(!ok && err.contains("not an MCAP file"), "{err}");

    // The browser.
    let Some(exe) = chromium() else {
        if std::env::var("VIGIL_REQUIRE_CHROMIUM").is_ok_and(|v| v == "1") {
            panic!("chromium is not installed and VIGIL_REQUIRE_CHROMIUM=1");
        }
        // Straight to stderr: the test harness captures eprintln! unless --nocapture.
        let _ = writeln!(
            std::io::stderr(),
            "\n*** SKIP the headless Chromium check: no `chromium` on PATH (apt-get install chromium) ***\n"
        );
        return;
    };
    let profile = dir.0.join("chromium-profile");
    let shot = dir.0.join("report.png");
    let (w, h) = (1280u32, 2400u32);
    run_chromium(
        &exe,
        &profile,
        &[format!("--screenshot={}", shot.display()), format!("--window-size={w},{h}")],
        &page,
    );
    let decoder = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&shot).unwrap()));
    let mut reader = decoder.read_info().unwrap();
    let mut buf = vec![0; reader.output_buffer_size().unwrap()];
    let info = reader.next_frame(&mut buf).unwrap();
    assert_eq!((info.width, info.height), (w, h));
    let px = info.color_type.samples();
    let pixels = &buf[..info.buffer_size()];
    let first = &pixels[..px];
    let differing = pixels.chunks_exact(px).filter(|p| p != &first).count();
    let colours: std::collections::HashSet<&[u8]> = pixels.chunks_exact(px).step_by(7).collect();
    assert!(
        differing > (w * h / 10) as usize && colours.len() > 500,
        "the screenshot looks blank: {differing} pixels differ from the first, {} colours",
        colours.len()
    );
    if let Ok(keep) = std::env::var("VIGIL_REPORT_SCREENSHOT") {
        std::fs::copy(&shot, keep).unwrap();
    }
    // The page's script marks every image with its naturalWidth; read the DOM back.
    let dom =
        run_chromium(&exe, &profile, &["--virtual-time-budget=10000".into(), "--dump-dom".into()], &page);
    assert_eq!(attr(&dom, "image-check", "data-done").as_deref(), Some("1"), "the page script ran");
    let total: u64 = attr(&dom, "image-check", "data-total").unwrap().parse().unwrap();
    let loaded: u64 = attr(&dom, "image-check", "data-loaded").unwrap().parse().unwrap();
    assert_eq!((total, loaded), (embedded, embedded), "every embedded image decoded");
    let marked =
        dom.split("<img").skip(1).filter(|t| t[..t.find('>').unwrap()].contains("data-loaded=\"1\"")).count();
    assert_eq!(marked as u64, embedded, "each <img> is marked loaded");
}
