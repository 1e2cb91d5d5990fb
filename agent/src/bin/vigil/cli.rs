//! Command-line definition of `vigil`.

use std::path::PathBuf;

use clap::{ArgGroup, Args, Parser, Subcommand};

/// Vigil operator CLI: talks to the agent's HTTP API (status, mission control, clusters,
/// evidence, run logs) and runs the demo.
#[derive(Debug, Parser)]
#[command(version, about)]
pub struct Cli {
    /// The agent's API.
    #[arg(long, global = true, env = "VIGIL_URL", default_value = "http://127.0.0.1:7476")]
    pub url: String,
    /// File holding the API's bearer token.
    #[arg(long, global = true, env = "VIGIL_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    /// Seconds to wait for the agent (connect, each answer).
    #[arg(long, global = true, default_value_t = 10.0)]
    pub timeout: f64,
    /// Print JSON on stdout instead of text.
    #[arg(long, global = true)]
    pub json: bool,
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// Verbs.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Show the agent's status (`--watch`: a live view).
    Status(StatusArgs),
    /// Start or stop a run.
    Run(RunArgs),
    /// Set the active text queries.
    Queries(QueriesArgs),
    /// List the object hypotheses of the current or last run.
    Clusters(ClustersArgs),
    /// Download a cluster's evidence images.
    Evidence(EvidenceArgs),
    /// Run the demo: baseline and patrol of the synthetic office through the real processes,
    /// then the change filter's verdicts next to the ground truth.
    Demo(DemoArgs),
    /// Run logs (MCAP): list and pull from the agent; check or recover local files.
    Logs(LogsArgs),
    /// Build a self-contained HTML report of a run from its MCAP log.
    Report(ReportArgs),
}

/// `vigil report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// The run's MCAP log (a truncated one is read up to its damage).
    pub file: PathBuf,
    /// The HTML file to write.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Ground truth, for the ROC: `vigil demo`'s clusters.json, {"QUERY/CLUSTER_ID": true|false}, or a
    /// world's object table (`vigil-sensor truth`), labelled by the one rule of `agent::report::truth`.
    #[arg(long)]
    pub truth: Option<PathBuf>,
    /// Evidence images embedded, at most (changed clusters first).
    #[arg(long, default_value_t = 200)]
    pub max_images: usize,
    /// Evidence images embedded per changed or unverified cluster, at most.
    #[arg(long, default_value_t = 5)]
    pub max_images_per_cluster: usize,
    /// Evidence images embedded per unchanged cluster, at most.
    #[arg(long, default_value_t = 1)]
    pub max_images_per_unchanged: usize,
    /// MiB of embedded images, at most.
    #[arg(long, default_value_t = 24)]
    pub max_image_mib: u64,
    /// Unchanged clusters listed (the most likely to have changed first).
    #[arg(long, default_value_t = 50)]
    pub max_unchanged: usize,
}

/// `vigil clusters`.
#[derive(Debug, Args)]
pub struct ClustersArgs {
    /// Only clusters judged changed (same as `--verdict changed`).
    #[arg(long, conflicts_with = "verdict")]
    pub changed: bool,
    /// Only clusters with this verdict: candidate, changed, unchanged, unverified.
    #[arg(long)]
    pub verdict: Option<String>,
    /// Only clusters of this query.
    #[arg(long)]
    pub query: Option<String>,
    /// Only if the agent holds this run (name or id).
    #[arg(long)]
    pub run: Option<String>,
}

/// `vigil evidence ID -o DIR`.
#[derive(Debug, Args)]
pub struct EvidenceArgs {
    /// Cluster id as `vigil clusters` shows it (e.g. `small-items-12`).
    pub id: String,
    /// Folder to write the images into (created when missing).
    #[arg(short = 'o', long = "out")]
    pub out: PathBuf,
}

/// `vigil logs`.
#[derive(Debug, Args)]
pub struct LogsArgs {
    /// check or recover.
    #[command(subcommand)]
    pub action: LogsAction,
}

/// `vigil logs list|pull|check|recover`.
#[derive(Debug, Subcommand)]
pub enum LogsAction {
    /// List the agent's run logs.
    List,
    /// Download the agent's run logs: resumable (a `.part` file and HTTP Range), SHA-256
    /// verified, idempotent (a complete matching file is not downloaded again).
    Pull {
        /// Folder to write the logs into (created when missing).
        #[arg(long)]
        to: PathBuf,
        /// Only these logs (default: every finished log).
        #[arg(long = "name")]
        names: Vec<String>,
        /// Retries of a log after a cut connection (each resumes where the last stopped).
        #[arg(long, default_value_t = 3)]
        retries: u32,
    },
    /// Report a log's integrity: exits non-zero when it is truncated or damaged.
    Check {
        /// The MCAP file.
        file: PathBuf,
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
    /// Keep refreshing every N seconds (default 2): a live view; with `--json` one JSON
    /// document per line.
    #[arg(long, num_args = 0..=1, default_missing_value = "2")]
    pub watch: Option<f64>,
    /// Stop watching after this many refreshes (0 = until interrupted).
    #[arg(long, default_value_t = 0, requires = "watch")]
    pub count: u64,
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
    /// Start a baseline or a patrol run.
    #[command(group(ArgGroup::new("kind").required(true).args(["baseline", "patrol"])))]
    Start {
        /// A baseline ("cleared") run: the reference of later patrols.
        #[arg(long)]
        baseline: bool,
        /// A patrol compared with the site's baseline.
        #[arg(long)]
        patrol: bool,
        /// Site name.
        #[arg(long)]
        site: String,
        /// Text queries to set first (repeat: `--query trash --query "small items"`).
        #[arg(long = "query")]
        queries: Vec<String>,
        /// Baseline run to compare with (patrol; default: the site's latest).
        #[arg(long = "against", requires = "patrol")]
        against: Option<String>,
        /// The patrol's poses are not in the baseline's frame: relocalise and align it first.
        #[arg(long, requires = "patrol")]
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
