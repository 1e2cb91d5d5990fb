//! `vigil queries TEXT...`: replace the active query set (`PUT /v1/queries`).

use agent::api::model::{CommandResult, SetQueries};
use reqwest::Method;

use crate::cli::QueriesArgs;
use crate::http::Api;

pub fn run(api: &Api, args: QueriesArgs, json: bool) -> anyhow::Result<()> {
    let r: CommandResult = api.call(Method::PUT, "/v1/queries", Some(&SetQueries { queries: args.texts }))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!("{}", r.message);
    }
    Ok(())
}
