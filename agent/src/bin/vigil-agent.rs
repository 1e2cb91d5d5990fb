//! `vigil-agent`: the change-detection daemon. Parses arguments, loads the configuration and
//! runs the mission until SIGINT/SIGTERM.

use std::path::PathBuf;

use anyhow::Context;
use clap::Parser;

/// Vigil change-detection agent.
#[derive(Debug, Parser)]
#[command(version, about)]
struct Args {
    /// Configuration file (TOML); built-in defaults when omitted.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Override `ipc.service_prefix`.
    #[arg(long)]
    prefix: Option<String>,
    /// Override `status.interval_s` (seconds between status lines; 0 = none).
    #[arg(long)]
    status_interval: Option<f64>,
    /// Override `archive.data_dir` (run archive, evidence, VLM queue).
    #[arg(long, env = "VIGIL_DATA_DIR")]
    data_dir: Option<PathBuf>,
    /// Override `vlm.provider` (`none`, `ollama`, `openai`).
    #[arg(long)]
    vlm_provider: Option<String>,
    /// Override `vlm.url` (e.g. http://127.0.0.1:11434 for a local Ollama).
    #[arg(long)]
    vlm_url: Option<String>,
    /// Override `vlm.model`.
    #[arg(long)]
    vlm_model: Option<String>,
    /// Override `record.dir` (folder of the run logs).
    #[arg(long)]
    record_dir: Option<String>,
    /// Override `api.bind` (address:port of the HTTP API; `127.0.0.1:0` picks a free port).
    #[arg(long, env = "VIGIL_API_BIND")]
    api_bind: Option<String>,
    /// Override `api.token_file` (bearer token of the HTTP API).
    #[arg(long, env = "VIGIL_API_TOKEN_FILE")]
    api_token_file: Option<PathBuf>,
    /// Print the final status as JSON on stdout when stopping.
    #[arg(long)]
    final_status_json: bool,
}

fn main() -> anyhow::Result<()> {
    agent::logging::init();
    let args = Args::parse();
    let mut cfg = match &args.config {
        Some(path) => agent::config::AgentConfig::load(path)?,
        None => agent::config::AgentConfig::default(),
    };
    if let Some(p) = args.prefix {
        cfg.ipc.service_prefix = p;
    }
    if let Some(d) = args.data_dir {
        cfg.archive.data_dir = d;
    }
    if let Some(p) = args.vlm_provider {
        cfg.vlm.provider = serde_json::from_value(serde_json::Value::String(p.clone()))
            .with_context(|| format!("--vlm-provider {p:?}: none, ollama or openai"))?;
    }
    if let Some(u) = args.vlm_url {
        cfg.vlm.url = u;
    }
    if let Some(m) = args.vlm_model {
        cfg.vlm.model = m;
    }
    if let Some(s) = args.status_interval {
        cfg.status.interval_s = s;
    }
    if let Some(d) = args.record_dir {
        cfg.record.dir = d;
    }
    if let Some(b) = args.api_bind {
        cfg.api.bind = b;
    }
    if let Some(t) = args.api_token_file {
        cfg.api.token_file = Some(t);
    }
    cfg.validate().context("configuration")?;
    let summary = agent::mission::run(cfg, agent::mission::Shutdown::default(), |_| {})?;
    if args.final_status_json {
        println!("{}", serde_json::to_string(&summary.status)?);
    }
    Ok(())
}
