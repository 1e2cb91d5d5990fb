//! `vigil-bench`: benchmark programs that print their figures side by side with the reference
//! they are measured against, in the same run (human table, or one JSON object with `--json`).
//!
//! One subcommand per benchmark, each in its own module with a `run(args)` entry point:
//! `ipc` (iceoryx2 shared memory against a Unix domain socket), `render` (the synthetic
//! world's frame time against the simple source's), `fusion` (per-keyframe fusion against
//! Open3D's batch recompute), `change` (the paper's change-filter evaluation), `footprint`
//! (the agent's memory, CPU and disk over patrols of the real processes), `record` (the run
//! log's cost against not recording), `registration` (relocalisation against OpenCV). Hidden
//! subcommands are the helper roles
//! a benchmark spawns as separate processes (e.g. `ipc-receiver`).

mod change;
mod clock;
mod footprint;
mod fusion;
mod host;
mod ipc;
mod pyref;
mod record;
mod registration;
mod render;
mod sched;
mod stats;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Vigil benchmarks.
#[derive(Debug, Parser)]
#[command(
    name = "vigil-bench",
    version,
    about = "Vigil benchmarks: figures printed side by side with their reference, in the same run"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The paper's evaluation on the synthetic world: Table 1, ROC/AUC, best HM, specificity at
    /// sensitivity 0.9/1.0, VLM calls saved by the geometric prefilter (local scorer, no VLM).
    Change(change::ChangeArgs),
    /// The agent's memory (RSS), CPU and disk (run log, archive) over a baseline and a patrol
    /// of each environment with the real processes at 30 fps; `--minutes N` soaks the office.
    Footprint(footprint::FootprintArgs),
    /// Per-keyframe fusion update (back-projection, voxel maps, incremental DBSCAN) as the
    /// maps grow, against Open3D's batch voxel_down_sample + cluster_dbscan, and their agreement.
    Fusion(fusion::FusionArgs),
    /// Publish→receive latency of one frame-sized message: iceoryx2 publish-subscribe
    /// (zero-copy shared memory) against a Unix domain stream socket, between two processes.
    Ipc(ipc::IpcArgs),
    /// Receiver role of `ipc`, spawned by it as a separate process (not for direct use).
    #[command(name = "ipc-receiver", hide = true)]
    IpcReceiver(ipc::ReceiverArgs),
    /// What recording costs: the delay the hooks add per frame, the recorder thread's CPU per
    /// frame, bytes per minute per channel, against the same pipeline not recording.
    Record(record::RecordArgs),
    /// Relocalising a change run's keyframes into the baseline's frame (ORB, vocabulary tree,
    /// PnP) per environment and mode, against OpenCV's naive pipeline, and run alignment.
    Registration(registration::RegistrationArgs),
    /// Frame time of the synthetic world (colour + depth + ids) per environment at 640×480,
    /// against the simple source's room in the same run.
    Render(render::RenderArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Change(args) => change::run(&args),
        Command::Footprint(args) => footprint::run(&args),
        Command::Fusion(args) => fusion::run(&args),
        Command::Ipc(args) => ipc::run(&args),
        Command::IpcReceiver(args) => ipc::run_receiver(&args),
        Command::Record(args) => record::run(&args),
        Command::Registration(args) => registration::run(&args),
        Command::Render(args) => render::run(&args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("vigil-bench: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
