//! Harness for Vigil's multi-process integration tests: locate the real binaries, give each
//! test its own service prefix, spawn processes that are killed when the test ends (pass or
//! fail), and wait for conditions with deadlines instead of fixed sleeps.
// A test harness: panicking with a clear message is how it reports a broken set-up.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use agent::client::ControlClient;
use ipc_types::{AgentStatus, ChangeState, ClusterStatus, ControlRequest, ControlResponse, RunKind};

pub mod tmpfs;
pub mod vlm_server;

/// Folder of the workspace's binaries for the profile this test was built with
/// (`target/<profile>/`, the parent of the test executable's `deps/`).
pub fn bin_dir() -> PathBuf {
    let exe = std::env::current_exe().unwrap_or_default();
    let mut dir = exe.parent().map(PathBuf::from).unwrap_or_default();
    if dir.ends_with("deps") {
        dir.pop();
    }
    dir
}

/// Path of a workspace binary. Panics with the fix when it has not been built, since the
/// tests spawn the real programs: `cargo build --workspace --bins` first.
pub fn bin(name: &str) -> PathBuf {
    let p = bin_dir().join(name);
    assert!(p.is_file(), "{} is missing: run `cargo build --workspace --bins` before the tests", p.display());
    p
}

/// A service prefix no other test (or concurrent run) uses.
pub fn unique_prefix(tag: &str) -> String {
    static N: AtomicU64 = AtomicU64::new(0);
    let nanos =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.subsec_nanos());
    format!("vigil/test-{tag}-{}-{}-{nanos}", std::process::id(), N.fetch_add(1, Ordering::Relaxed))
}

/// A child process that is SIGKILLed on drop if still running.
pub struct Proc {
    /// Program name, for messages.
    pub name: String,
    /// The child.
    pub child: Child,
    /// Folders the process wrote that go with it (a test agent's archive), removed on drop.
    pub scratch: Vec<std::path::PathBuf>,
}

impl Proc {
    /// Spawns `name` from the workspace binaries with `args`; stdout is piped, stderr inherited
    /// (visible with `--nocapture`).
    pub fn spawn(name: &str, args: &[&str]) -> Self {
        let child = Command::new(bin(name))
            .args(args)
            .env("RUST_LOG", std::env::var("RUST_LOG").unwrap_or_else(|_| "info".into()))
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("spawn {name}: {e}"));
        Self { name: name.to_owned(), child, scratch: Vec::new() }
    }

    /// Process id.
    pub fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    /// Sends a signal.
    pub fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child.
        unsafe { libc::kill(self.pid(), sig) };
    }

    /// Waits up to `timeout` for exit.
    pub fn wait_exit(&mut self, timeout: Duration) -> Option<ExitStatus> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Ok(Some(s)) = self.child.try_wait() {
                return Some(s);
            }
            if Instant::now() >= deadline {
                return None;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Whether it is still running.
    pub fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    /// Reads everything it wrote on stdout (after it exited).
    pub fn stdout(&mut self) -> String {
        let mut s = String::new();
        if let Some(mut out) = self.child.stdout.take() {
            let _ = std::io::Read::read_to_string(&mut out, &mut s);
        }
        s
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if self.running() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
        for dir in &self.scratch {
            let _ = std::fs::remove_dir_all(dir);
        }
    }
}

