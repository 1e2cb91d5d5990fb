//! `vigil logs pull --to DIR [--name N]... [--retries R]`: downloads the agent's finished run
//! logs.
//!
//! - Resumable: bytes go to `<name>.part` (with the expected SHA-256 beside it in
//!   `<name>.part.sha256`); after a cut connection the next attempt — an automatic retry, or
//!   the same command run again — asks for `Range: bytes=<part size>-` and appends. A part
//!   whose recorded checksum is not the agent's current one is discarded.
//! - Verified: the finished part's SHA-256 must equal the agent's `X-Vigil-SHA256` before it
//!   is renamed to `<name>`; a mismatch deletes the part and fails.
//! - Idempotent: a complete `<name>` with the agent's size and checksum is not downloaded again.
//! - Logs still being written are skipped (named explicitly: an error).
//!
//! Progress goes to stderr.

use std::fs::OpenOptions;
use std::io::{IsTerminal, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use agent::api::files::{safe_name, sha256_file};
use agent::api::model::{LogEntry, LogList, SHA256_HEADER};
use anyhow::{Context, bail};
use reqwest::{Method, StatusCode};
use serde::Serialize;

use crate::http::{Api, segment};
use crate::term::{self, esc};

/// The connection broke mid-transfer (retryable: the part file keeps what arrived).
#[derive(Debug)]
struct Cut(String);

impl std::fmt::Display for Cut {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Cut {}

#[derive(Debug, Serialize)]
struct Outcome {
    name: String,
    bytes: u64,
    sha256: Option<String>,
    /// `downloaded`, `resumed`, `up_to_date`, `skipped_writing`.
    action: &'static str,
    /// Bytes transferred by this command.
    transferred: u64,
    attempts: u32,
}

fn mib(b: u64) -> f64 {
    b as f64 / (1024.0 * 1024.0)
}

struct Progress {
    name: String,
    total: u64,
    started: Instant,
    last: Instant,
    tty: bool,
    quiet: bool,
}

impl Progress {
    fn show(&mut self, done: u64, transferred: u64, force: bool) {
        let every = if self.tty { Duration::from_millis(200) } else { Duration::from_secs(2) };
        if self.quiet || (!force && self.last.elapsed() < every) {
            return;
        }
        self.last = Instant::now();
        let rate = mib(transferred) / self.started.elapsed().as_secs_f64().max(1e-3);
        let pct = if self.total == 0 { 100.0 } else { 100.0 * done as f64 / self.total as f64 };
        let line = format!(
            "  {}  {:.1} / {:.1} MiB  {pct:5.1}%  {rate:.1} MiB/s",
            self.name,
            mib(done),
            mib(self.total)
        );
        if self.tty {
            eprint!("\r{line}\x1b[K");
        } else {
            eprintln!("{line}");
        }
    }
}

async fn head_sha(api: &Api, name: &str) -> anyhow::Result<String> {
    let resp = api.send(api.request(Method::HEAD, &format!("/v1/logs/{}", segment(name)))?).await?;
    sha_of(&resp)
}

fn sha_of(resp: &reqwest::Response) -> anyhow::Result<String> {
    let sha = resp
        .headers()
        .get(SHA256_HEADER)
        .and_then(|v| v.to_str().ok())
        .context("the agent sent no X-Vigil-SHA256 header")?;
    if sha.len() != 64 || !sha.bytes().all(|b| b.is_ascii_hexdigit()) {
        bail!("the agent sent a malformed SHA-256 {sha:?}");
    }
    Ok(sha.to_ascii_lowercase())
}

fn hash(path: &Path) -> anyhow::Result<String> {
    sha256_file(path).with_context(|| format!("hashing {}", path.display()))
}

/// One attempt at one log.
async fn attempt(
    api: &Api,
    dir: &Path,
    e: &LogEntry,
    quiet: bool,
    moved: &mut u64,
) -> anyhow::Result<(&'static str, String)> {
    let dest = dir.join(&e.name);
    let part = dir.join(format!("{}.part", e.name));
    let side = dir.join(format!("{}.part.sha256", e.name));
    if std::fs::metadata(&dest).is_ok_and(|m| m.len() == e.bytes) {
        let remote = head_sha(api, &e.name).await?;
        if hash(&dest)? == remote {
            return Ok(("up_to_date", remote));
        }
        eprintln!("  {}: the local copy differs from the agent's; downloading again", e.name);
    }
    let mut offset = std::fs::metadata(&part).map_or(0, |m| m.len());
    let recorded = std::fs::read_to_string(&side).ok().map(|s| s.trim().to_owned());
    if offset > e.bytes || (offset > 0 && recorded.is_none()) {
        offset = 0;
    }
    let resumed = offset > 0;
    let path = format!("/v1/logs/{}", segment(&e.name));
    let mut sha;
    if offset > 0 && offset == e.bytes {
        // Everything arrived before the cut; only the verification is left.
        sha = head_sha(api, &e.name).await?;
    } else {
        let mut req = api.request(Method::GET, &path)?;
        if offset > 0 {
            req = req.header(reqwest::header::RANGE, format!("bytes={offset}-"));
        }
        let mut resp = api.send(req).await?;
        sha = sha_of(&resp)?;
        if offset > 0 && recorded.as_deref() != Some(sha.as_str()) {
            eprintln!("  {}: the agent's file changed since the partial download; starting over", e.name);
            offset = 0;
            resp = api.send(api.request(Method::GET, &path)?).await?;
            sha = sha_of(&resp)?;
        }
        match resp.status() {
            StatusCode::PARTIAL_CONTENT if offset > 0 => {
                let want = format!("bytes {offset}-");
                let cr = resp.headers().get(reqwest::header::CONTENT_RANGE).and_then(|v| v.to_str().ok());
                if !cr.is_some_and(|c| c.starts_with(&want)) {
                    bail!("the agent answered the range request with Content-Range {cr:?}");
                }
            }
            StatusCode::OK => offset = 0,
            s => bail!("unexpected answer {s} to the download of {}", e.name),
        }
        std::fs::write(&side, &sha).with_context(|| format!("writing {}", side.display()))?;
        let mut f = OpenOptions::new()
            .create(true)
            .write(true)
            .truncate(offset == 0)
            .append(offset > 0)
            .open(&part)
            .with_context(|| format!("opening {}", part.display()))?;
        let expected = resp.content_length();
        let mut got = 0u64;
        let mut p = Progress {
            name: e.name.clone(),
            total: e.bytes,
            started: Instant::now(),
            last: Instant::now() - Duration::from_secs(10),
            tty: std::io::stderr().is_terminal(),
            quiet,
        };
        loop {
            match resp.chunk().await {
                Ok(Some(b)) => {
                    f.write_all(&b).with_context(|| format!("writing {}", part.display()))?;
                    got += b.len() as u64;
                    *moved += b.len() as u64;
                    p.show(offset + got, got, false);
                }
                Ok(None) => break,
                Err(err) => {
                    f.flush().ok();
                    p.show(offset + got, got, true);
                    if p.tty && !quiet {
                        eprintln!();
                    }
                    return Err(Cut(format!(
                        "{}: connection lost after {} of {} bytes ({err}); the part file keeps them",
                        e.name,
                        offset + got,
                        e.bytes
                    ))
                    .into());
                }
            }
        }
        f.flush().with_context(|| format!("writing {}", part.display()))?;
        p.show(offset + got, got, true);
        if p.tty && !quiet {
            eprintln!();
        }
        if expected.is_some_and(|n| n != got) {
            return Err(
                Cut(format!("{}: the transfer ended after {got} of {expected:?} bytes", e.name)).into()
            );
        }
    }
    let local = hash(&part)?;
    if local != sha {
        let _ = std::fs::remove_file(&part);
        let _ = std::fs::remove_file(&side);
        bail!(
            "{}: SHA-256 mismatch (got {local}, the agent says {sha}); the partial file was removed",
            e.name
        );
    }
    std::fs::rename(&part, &dest)
        .with_context(|| format!("renaming {} to {}", part.display(), dest.display()))?;
    let _ = std::fs::remove_file(&side);
    Ok((if resumed { "resumed" } else { "downloaded" }, sha))
}

pub fn run(api: &Api, dir: &Path, names: &[String], retries: u32, json: bool) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let list: LogList = api.get("/v1/logs")?;
    // A listed name becomes a local file name and is printed: only plain names of the
    // characters the agent's recorder writes are pulled (never `../x`, never a control byte).
    let (listed, odd): (Vec<&LogEntry>, Vec<&LogEntry>) = list.logs.iter().partition(|e| safe_name(&e.name));
    for e in odd {
        eprintln!("  {}: not a plain log file name; skipped", esc(&e.name));
    }
    let wanted: Vec<&LogEntry> = if names.is_empty() {
        listed
    } else {
        let mut w = Vec::new();
        for n in names {
            let e = listed.iter().copied().find(|e| &e.name == n);
            let Some(e) = e else {
                bail!("not found (404): the agent has no log {n:?} (see `vigil logs list`)")
            };
            if e.writing {
                bail!("{n} is still being written; pull it after the run stops");
            }
            w.push(e);
        }
        w
    };
    let mut out = Vec::new();
    for e in wanted {
        if e.writing {
            eprintln!("  {}: still being written, skipped (pull it after the run stops)", e.name);
            out.push(Outcome {
                name: e.name.clone(),
                bytes: e.bytes,
                sha256: None,
                action: "skipped_writing",
                transferred: 0,
                attempts: 0,
            });
            continue;
        }
        let mut moved = 0;
        let mut tries = 0;
        let (action, sha) = loop {
            tries += 1;
            match api.rt.block_on(attempt(api, dir, e, json, &mut moved)) {
                Ok(a) => break a,
                Err(err) if err.is::<Cut>() && tries <= retries => {
                    eprintln!("  {}; resuming (retry {tries} of {retries})", esc(&format!("{err:#}")));
                    std::thread::sleep(Duration::from_secs(1));
                }
                Err(err) if err.is::<Cut>() => {
                    bail!("{err:#}; run the same command again to resume");
                }
                Err(err) => return Err(err),
            }
        };
        if !json {
            println!("{}: {action} ({} bytes, sha256 {sha})", e.name, e.bytes);
        }
        out.push(Outcome {
            name: e.name.clone(),
            bytes: e.bytes,
            sha256: Some(sha),
            action,
            transferred: moved,
            attempts: tries,
        });
    }
    if json {
        println!("{}", term::json(&serde_json::json!({ "to": dir, "logs": out }), true)?);
    } else if out.is_empty() {
        println!("no run logs on the agent");
    }
    Ok(())
}
