//! The receiver process: spawned from this very executable, killed and reaped on drop (also when
//! the benchmark fails halfway), so that no receiver outlives the run.
//!
//! The other direction is covered by the receiver itself: it exits when its parent is gone
//! (parent id changes) or when nothing arrives within its timeout.

use std::io::Read;
use std::process::{Child, ChildStdout, Command, Stdio};
use std::sync::mpsc;
use std::time::Duration;

use anyhow::{Context, Result, bail};

/// A running receiver process.
pub struct ChildGuard {
    child: Option<Child>,
    what: String,
}

impl ChildGuard {
    /// Spawns `cmd` with stdout piped (its report) and stderr inherited (its diagnostics).
    pub fn spawn(mut cmd: Command, what: &str) -> Result<Self> {
        let child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("spawning the {what} receiver"))?;
        Ok(Self { child: Some(child), what: what.to_owned() })
    }

    /// Fails when the receiver has already exited.
    pub fn check_alive(&mut self) -> Result<()> {
        let Some(child) = self.child.as_mut() else { bail!("{} receiver already reaped", self.what) };
        if let Some(status) = child.try_wait().context("polling the receiver")? {
            bail!("the {} receiver exited early ({status})", self.what);
        }
        Ok(())
    }

    /// Waits (at most `timeout`) for the receiver to print its report and exit successfully;
    /// returns what it printed on stdout.
    pub fn finish(mut self, timeout: Duration) -> Result<String> {
        let Some(child) = self.child.as_mut() else { bail!("{} receiver already reaped", self.what) };
        let stdout: ChildStdout = child.stdout.take().context("receiver stdout not piped")?;
        let (tx, rx) = mpsc::channel();
        // A reader thread, so that a wedged receiver costs a timeout instead of a hang; killing
        // the child (on drop) closes the pipe and ends the thread.
        std::thread::spawn(move || {
            let mut out = String::new();
            let mut stdout = stdout;
            let _ = tx.send(stdout.read_to_string(&mut out).map(|_| out));
        });
        let out = rx
            .recv_timeout(timeout)
            .with_context(|| format!("the {} receiver did not report within {timeout:?}", self.what))?
            .context("reading the receiver's report")?;
        let status = child.wait().context("waiting for the receiver")?;
        self.child = None;
        if !status.success() {
            bail!("the {} receiver failed ({status})", self.what);
        }
        Ok(out)
    }
}

impl Drop for ChildGuard {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            if let Ok(None) = child.try_wait() {
                let _ = child.kill();
            }
            let _ = child.wait();
        }
    }
}