/// Polls `f` until it returns `Some` or `timeout` passes.
pub fn wait_for<T>(timeout: Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if Instant::now() >= deadline {
            return None;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Starts `vigil-agent` on `prefix` and waits until its control service answers.
pub fn start_agent(prefix: &str, extra: &[&str]) -> (Proc, ControlClient) {
    // Each agent archives its runs in its own folder (never the system's /var/lib/vigil).
    let data_dir = std::env::temp_dir().join(format!("vigil-test-data-{}", prefix.replace('/', "-")));
    let data_dir = data_dir.to_string_lossy().into_owned();
    let mut args = vec!["--prefix", prefix, "--status-interval", "1"];
    if !extra.contains(&"--data-dir") {
        args.extend_from_slice(&["--data-dir", &data_dir]);
    }
    // Run logs of tests go to a temporary folder, never the system's log folder.
    let logs = std::env::temp_dir().join(format!("vigil-test-logs-{}", prefix.replace('/', "_")));
    let logs = logs.display().to_string();
    if !extra.contains(&"--record-dir") {
        args.extend(["--record-dir", logs.as_str()]);
    }
    // Every test agent serves its HTTP API on a free loopback port unless the test picks one:
    // the default port would collide between parallel tests.
    if !extra.contains(&"--api-bind") {
        args.extend(["--api-bind", "127.0.0.1:0"]);
    }
    args.extend_from_slice(extra);
    let mut agent = Proc::spawn("vigil-agent", &args);
    if !extra.contains(&"--data-dir") {
        agent.scratch.push(std::path::PathBuf::from(&data_dir));
    }
    if !extra.contains(&"--record-dir") {
        agent.scratch.push(std::path::PathBuf::from(&logs));
    }
    let client = ControlClient::connect(prefix).expect("control client");
    let up = wait_for(Duration::from_secs(20), || client.status(Duration::from_millis(200)).ok());
    assert!(up.is_some(), "vigil-agent did not answer on {prefix} (running: {})", agent.running());
    (agent, client)
}

/// Status, waiting until `pred` holds (or the timeout; then the last status is returned).
pub fn status_when(
    client: &ControlClient,
    timeout: Duration,
    pred: impl Fn(&AgentStatus) -> bool,
) -> AgentStatus {
    let mut last = None;
    let got = wait_for(timeout, || {
        let s = client.status(Duration::from_millis(500)).ok()?;
        let ok = pred(&s);
        last = Some(s.clone());
        ok.then_some(s)
    });
    got.or(last).expect("no status from the agent")
}

/// Parses the one-line JSON summary `vigil-sensor` prints on exit.
pub fn sensor_summary(out: &str) -> serde_json::Value {
    let line = out.lines().rev().find(|l| l.trim_start().starts_with('{')).unwrap_or("{}");
    serde_json::from_str(line).unwrap_or(serde_json::Value::Null)
}

/// Runs `vigil-sensor` to the end: `frames` frames of `source` at `fps` (waiting up to 10 s for
/// the agent to subscribe), `extra` arguments after those; asserts a clean exit within
/// `timeout` and returns the frames it published.
pub fn publish_frames(
    prefix: &str,
    source: &str,
    frames: u64,
    fps: &str,
    extra: &[&str],
    timeout: Duration,
) -> u64 {
    let mut sensor = spawn_sensor(prefix, source, frames, fps, extra);
    let exit = sensor.wait_exit(timeout).unwrap_or_else(|| panic!("sensor {source} did not finish"));
    assert!(exit.success(), "sensor {source} failed: {exit}");
    sensor_summary(&sensor.stdout())["frames_published"].as_u64().expect("the sensor's summary")
}

/// Starts `vigil-sensor` publishing `frames` frames of `source` at `fps` (waiting up to 10 s
/// for the agent to subscribe), `extra` arguments after those.
pub fn spawn_sensor(prefix: &str, source: &str, frames: u64, fps: &str, extra: &[&str]) -> Proc {
    let frames = frames.to_string();
    let mut args = vec![
        "--prefix",
        prefix,
        "--source",
        source,
        "--frames",
        &frames,
        "--fps",
        fps,
        "--wait-for-subscriber",
        "10",
    ];
    args.extend_from_slice(extra);
    Proc::spawn("vigil-sensor", &args)
}

/// Path of a workspace example program (`cargo test --workspace` builds the examples; for a
/// single test binary run `cargo build -p agent --examples` first).
pub fn example(name: &str) -> PathBuf {
    let p = bin_dir().join("examples").join(name);
    assert!(
        p.is_file(),
        "{} is missing: run `cargo build -p agent --examples` before this test",
        p.display()
    );
    p
}

/// A loopback port that was free a moment ago (for a process that must be told its port).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("free port")
}

/// A temporary folder removed (with its contents) on drop.
pub struct Scratch(pub PathBuf);

impl Scratch {
    /// Creates `<tmp>/vigil-<tag>-<pid>-<n>`.
    pub fn new(tag: &str) -> Self {
        static N: AtomicU64 = AtomicU64::new(0);
        let dir = std::env::temp_dir().join(format!(
            "vigil-{tag}-{}-{}",
            std::process::id(),
            N.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).expect("scratch folder");
        Self(dir)
    }

    /// A path inside.
    pub fn join(&self, p: &str) -> PathBuf {
        self.0.join(p)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// Sends a control request that must succeed; returns the answer.
pub fn command(client: &ControlClient, r: ControlRequest) -> ControlResponse {
    let resp = client.command(&r, Duration::from_secs(5)).unwrap();
    assert!(matches!(resp, ControlResponse::Ok { .. }), "{r:?} -> {resp:?}");
    resp
}

/// Starts a run of `kind` at `site` (a patrol against the site's latest baseline).
pub fn start_run(client: &ControlClient, kind: RunKind, site: &str) {
    command(
        client,
        ControlRequest::StartRun { kind, site: site.into(), baseline: None, unregistered: false },
    );
}

/// Starts a baseline run of `site`: frames that arrive while no run is active make no
/// keyframes, detections or clusters, so a test that expects them starts a run first.
pub fn start_baseline(client: &ControlClient, site: &str) {
    start_run(client, RunKind::Baseline, site);
}

/// Stops the active run. A baseline (with keyframes): waits until its vocabulary is trained
/// (CPU the next steps would otherwise share) and returns its clusters. A patrol: waits until
/// the change filter is idle and every cluster has left `Candidate`, and returns them.
pub fn stop_run(client: &ControlClient, patrol: bool) -> Vec<ClusterStatus> {
    let vocabularies = |s: &AgentStatus| {
        s.counter("registration_vocabularies_saved") + s.counter("registration_vocabularies_failed")
    };
    let before = client.status(Duration::from_secs(2)).unwrap();
    let baseline = before.run.as_ref().is_some_and(|r| r.kind == RunKind::Baseline && r.keyframes > 0);
    command(client, ControlRequest::StopRun);
    if !patrol {
        if baseline {
            status_when(client, Duration::from_secs(60), |s| vocabularies(s) > vocabularies(&before));
        }
        return client.clusters(None, Duration::from_secs(2)).unwrap();
    }
    let mut last = Vec::new();
    let judged = wait_for(Duration::from_secs(90), || {
        let s = client.status(Duration::from_secs(2)).ok()?;
        let idle = s.bounded.iter().any(|b| b.name == "change_queue_batches" && b.len == 0);
        let c = client.clusters(None, Duration::from_secs(2)).ok()?;
        let done = idle && !c.is_empty() && c.iter().all(|k| k.state != ChangeState::Candidate);
        last = c.clone();
        done.then_some(c)
    });
    judged.unwrap_or_else(|| panic!("clusters still without a verdict: {last:?}"))
}

/// Runs `vigil-sensor` to the end ([`publish_frames`]: `frames` of `source` at `fps`, then
/// `extra`) and waits until the agent has taken them all and (nearly: 95 %) every new
/// keyframe's detection is joined or expired. Returns the status then.
pub fn publish_and_join(
    prefix: &str,
    client: &ControlClient,
    source: &str,
    frames: u64,
    fps: &str,
    extra: &[&str],
) -> AgentStatus {
    let before = client.status(Duration::from_secs(2)).expect("status before publishing");
    let published = publish_frames(prefix, source, frames, fps, extra, Duration::from_secs(60));
    assert_eq!(published, frames, "the sensor published {published} of {frames} frames");
    let kf0 = before.keyframes;
    let done0 = before.counter("join_joined") + before.counter("join_expired");
    status_when(client, Duration::from_secs(20), |s| {
        s.frames_received >= before.frames_received + published
            && s.counter("join_joined") + s.counter("join_expired") >= done0 + (s.keyframes - kf0) * 95 / 100
    })
}
