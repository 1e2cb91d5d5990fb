//! `vigil run start|stop`: mission control.

use std::time::Duration;

use agent::client::ControlClient;
use anyhow::Context;
use ipc_types::{ControlRequest, ControlResponse, RunKind};

use crate::cli::{Kind, RunAction, RunArgs};

pub fn run(prefix: &str, args: RunArgs) -> anyhow::Result<()> {
    let client = ControlClient::connect(prefix).context("connecting to the agent")?;
    let request = match args.action {
        RunAction::Start { kind, site, baseline, unregistered } => ControlRequest::StartRun {
            kind: match kind {
                Kind::Baseline => RunKind::Baseline,
                Kind::Patrol => RunKind::Patrol,
            },
            site,
            baseline,
            unregistered,
        },
        RunAction::Stop => ControlRequest::StopRun,
    };
    if let ControlResponse::Ok { message, run } = client.command(&request, Duration::from_secs(2))? {
        println!("{message}");
        if let Some(r) = run {
            println!(
                "run {} (id {}) site {} {:?} keyframes {}",
                r.name, r.run_id, r.site, r.kind, r.keyframes
            );
        }
    }
    Ok(())
}
