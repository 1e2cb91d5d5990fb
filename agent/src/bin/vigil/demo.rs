//! `vigil demo`: the main job on built-in defaults. Starts `vigil-agent` and `vigil-sensor`
//! (the built-in synthetic source) as separate processes on a private service prefix, prints
//! the agent's status while frames flow, then stops both and checks the outcome.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use agent::client::ControlClient;
use agent::status::status_line;
use anyhow::{Context, bail};

use crate::cli::DemoArgs;

/// Kills the child on drop unless it already exited, so an error path leaves no orphan.
struct Guard {
    name: &'static str,
    child: Child,
}

impl Guard {
    fn terminate(&mut self, grace: Duration) -> anyhow::Result<()> {
        if self.child.try_wait()?.is_some() {
            return Ok(());
        }
        let pid = libc::pid_t::try_from(self.child.id()).context("pid")?;
        // SAFETY: plain kill(2) on our own child's pid.
        unsafe { libc::kill(pid, libc::SIGTERM) };
        let deadline = Instant::now() + grace;
        while Instant::now() < deadline {
            if self.child.try_wait()?.is_some() {
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        self.child.kill()?;
        bail!("{} did not stop within {:?} of SIGTERM", self.name, grace);
    }
}

impl Drop for Guard {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn binary(dir: &Path, name: &str) -> anyhow::Result<PathBuf> {
    let p = dir.join(name);
    if !p.is_file() {
        bail!("{} not found; build the workspace first (cargo build --release --workspace)", p.display());
    }
    Ok(p)
}

pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let dir = match args.bin_dir {
        Some(d) => d,
        None => std::env::current_exe()?.parent().context("executable has no folder")?.to_path_buf(),
    };
    let prefix = format!("vigil/demo-{}", std::process::id());
    println!("vigil demo: agent and sensor on service prefix {prefix}");

    let mut agent_proc = Guard {
        name: "vigil-agent",
        child: Command::new(binary(&dir, "vigil-agent")?)
            .args(["--prefix", &prefix, "--status-interval", "0"])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .spawn()
            .context("starting vigil-agent")?,
    };
    let client = ControlClient::connect(&prefix)?;
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        match client.status(Duration::from_millis(200)) {
            Ok(_) => break,
            Err(_) if Instant::now() < deadline => std::thread::sleep(Duration::from_millis(50)),
            Err(e) => return Err(e).context("the agent did not come up"),
        }
    }

    let mut sensor = Guard {
        name: "vigil-sensor",
        child: Command::new(binary(&dir, "vigil-sensor")?)
            .args(["--prefix", &prefix, "--wait-for-subscriber", "10"])
            .args(["--frames", &args.frames.to_string(), "--fps", &args.fps.to_string()])
            .args(["--width", &args.width.to_string(), "--height", &args.height.to_string()])
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .spawn()
            .context("starting vigil-sensor")?,
    };
    let sensor_exit = loop {
        if let Some(code) = sensor.child.try_wait()? {
            break code;
        }
        std::thread::sleep(Duration::from_secs(1));
        match client.status(Duration::from_secs(1)) {
            Ok(s) => println!("[{:>5.1}s] {}", s.uptime_s, status_line(&s)),
            Err(e) => println!("status unavailable: {e}"),
        }
    };
    let mut sensor_summary = String::new();
    if let Some(mut out) = sensor.child.stdout.take() {
        std::io::Read::read_to_string(&mut out, &mut sensor_summary)?;
    }
    if !sensor_exit.success() {
        bail!("vigil-sensor failed ({sensor_exit})");
    }
    let published: serde_json::Value =
        serde_json::from_str(sensor_summary.trim()).context("reading vigil-sensor's summary")?;
    let published = published["frames_published"].as_u64().unwrap_or(0);

    // Let the agent take the last frames, then read its final figures.
    std::thread::sleep(Duration::from_millis(300));
    let s = client.status(Duration::from_secs(2))?;
    agent_proc.terminate(Duration::from_secs(3))?;

    println!();
    println!("final agent status");
    println!("  frames published by the sensor {published}");
    println!("  {}", status_line(&s));
    println!(
        "  keyframes {} of {} accepted frames ({:.0}% of frames skipped as redundant)",
        s.keyframes,
        s.frames_accepted,
        if s.frames_accepted > 0 {
            100.0 * (1.0 - s.keyframes as f64 / s.frames_accepted as f64)
        } else {
            0.0
        }
    );
    for b in &s.bounded {
        println!("  bound {:<26} {:>8} / {:<8} dropped {}", b.name, b.len, b.capacity, b.dropped);
    }
    if s.frames_received == 0 || s.keyframes == 0 {
        bail!("the agent received no frames");
    }
    if s.frames_accepted + s.frames_lost < published {
        bail!(
            "frames went missing without being counted: published {published}, accepted {}, lost {}",
            s.frames_accepted,
            s.frames_lost
        );
    }
    println!("demo ok");
    Ok(())
}
