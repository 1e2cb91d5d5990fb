//! `vigil run start --baseline|--patrol --site S [--query Q]...` and `vigil run stop`:
//! mission control (`POST /v1/runs`, `POST /v1/runs/current/stop`).

use agent::api::model::{CommandResult, Kind, StartRun};
use reqwest::Method;

use crate::cli::{RunAction, RunArgs};
use crate::http::Api;
use crate::term::{self, esc};

pub fn run(api: &Api, args: RunArgs, json: bool) -> anyhow::Result<()> {
    let r: CommandResult = match args.action {
        RunAction::Start { baseline, patrol: _, site, queries, against, unregistered } => {
            let kind = if baseline { Kind::Baseline } else { Kind::Patrol };
            let body = StartRun { kind, site, queries, baseline: against, unregistered };
            api.call(Method::POST, "/v1/runs", Some(&body))?
        }
        RunAction::Stop => api.call(Method::POST, "/v1/runs/current/stop", None::<&()>)?,
    };
    if json {
        println!("{}", term::json(&r, true)?);
        return Ok(());
    }
    println!("{}", esc(&r.message));
    if let Some(r) = r.run {
        println!(
            "run {} (id {}) site {} {:?}{} keyframes {}",
            esc(&r.name),
            r.run_id,
            esc(&r.site),
            r.kind,
            r.baseline.map_or(String::new(), |b| format!(" against {}", esc(&b))),
            r.keyframes
        );
    }
    Ok(())
}
