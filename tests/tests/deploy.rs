//! deploy/: the systemd units pass `systemd-analyze verify` (with the ExecStart paths pointed at
//! the built binaries, since verify checks that they are executable) and say what the agent's
//! shutdown ladder and IPC need; the real agent speaks sd_notify to a real datagram socket:
//! READY=1 once up, WATCHDOG=1 at half of WATCHDOG_USEC, STOPPING=1 on SIGTERM.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::io::Write as _;

use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use tests::{Proc, Scratch, bin, unique_prefix};

const UNITS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../deploy/systemd");

fn unit(name: &str) -> String {
    std::fs::read_to_string(Path::new(UNITS).join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// `Key=value` of a unit (the last one wins, as in systemd).
fn directive<'a>(text: &'a str, key: &str) -> Option<&'a str> {
    text.lines().filter_map(|l| l.trim().strip_prefix(key)?.strip_prefix('=')).next_back()
}

fn seconds(v: &str) -> f64 {
    let v = v.trim();
    if let Some(m) = v.strip_suffix("min") {
        return m.trim().parse::<f64>().unwrap() * 60.0;
    }
    v.trim_end_matches('s').parse().unwrap()
}

#[test]
fn units_say_what_the_agent_needs() {
    let agent = unit("vigil-agent.service");
    for (k, v) in [
        ("Type", "notify"),
        ("User", "vigil"),
        ("Restart", "on-failure"),
        ("RemoveIPC", "no"),
        ("PrivateTmp", "no"),
        ("KillSignal", "SIGTERM"),
    ] {
        assert_eq!(directive(&agent, k), Some(v), "vigil-agent.service {k}");
    }
    // The ladder completes within 2 s; systemd waits longer before SIGKILL.
    assert!(seconds(directive(&agent, "TimeoutStopSec").unwrap()) >= 4.0);
    assert!(seconds(directive(&agent, "WatchdogSec").unwrap()) >= 2.0);
    assert!(directive(&agent, "MemoryMax").is_some());
    let sensor = unit("vigil-sensor@.service");
    for (k, v) in
        [("User", "vigil"), ("Restart", "on-failure"), ("RemoveIPC", "no"), ("KillSignal", "SIGTERM")]
    {
        assert_eq!(directive(&sensor, k), Some(v), "vigil-sensor@.service {k}");
    }
    assert!(sensor.contains("%i"), "the instance names the sensor");
    assert!(
        !Path::new(UNITS).join("vigil-sensor.service").exists(),
        "the template supersedes the plain unit"
    );
}

/// Runs `systemd-analyze verify` on the units; (success, everything it printed).
fn verify(files: &[PathBuf]) -> (bool, String) {
    let out = Command::new("systemd-analyze")
        .arg("verify")
        .arg("--man=no")
        .args(files)
        .env("SYSTEMD_LOG_COLOR", "0")
        .output()
        .expect("systemd-analyze");
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out.status.success(), text)
}

#[test]
fn units_pass_systemd_analyze_verify() {
    if Command::new("systemd-analyze").arg("--version").stdout(Stdio::null()).status().is_err() {
        // Straight to stderr: the test harness captures eprintln! unless --nocapture.
        let _ = writeln!(
            std::io::stderr(),
            "\n*** SKIP units_pass_systemd_analyze_verify: systemd-analyze is not installed ***\n"
        );
        return;
    }
    let dir = Scratch::new("test-deploy-units");
    let bins = tests::bin_dir().display().to_string();
    let _ = bin("vigil-agent");
    let _ = bin("vigil-sensor");
    // The installed paths, pointed at the built binaries: verify checks they are executable.
    let mut files = Vec::new();
    for name in ["vigil-agent.service", "vigil-sensor@.service"] {
        let text = unit(name).replace("/usr/local/bin/", &format!("{bins}/"));
        let p = dir.0.join(name);
        std::fs::write(&p, text).unwrap();
        files.push(p);
    }
    let (ok, text) = verify(&files);
    // verify exits 0 on unknown keys and bad values, only warning: any output is a failure.
    assert!(ok && text.trim().is_empty(), "systemd-analyze verify:\n{text}");

    // The check is real: a misspelt key and a bad value are reported.
    let broken = dir.0.join("broken").join("vigil-agent.service");
    std::fs::create_dir_all(broken.parent().unwrap()).unwrap();
    let text = std::fs::read_to_string(&files[0]).unwrap().replace("KillSignal=", "KillSignl=");
    std::fs::write(&broken, text.replace("Restart=on-failure", "Restart=sometimes")).unwrap();
    let (_, text) = verify(std::slice::from_ref(&broken));
    assert!(text.contains("KillSignl") && text.contains("sometimes"), "verify did not object:\n{text}");
}

