//! iceoryx2 transport: `ipc::Service` publish-subscribe with a `[u8]` slice payload and
//! [`FrameHeader`] as user header, exactly the shape of Vigil's `frames` service, sized for
//! this benchmark (1 publisher, 1 subscriber, buffer 2, one loan, static allocation of exactly
//! the payload length).
//!
//! Sender: loan → write the payload in place (the producer's one copy; this is the zero-copy
//! point) → header → stamp `CLOCK_MONOTONIC` → `send()`. Receiver: busy-polls `receive()`,
//! stamps as soon as it holds the sample, reads only the header and the slice length (it gets a
//! pointer; the payload bytes are touched only by the spot check of every
//! [`CHECK_EVERY`]-th message, after the stamp). Acknowledgements travel back on a second,
//! tiny `u64` service; the sender waits for each before the next message.
//!
//! Two series. The headline (`plan.rewrite == false`) measures the transport: each chunk of the
//! publisher's pool is written in full once, and later loans of it send it as it is, just as
//! the socket sender sends its one prepared buffer — iceoryx2's own benchmark works this way.
//! The second (`rewrite`) writes the whole payload before every `send()`, as a producer that
//! renders each frame in place does: on the 2-core development VM (4 MiB L2 per core) `send()`
//! then runs on caches the write has just churned and grows from ~0.3 µs to ~2 µs at 6 MB.
//! Both are reported, so the effect is visible rather than hidden.

use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, bail};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::Builder;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use ipc_types::FrameHeader;

use super::child::ChildGuard;
use super::wire::{CHECK_EVERY, announced_len, spot_check};
use super::{Measured, Plan, ReceiverArgs, Watchdog, receiver_command};
use crate::clock::monotonic_ns;
use crate::sched::current_cpu;

/// Acknowledgement value the receiver sends once its ports exist.
const READY: u64 = u64::MAX;

type Data = PortFactory<ipc::Service, [u8], FrameHeader>;
type Ack = PortFactory<ipc::Service, u64, ()>;

fn node() -> Result<Node<ipc::Service>> {
    // No signal handlers: Ctrl-C must end the benchmark, not wait for a `node.wait()` that
    // the busy loops never call.
    NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| anyhow!("creating the iceoryx2 node: {e:?}"))
}

fn service_name(name: &str) -> Result<ServiceName> {
    ServiceName::new(name).map_err(|e| anyhow!("service name {name:?}: {e:?}"))
}

fn ack_name(data: &str) -> String {
    format!("{data}-ack")
}

fn data_builder(node: &Node<ipc::Service>, name: &ServiceName) -> Builder<[u8], FrameHeader, ipc::Service> {
    node.service_builder(name)
        .publish_subscribe::<[u8]>()
        .user_header::<FrameHeader>()
        .max_publishers(1)
        .max_subscribers(1)
        .subscriber_max_buffer_size(2)
        .subscriber_max_borrowed_samples(1)
        .history_size(0)
        .enable_safe_overflow(true)
}

fn ack_builder(node: &Node<ipc::Service>, name: &ServiceName) -> Builder<u64, (), ipc::Service> {
    node.service_builder(name)
        .publish_subscribe::<u64>()
        .max_publishers(1)
        .max_subscribers(1)
        .subscriber_max_buffer_size(2)
        .subscriber_max_borrowed_samples(1)
        .history_size(0)
        .enable_safe_overflow(true)
}

