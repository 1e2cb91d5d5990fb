//! `vigil`: the operator CLI. One file per verb; failures exit non-zero with a clear message.
//! Every verb but `demo` and `logs check|recover` talks to the agent's HTTP API ([`http`]).

mod cli;
mod clusters;
mod demo;
mod evidence;
mod http;
mod logs;
mod pull;
mod queries;
mod report;
mod run;
mod status;
mod term;

use clap::Parser;

fn main() {
    agent::logging::init();
    let args = cli::Cli::parse();
    let api = || http::Api::new(&args.url, args.token_file.as_deref(), args.timeout);
    let json = args.json;
    let result = match args.command {
        cli::Command::Status(a) => api().and_then(|c| status::run(&c, a, json)),
        cli::Command::Run(a) => api().and_then(|c| run::run(&c, a, json)),
        cli::Command::Queries(a) => api().and_then(|c| queries::run(&c, a, json)),
        cli::Command::Clusters(a) => api().and_then(|c| clusters::run(&c, a, json)),
        cli::Command::Evidence(a) => api().and_then(|c| evidence::run(&c, a, json)),
        cli::Command::Demo(a) => demo::run(a, json),
        cli::Command::Logs(a) => logs::run(api, a, json),
        cli::Command::Report(a) => report::run(a, json),
    };
    if let Err(e) = result {
        // Error chains carry the agent's messages and names: escaped like every other text.
        eprintln!("vigil: error: {}", term::esc(&format!("{e:#}")));
        std::process::exit(1);
    }
}
