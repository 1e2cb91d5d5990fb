//! Unix domain stream socket transport (`std::os::unix::net`), the copy-based reference: the
//! same header image plus payload, length-prefixed (see [`super::wire`]), written with one
//! `write_all`; acknowledgements come back on the same stream.
//!
//! Sender: patches `frame_id`, stamps `CLOCK_MONOTONIC`, patches `stamp_ns`, then
//! `write_all(prefix + header + payload)` (blocking). Receiver: reads the whole message into its
//! preallocated buffer (the kernel copies it in) and stamps when the last byte is there. Its
//! reads are, by default, non-blocking and busy-polled (`--socket-read busy`, best case, like the
//! iceoryx2 receiver); `--socket-read blocking` measures plain blocking reads instead.

use std::io::{self, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};

use super::child::ChildGuard;
use super::wire::{
    CHECK_EVERY, FRAME_ID_AT, HEADER_BYTES, PREFIX_BYTES, STAMP_AT, encode_header, put_u64, spot_check,
    view_header,
};
use super::{Measured, Plan, ReceiverArgs, SocketRead, Transport, Watchdog, receiver_command};
use crate::clock::monotonic_ns;
use crate::sched::current_cpu;

/// Removes the socket file when the run ends, however it ends.
struct SocketFile(PathBuf);

impl Drop for SocketFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// Sender side: binds the socket, spawns the receiver, sends `plan.total` messages one at a
/// time and returns the receiver's latencies (nanoseconds, in message order).
pub fn measure(plan: &Plan<'_>) -> Result<Measured> {
    let path =
        std::env::temp_dir().join(format!("vigil-bench-{}-ipc-{}.sock", std::process::id(), plan.bytes));
    let _ = std::fs::remove_file(&path);
    let listener = UnixListener::bind(&path).with_context(|| format!("binding {}", path.display()))?;
    let _file = SocketFile(path.clone());
    listener.set_nonblocking(true).context("listener non-blocking")?;

    let endpoint = path.to_str().context("socket path is not UTF-8")?;
    let mut child = ChildGuard::spawn(receiver_command(plan, Transport::Socket, endpoint)?, "socket")?;
    let deadline = Instant::now() + plan.timeout;
    let mut stream = loop {
        match listener.accept() {
            Ok((stream, _)) => break stream,
            Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                child.check_alive()?;
                if Instant::now() > deadline {
                    bail!("the socket receiver did not connect within {:?}", plan.timeout);
                }
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(e) => return Err(e).context("accepting the receiver"),
        }
    };
    stream.set_nonblocking(false).context("stream blocking")?;
    stream.set_read_timeout(Some(plan.timeout)).context("read timeout")?;
    stream.set_write_timeout(Some(plan.timeout)).context("write timeout")?;

    let mut msg = Vec::with_capacity(PREFIX_BYTES + HEADER_BYTES + plan.bytes);
    msg.extend_from_slice(&((HEADER_BYTES + plan.bytes) as u64).to_le_bytes());
    msg.extend_from_slice(&encode_header(&plan.header));
    msg.extend_from_slice(plan.payload);

    let mut ack = [0u8; 8];
    let mut sender_cpus = Vec::with_capacity(plan.total);
    for seq in 0..plan.total as u64 {
        put_u64(&mut msg, FRAME_ID_AT, seq);
        let sent_ns = monotonic_ns();
        put_u64(&mut msg, STAMP_AT, sent_ns);
        stream.write_all(&msg).with_context(|| format!("writing message {seq}"))?;
        stream.read_exact(&mut ack).with_context(|| format!("reading ack {seq}"))?;
        let got = u64::from_le_bytes(ack);
        if got != seq {
            bail!("ack {got} while waiting for {seq}");
        }
        sender_cpus.push(current_cpu());
        std::thread::sleep(plan.pause);
    }
    drop(stream);
    let out = child.finish(plan.timeout)?;
    super::parse_report(&out, plan.total, sender_cpus)
}

/// Fills `buf` from `stream`, busy-polling a non-blocking stream or blocking on a blocking one.
fn read_full(stream: &mut UnixStream, buf: &mut [u8], busy: bool, watchdog: &mut Watchdog) -> Result<()> {
    let mut filled = 0;
    while filled < buf.len() {
        match stream.read(&mut buf[filled..]) {
            Ok(0) => bail!("the sender closed the socket"),
            Ok(n) => filled += n,
            Err(e) if e.kind() == io::ErrorKind::WouldBlock && busy => {
                std::hint::spin_loop();
                watchdog.tick()?;
            }
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) if matches!(e.kind(), io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut) => {
                bail!("no data within the read timeout")
            }
            Err(e) => return Err(e).context("reading from the socket"),
        }
    }
    Ok(())
}

fn write_full(stream: &mut UnixStream, mut buf: &[u8], watchdog: &mut Watchdog) -> Result<()> {
    while !buf.is_empty() {
        match stream.write(buf) {
            Ok(0) => bail!("the sender closed the socket"),
            Ok(n) => buf = &buf[n..],
            Err(e) if e.kind() == io::ErrorKind::WouldBlock || e.kind() == io::ErrorKind::Interrupted => {
                std::hint::spin_loop();
                watchdog.tick()?;
            }
            Err(e) => return Err(e).context("writing to the socket"),
        }
    }
    Ok(())
}

/// Receiver side (in its own process): connects and reads `args.count` messages.
pub fn receive(args: &ReceiverArgs) -> Result<(Vec<u64>, Vec<Option<u16>>)> {
    let timeout = Duration::from_secs(args.timeout_s);
    let mut stream = UnixStream::connect(Path::new(&args.endpoint))
        .with_context(|| format!("connecting to {}", args.endpoint))?;
    let busy = args.socket_read == SocketRead::Busy;
    match args.socket_read {
        SocketRead::Busy => stream.set_nonblocking(true).context("stream non-blocking")?,
        SocketRead::Blocking => stream.set_read_timeout(Some(timeout)).context("read timeout")?,
    }
    let mut watchdog = Watchdog::new(args.parent_pid, timeout);
    let expected = HEADER_BYTES + args.bytes;
    let mut prefix = [0u8; PREFIX_BYTES];
    let mut body = vec![0u8; expected];
    let mut latencies = Vec::with_capacity(args.count);
    let mut cpus = Vec::with_capacity(args.count);
    while latencies.len() < args.count {
        read_full(&mut stream, &mut prefix, busy, &mut watchdog)?;
        let len = u64::from_le_bytes(prefix);
        if len != expected as u64 {
            bail!("message of {len} bytes, expected {expected}");
        }
        read_full(&mut stream, &mut body, busy, &mut watchdog)?;
        let recv_ns = monotonic_ns();
        let view = view_header(&body[..HEADER_BYTES]).context("short header")?;
        latencies.push(recv_ns.saturating_sub(view.stamp_ns));
        cpus.push(current_cpu());
        let seq = latencies.len() - 1;
        if view.announced_len != args.bytes as u64 {
            bail!(
                "message {seq}: header announces {} payload bytes, expected {}",
                view.announced_len,
                args.bytes
            );
        }
        if view.frame_id != seq as u64 {
            bail!("message {seq} carries frame_id {}", view.frame_id);
        }
        if seq % CHECK_EVERY == 0 && !spot_check(&body[HEADER_BYTES..]) {
            bail!("message {seq}: payload content differs from what was sent");
        }
        write_full(&mut stream, &view.frame_id.to_le_bytes(), &mut watchdog)?;
        watchdog.reset();
    }
    Ok((latencies, cpus))
}
