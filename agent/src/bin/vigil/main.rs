//! `vigil`: the operator CLI. One file per verb; failures exit non-zero with a clear message.

mod cli;
mod demo;
mod logs;
mod queries;
mod report;
mod run;
mod status;

use clap::Parser;

fn main() {
    agent::logging::init();
    let args = cli::Cli::parse();
    let result = match args.command {
        cli::Command::Status(a) => status::run(&args.prefix, a),
        cli::Command::Run(a) => run::run(&args.prefix, a),
        cli::Command::Queries(a) => queries::run(&args.prefix, a),
        cli::Command::Demo(a) => demo::run(a),
        cli::Command::Logs(a) => logs::run(a),
        cli::Command::Report(a) => report::run(a),
    };
    if let Err(e) = result {
        eprintln!("vigil: error: {e:#}");
        std::process::exit(1);
    }
}