fn recv_until(sock: &UnixDatagram, deadline: Instant, mut want: impl FnMut(&str) -> bool) -> Vec<String> {
    let mut got = Vec::new();
    let mut buf = vec![0u8; 4096];
    while Instant::now() < deadline {
        sock.set_read_timeout(Some(Duration::from_millis(100))).unwrap();
        match sock.recv(&mut buf) {
            Ok(n) => {
                let m = String::from_utf8_lossy(&buf[..n]).into_owned();
                let done = want(&m);
                got.push(m);
                if done {
                    break;
                }
            }
            Err(e) if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) => {}
            Err(e) => panic!("recv: {e}"),
        }
    }
    got
}

fn spawn_agent(prefix: &str, dir: &Path, notify_socket: &str, watchdog_usec: &str) -> Proc {
    let child = Command::new(bin("vigil-agent"))
        .args(["--prefix", prefix, "--status-interval", "0"])
        .arg("--data-dir")
        .arg(dir.join("data"))
        .arg("--record-dir")
        .arg(dir.join("logs"))
        .env("NOTIFY_SOCKET", notify_socket)
        .env("WATCHDOG_USEC", watchdog_usec)
        .env_remove("WATCHDOG_PID")
        .env("RUST_LOG", "warn")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .spawn()
        .unwrap();
    Proc { name: "vigil-agent".into(), child, scratch: Vec::new() }
}

fn check_protocol(sock: &UnixDatagram, mut agent: Proc) {
    let start = Instant::now();
    let first = recv_until(sock, start + Duration::from_secs(20), |_| true);
    assert!(
        first.first().is_some_and(|m| m.lines().any(|l| l == "READY=1") && m.contains("STATUS=")),
        "READY first: {first:?}"
    );
    // WATCHDOG_USEC = 400 ms: a ping every 200 ms from the mission loop.
    let t = Instant::now();
    let mut pings = 0;
    let got = recv_until(sock, t + Duration::from_secs(5), |m| {
        pings += usize::from(m.lines().any(|l| l == "WATCHDOG=1"));
        pings >= 4
    });
    assert!(pings >= 4, "watchdog pings: {got:?}");
    let per_ping = t.elapsed().as_secs_f64() / 4.0;
    assert!(per_ping < 0.4, "a ping every {per_ping:.3} s, WATCHDOG_USEC is 0.4 s");
    agent.signal(libc::SIGTERM);
    let got =
        recv_until(sock, Instant::now() + Duration::from_secs(3), |m| m.lines().any(|l| l == "STOPPING=1"));
    assert!(got.iter().any(|m| m.lines().any(|l| l == "STOPPING=1")), "STOPPING on SIGTERM: {got:?}");
    let exit = agent.wait_exit(Duration::from_secs(3));
    assert!(exit.is_some_and(|e| e.success()), "the agent exits cleanly after STOPPING: {exit:?}");
}

#[test]
fn agent_speaks_sd_notify_on_a_path_and_an_abstract_socket() {
    let dir = Scratch::new("test-deploy-notify");
    let path = dir.0.join("notify.sock");
    let sock = UnixDatagram::bind(&path).unwrap();
    let agent = spawn_agent(&unique_prefix("notify"), &dir.0, path.to_str().unwrap(), "400000");
    check_protocol(&sock, agent);

    use std::os::linux::net::SocketAddrExt;
    let name = format!("vigil-test-notify-{}", std::process::id());
    let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes()).unwrap();
    let sock = UnixDatagram::bind_addr(&addr).unwrap();
    let agent = spawn_agent(&unique_prefix("notify-abs"), &dir.0, &format!("@{name}"), "400000");
    check_protocol(&sock, agent);
}
