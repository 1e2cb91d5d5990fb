//! Running a Python reference script (tests/interop/) for a benchmark: one JSON object on its
//! last stdout line, `{"error": ...}` for a failure it diagnosed itself, a bounded run time.

use std::io::Read;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde::Deserialize;
use serde::de::DeserializeOwned;

/// Python interpreter: `VIGIL_INTEROP_PYTHON`, else `python3`.
pub fn python() -> String {
    std::env::var("VIGIL_INTEROP_PYTHON").unwrap_or_else(|_| "python3".to_owned())
}

/// The output and reference flags of a benchmark measured beside a Python reference.
#[derive(Debug, Clone, clap::Args)]
pub struct ReferenceArgs {
    /// Print exactly one JSON object on stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Fail (exit non-zero) when the reference (Open3D, OpenCV) cannot be run.
    #[arg(long)]
    pub require_reference: bool,
    /// Skip the reference (our figures only).
    #[arg(long, conflicts_with = "require_reference")]
    pub no_reference: bool,
}

#[derive(Debug, Deserialize)]
struct ScriptError {
    error: String,
}

/// Runs `script manifest` with [`python`], waiting at most `timeout` (then it is killed), and
/// parses the last non-empty stdout line. Any failure — no interpreter (`needs` names the
/// package the interpreter must have), a crash, the script's own error line, garbage on
/// stdout — is an error saying which.
pub fn run_json<T: DeserializeOwned>(
    script: &Path,
    manifest: &Path,
    timeout: Duration,
    needs: &str,
) -> Result<T> {
    let python = python();
    let mut child = Command::new(&python)
        .arg(script)
        .arg(manifest)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .with_context(|| {
            format!("cannot start `{python}` (set VIGIL_INTEROP_PYTHON to a Python with {needs})")
        })?;
    let mut stdout = child.stdout.take().context("no stdout pipe")?;
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        stdout.read_to_string(&mut s).map(|_| s)
    });
    let started = Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait().context("waiting for the interop script")? {
            break status;
        }
        if started.elapsed() > timeout {
            // Ours to end: started above, by its id.
            let _ = child.kill();
            let _ = child.wait();
            bail!("`{python} {}` ran longer than {} s and was killed", script.display(), timeout.as_secs());
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let out = reader
        .join()
        .map_err(|_| anyhow::anyhow!("the stdout reader panicked"))?
        .context("reading the script's stdout")?;
    let line = out.lines().rev().find(|l| !l.trim().is_empty()).unwrap_or("");
    if let Ok(e) = serde_json::from_str::<ScriptError>(line) {
        bail!("{}", e.error);
    }
    if !status.success() {
        bail!("`{python} {}` failed ({status}); its stderr is above", script.display());
    }
    serde_json::from_str(line).with_context(|| format!("parsing the script's output {line:?}"))
}
