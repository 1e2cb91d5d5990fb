//! `vigil queries TEXT...`: replace the active query set.

use std::time::Duration;

use agent::client::ControlClient;
use anyhow::Context;
use ipc_types::{ControlRequest, ControlResponse};

use crate::cli::QueriesArgs;

pub fn run(prefix: &str, args: QueriesArgs) -> anyhow::Result<()> {
    let client = ControlClient::connect(prefix).context("connecting to the agent")?;
    if let ControlResponse::Ok { message, .. } =
        client.command(&ControlRequest::SetQueries { texts: args.texts }, Duration::from_secs(2))?
    {
        println!("{message}");
    }
    Ok(())
}