/// Sender side: creates both services, spawns the receiver, sends `plan.total` messages one at
/// a time and returns the receiver's latencies (nanoseconds, in message order).
pub fn measure(plan: &Plan<'_>) -> Result<Measured> {
    let node = node()?;
    let name = format!("vigil-bench/{}/ipc-{}", std::process::id(), plan.bytes);
    let data_name = service_name(&name)?;
    let ack_service_name = service_name(&ack_name(&name))?;
    let data: Data =
        data_builder(&node, &data_name).create().map_err(|e| anyhow!("creating service {name}: {e:?}"))?;
    let ack: Ack = ack_builder(&node, &ack_service_name)
        .create()
        .map_err(|e| anyhow!("creating service {name}-ack: {e:?}"))?;
    let publisher = data
        .publisher_builder()
        .initial_max_slice_len(plan.bytes)
        .allocation_strategy(AllocationStrategy::Static)
        .max_loaned_samples(1)
        .create()
        .map_err(|e| anyhow!("creating the publisher: {e:?}"))?;
    let acks = ack
        .subscriber_builder()
        .buffer_size(2)
        .create()
        .map_err(|e| anyhow!("creating the ack subscriber: {e:?}"))?;

    let mut child =
        ChildGuard::spawn(receiver_command(plan, super::Transport::Iceoryx2, &name)?, "iceoryx2")?;
    let wait_ack = |child: &mut ChildGuard, expected: u64| -> Result<()> {
        let deadline = Instant::now() + plan.timeout;
        let mut polls: u32 = 0;
        loop {
            if let Some(sample) = acks.receive().map_err(|e| anyhow!("receiving an ack: {e:?}"))? {
                let got = *sample.payload();
                if got != expected {
                    bail!("ack {got} while waiting for {expected}");
                }
                return Ok(());
            }
            // Yield rather than spin: the ack is not timed, and on a 2-core machine the core is
            // better left to the receiver.
            std::thread::yield_now();
            polls = polls.wrapping_add(1);
            if polls.is_multiple_of(256) {
                child.check_alive()?;
                if Instant::now() > deadline {
                    bail!("no ack {expected} within {:?}", plan.timeout);
                }
            }
        }
    };
    wait_ack(&mut child, READY).context("waiting for the iceoryx2 receiver to start")?;

    let mut sender_cpus = Vec::with_capacity(plan.total);
    let mut written = std::collections::HashSet::new();
    for seq in 0..plan.total as u64 {
        let sample = publisher
            .loan_slice_uninit(plan.bytes)
            .map_err(|e| anyhow!("loaning {} bytes: {e:?}", plan.bytes))?;
        let chunk = sample.payload().as_ptr() as usize;
        let mut sample = if plan.rewrite || !written.contains(&chunk) {
            written.insert(chunk);
            sample.write_from_slice(plan.payload)
        } else {
            // SAFETY: this chunk of the publisher's static pool was fully written by
            // `write_from_slice` when it was first loaned (tracked in `written`), and the pool
            // lives in an mmap'd shared-memory segment, so every byte is initialised; `u8` has
            // no invalid values. The receiver's spot check verifies the content is still the
            // pattern. This mirrors a producer that fills its frame in place before `send()`
            // and lets the figure measure the transport, not a 6 MB rewrite.
            unsafe { sample.assume_init() }
        };
        let header = sample.user_header_mut();
        *header = plan.header;
        header.frame_id = seq;
        let sent_ns = monotonic_ns();
        sample.user_header_mut().stamp_ns = sent_ns;
        let delivered = sample.send().map_err(|e| anyhow!("sending message {seq}: {e:?}"))?;
        if delivered != 1 {
            bail!("message {seq} reached {delivered} subscribers, expected 1");
        }
        wait_ack(&mut child, seq)?;
        sender_cpus.push(current_cpu());
        std::thread::sleep(plan.pause);
    }
    let out = child.finish(plan.timeout)?;
    super::parse_report(&out, plan.total, sender_cpus)
}

/// Receiver side (in its own process): opens both services, signals readiness, busy-polls.
pub fn receive(args: &ReceiverArgs) -> Result<(Vec<u64>, Vec<Option<u16>>)> {
    let node = node()?;
    let data_name = service_name(&args.endpoint)?;
    let ack_service_name = service_name(&ack_name(&args.endpoint))?;
    let data: Data = data_builder(&node, &data_name)
        .open()
        .map_err(|e| anyhow!("opening service {}: {e:?}", args.endpoint))?;
    let ack: Ack = ack_builder(&node, &ack_service_name)
        .open()
        .map_err(|e| anyhow!("opening service {}-ack: {e:?}", args.endpoint))?;
    let subscriber = data
        .subscriber_builder()
        .buffer_size(2)
        .create()
        .map_err(|e| anyhow!("creating the subscriber: {e:?}"))?;
    let acker = ack
        .publisher_builder()
        .max_loaned_samples(1)
        .create()
        .map_err(|e| anyhow!("creating the ack publisher: {e:?}"))?;
    acker.send_copy(READY).map_err(|e| anyhow!("sending ready: {e:?}"))?;

    let mut watchdog = Watchdog::new(args.parent_pid, Duration::from_secs(args.timeout_s));
    let mut latencies = Vec::with_capacity(args.count);
    let mut cpus = Vec::with_capacity(args.count);
    while latencies.len() < args.count {
        let Some(sample) = subscriber.receive().map_err(|e| anyhow!("receiving: {e:?}"))? else {
            std::hint::spin_loop();
            watchdog.tick()?;
            continue;
        };
        let recv_ns = monotonic_ns();
        let header = *sample.user_header();
        latencies.push(recv_ns.saturating_sub(header.stamp_ns));
        cpus.push(current_cpu());
        let seq = latencies.len() - 1;
        // The slice length comes from iceoryx2's chunk header: no payload byte is read.
        let len = sample.payload().len();
        if len != args.bytes || announced_len(&header) != args.bytes as u64 {
            bail!(
                "message {seq}: {len} payload bytes, header announces {}, expected {}",
                announced_len(&header),
                args.bytes
            );
        }
        if header.frame_id != seq as u64 {
            bail!("message {seq} carries frame_id {}", header.frame_id);
        }
        if seq % CHECK_EVERY == 0 && !spot_check(sample.payload()) {
            bail!("message {seq}: payload content differs from what was sent");
        }
        drop(sample);
        acker.send_copy(header.frame_id).map_err(|e| anyhow!("sending ack {seq}: {e:?}"))?;
        watchdog.reset();
    }
    Ok((latencies, cpus))
}
