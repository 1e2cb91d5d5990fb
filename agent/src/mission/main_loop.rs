//! The mission's loop: ports opened, the WaitSet attached to the frame, detection and control
//! wake-up events and to the tick, every wake-up turned into [`super::Event`]s for the state
//! (through the ports layer, which carries out their [`super::Effects`]), and the shutdown
//! ladder. Data arrives at once; the tick collects the stage workers' outcomes, does the timed
//! work (expiry, the change worker's queue, status, recording) and drains everything again, so
//! a lost wake-up costs one tick.

use super::*;

/// Runs the agent until a signal or `shutdown`. `ready` is called once the services are up.
pub fn run(
    cfg: AgentConfig,
    shutdown: Shutdown,
    ready: impl FnOnce(&ServiceNames),
) -> Result<MissionSummary, MissionError> {
    let names = ServiceNames::new(&cfg.ipc.service_prefix)?;
    let node = NodeBuilder::new()
        .name(&"vigil-agent".try_into().map_err(iox("node name"))?)
        .create::<Ipc>()
        .map_err(iox("node"))?;
    cleanup_dead_nodes(&node);
    let ports = open_ports(&node, &names)?;
    let waitset = WaitSetBuilder::new().create::<Ipc>().map_err(iox("waitset"))?;
    let ready_guard = waitset.attach_notification(&ports.frames_ready).map_err(iox("waitset attach"))?;
    let detections_guard =
        waitset.attach_notification(&ports.detections_ready).map_err(iox("waitset attach"))?;
    let control_guard = waitset.attach_notification(&ports.control_ready).map_err(iox("waitset attach"))?;
    let tick = Duration::from_millis(cfg.ipc.tick_ms);
    let tick_guard = waitset.attach_interval(tick).map_err(iox("waitset interval"))?;

    let mut state = State::new(cfg, names.clone(), Clock::system());
    // A restored query set goes out again at once (history 1): the detector and the agent
    // agree on the version the detector answers with.
    if !state.queries.is_empty()
        && let Err(e) = ports.queries.send_copy(state.queries)
    {
        warn!("restored query set not published: {e:?}");
    }
    let api = start_api(&state)?;
    info!(prefix = names.prefix(), version = crate::VERSION, "agent ready");
    ready(&names);
    // Under systemd (Type=notify): ready now; the loop's tick feeds the watchdog.
    let mut notifier = crate::notify::Notifier::from_env();
    notifier.ready(&format!("ready on {}", names.prefix()));

    let mut last_cleanup = Instant::now();
    let mut on_event = |id: WaitSetAttachmentId<Ipc>| {
        if id.has_event_from(&ready_guard) {
            // Consume the wake-ups, then the frames they announced.
            let _ = ports.frames_ready.try_wait(|_| {});
            ports.drain_frames(&mut state);
        }
        if id.has_event_from(&detections_guard) {
            // Frames first: a detection's keyframe came before it.
            let _ = ports.detections_ready.try_wait(|_| {});
            ports.drain_frames(&mut state);
            ports.drain_detections(&mut state);
        }
        if id.has_event_from(&control_guard) {
            let _ = ports.control_ready.try_wait(|_| {});
            ports.serve_control(&mut state);
        }
        if id.has_event_from(&tick_guard) {
            ports.drain_frames(&mut state);
            ports.drain_detections(&mut state);
            // iceoryx2 hands a late subscriber the history (the current query set) only when the
            // publisher next updates its connections; a detector that starts after the last
            // SetQueries would otherwise never get the queries.
            if let Err(e) = ports.queries.update_connections() {
                debug!("query publisher connection update failed: {e:?}");
            }
            let now = state.clock.now();
            ports.outcomes(&mut state);
            ports.tick(&mut state);
            ports.serve_control(&mut state);
            // Only a loop that gets here pings: a stuck stage stops the pings and systemd's
            // WatchdogSec restarts the agent.
            notifier.tick(now, || status_line(&state.status()));
            // A crashed peer (SIGKILLed sensor) leaves resources behind; clean them while
            // running so its slots are freed promptly.
            if now.duration_since(last_cleanup) >= Duration::from_secs(2) {
                cleanup_dead_nodes(&node);
                last_cleanup = now;
            }
        }
        if shutdown.requested() { CallbackProgression::Stop } else { CallbackProgression::Continue }
    };
    let reason = loop {
        match waitset.wait_and_process(&mut on_event) {
            // iceoryx2 reports every interrupted wait as `Interrupt`, whatever the signal
            // (SIGCONT after a SIGSTOP, SIGWINCH, ...). Waiting again lets iceoryx2 check whether
            // SIGINT/SIGTERM was the cause: then the next call returns `TerminationRequest`.
            Ok(WaitSetRunResult::Interrupt) => {
                debug!("wait interrupted by a signal; checking for termination");
                continue;
            }
            Ok(WaitSetRunResult::TerminationRequest) => break "SIGINT/SIGTERM",
            Ok(WaitSetRunResult::StopRequest) => break "shutdown requested",
            Ok(WaitSetRunResult::AllEventsHandled) => break "all events handled",
            Err(e) => {
                error!("waitset failed: {e:?}");
                break "waitset error";
            }
        }
    };
    // Final drain of control so a client waiting on a last request is not left hanging; then
    // the API stops taking requests (in-flight downloads are cut; clients resume them).
    ports.serve_control(&mut state);
    drop(api);
    let status = state.status();
    notifier.stopping(&format!("stopping ({reason})"));
    info!(reason, "agent stopping; final status: {}", status_line(&status));
    // Shutdown ladder, last rung: the run log is finished (summary written) before exit.
    state.record_snapshot();
    record::log_layer::uninstall();
    state.recorder.shutdown();
    Ok(MissionSummary { reason, status })
}

/// Starts the HTTP API. A misconfiguration stops the agent; an address that cannot be bound
/// (in use) is logged and the agent runs without the API, like without a recorder: the mission
/// matters more than the operator's door to it.
pub(super) fn start_api(state: &State) -> Result<Option<crate::api::ApiHandle>, MissionError> {
    let cfg = &state.cfg;
    let ctx = crate::api::Context {
        service_prefix: state.names.prefix().to_owned(),
        data_dir: cfg.archive.data_dir.clone(),
        record_dir: std::path::PathBuf::from(&cfg.record.dir),
        record: state.recorder.enabled().then(|| state.recorder.watch()),
        record_budget_bytes: cfg.record.dir_budget_bytes,
        archive_budget_bytes: cfg.archive.max_bytes,
    };
    match crate::api::start(&cfg.api, ctx) {
        Ok(h) => Ok(h),
        Err(e @ crate::api::ApiError::Bind { .. }) => {
            error!("HTTP API not started, the agent runs without it: {e}");
            Ok(None)
        }
        Err(e) => {
            error!("{e}");
            Err(e.into())
        }
    }
}
