//! Command-line definition of `vigil`.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};

/// Vigil operator CLI: status, mission control and the demo.
#[derive(Debug, Parser)]
#[command(version, about)]
pub struct Cli {
    /// Service prefix of the agent to talk to.
    #[arg(long, global = true, default_value = "vigil/default", env = "VIGIL_PREFIX")]
    pub prefix: String,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Verbs.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Show the agent's status.
    Status(StatusArgs),
    /// Start or stop a run.
    Run(RunArgs),
    /// Set the active text queries.
    Queries(QueriesArgs),
    /// Run the demo: baseline and patrol of the synthetic office through the real processes,
    /// then the change filter's verdicts next to the ground truth.
    Demo(DemoArgs),
    /// Check or recover run logs (MCAP).
    Logs(LogsArgs),
}

/// `vigil logs`.
#[derive(Debug, Args)]
pub struct LogsArgs {
    /// check or recover.
    #[command(subcommand)]
    pub action: LogsAction,
}

/// `vigil logs check|recover`.
#[derive(Debug, Subcommand)]
pub enum LogsAction {
    /// Report a log's integrity: exits non-zero when it is truncated or damaged.
    Check {
        /// The MCAP file.
        file: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Rewrite the readable part of a truncated or damaged log into a finished file.
    Recover {
        /// The damaged MCAP file.
        file: PathBuf,
        /// The new file (must not exist).
        #[arg(short, long)]
        output: PathBuf,
    },
}

/// `vigil status`.
#[derive(Debug, Args)]
pub struct StatusArgs {
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
    /// Keep printing every N seconds.
    #[arg(long)]
    pub watch: Option<f64>,
    /// Seconds to wait for the answer.
    #[arg(long, default_value_t = 2.0)]
    pub timeout: f64,
}

/// Run kinds on the command line.
#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum Kind {
    /// A cleared patrol (reference).
    Baseline,
    /// A patrol compared with the baseline.
    Patrol,
}

/// `vigil run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// start or stop.
    #[command(subcommand)]
    pub action: RunAction,
}

/// `vigil run start|stop`.
#[derive(Debug, Subcommand)]
pub enum RunAction {
    /// Start a run.
    Start {
        /// baseline or patrol.
        #[arg(long, value_enum)]
        kind: Kind,
        /// Site name.
        #[arg(long)]
        site: String,
        /// Baseline run to compare with (patrol; default: the site's latest).
        #[arg(long)]
        baseline: Option<String>,
        /// The patrol's poses are not in the baseline's frame: relocalise and align it first.
        #[arg(long)]
        unregistered: bool,
    },
    /// Stop the active run.
    Stop,
}

/// `vigil queries`.
#[derive(Debug, Args)]
pub struct QueriesArgs {
    /// Query texts, e.g. "small items" "trash".
    #[arg(required = true)]
    pub texts: Vec<String>,
}

/// `vigil demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// Frames of each run the sensor publishes (0 = one whole patrol lap).
    #[arg(long, default_value_t = 0)]
    pub frames: u64,
    /// Sensor frame rate (the world renders faster than a camera; 50 keeps the demo short).
    #[arg(long, default_value_t = 50.0)]
    pub fps: f64,
    /// Output folder: evidence images, run archive, logs, the cluster table.
    #[arg(long, default_value = "vigil-demo")]
    pub out: PathBuf,
    /// Longest wait for the change filter's verdicts after the patrol, seconds.
    #[arg(long, default_value_t = 60)]
    pub verdict_timeout_s: u64,
    /// A VLM server (Ollama or OpenAI-compatible) to ask; without it the local scorer decides.
    #[arg(long)]
    pub vlm_url: Option<String>,
    /// The VLM's model name.
    #[arg(long)]
    pub vlm_model: Option<String>,
    /// The VLM server's API: `ollama` or `openai`.
    #[arg(long, default_value = "ollama")]
    pub vlm_provider: String,
    /// Folder holding vigil-agent, vigil-sensor and vigil-sim-detector (default: next to this
    /// program).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
}
