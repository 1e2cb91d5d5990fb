//! `vigil queries TEXT...`: replace the active query set (`PUT /v1/queries`).

use agent::api::model::{CommandResult, SetQueries};
use reqwest::Method;

use crate::cli::QueriesArgs;
use crate::http::Api;
use crate::term::{self, esc};

pub fn run(api: &Api, args: QueriesArgs, json: bool) -> anyhow::Result<()> {
    let r: CommandResult = api.call(Method::PUT, "/v1/queries", Some(&SetQueries { queries: args.texts }))?;
    if json {
        println!("{}", term::json(&r, true)?);
    } else {
        println!("{}", esc(&r.message));
    }
    Ok(())
}
