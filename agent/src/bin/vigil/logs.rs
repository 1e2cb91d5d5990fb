//! `vigil logs list` and `vigil logs pull --to DIR` (the agent's run logs over the API; pull in
//! [`crate::pull`]), `vigil logs check FILE` and `vigil logs recover FILE -o OUT` (integrity of
//! local run logs).

use anyhow::{Context, bail};

use agent::api::model::LogList;
use agent::record::logs::{self, CheckReport};

use crate::cli::{LogsAction, LogsArgs};
use crate::http::Api;
use crate::term::{self, esc};

fn print(r: &CheckReport) {
    println!(
        "  {} bytes, {} chunks, {} messages, {} schemas, {} channels, metadata {}",
        r.file_bytes,
        r.chunks,
        r.messages,
        r.schemas,
        r.channels,
        esc(&format!("{:?}", r.metadata))
    );
    if let Some((a, b)) = r.log_time_ns {
        println!(
            "  log time {:.3} s .. {:.3} s ({:.1} s)",
            a as f64 * 1e-9,
            b as f64 * 1e-9,
            (b - a) as f64 * 1e-9
        );
    }
    for (t, n) in &r.topics {
        println!("  {:<36} {n:>8}", esc(t));
    }
    println!("  readable bytes {} of {}", r.valid_bytes, r.file_bytes);
}

fn list(api: &Api, json: bool) -> anyhow::Result<()> {
    let l: LogList = api.get("/v1/logs")?;
    if json {
        println!("{}", term::json(&l, true)?);
        return Ok(());
    }
    println!("{} run logs on {}", l.logs.len(), api.base());
    for e in &l.logs {
        let state = if e.writing {
            "writing"
        } else if e.finished {
            "finished"
        } else {
            "unfinished (recoverable)"
        };
        println!("  {:<48} {:>14} bytes  {state}", esc(&e.name), e.bytes);
    }
    Ok(())
}

pub fn run(api: impl Fn() -> anyhow::Result<Api>, args: LogsArgs, json: bool) -> anyhow::Result<()> {
    match args.action {
        LogsAction::List => list(&api()?, json),
        LogsAction::Pull { to, names, retries } => crate::pull::run(&api()?, &to, &names, retries, json),
        LogsAction::Check { file } => {
            let r = logs::check(&file).with_context(|| format!("checking {}", file.display()))?;
            if json {
                println!("{}", term::json(&r, true)?);
            } else {
                println!("{}: {}", file.display(), if r.ok() { "ok" } else { "NOT OK" });
                print(&r);
                if let Some(p) = &r.problem {
                    println!("  problem: {}", esc(p));
                    println!("  recover with: vigil logs recover {} -o OUT.mcap", file.display());
                }
            }
            if !r.ok() {
                bail!("{}: {}", file.display(), r.problem.as_deref().unwrap_or("not finished"));
            }
            Ok(())
        }
        LogsAction::Recover { file, output } => {
            let r = logs::recover(&file, &output)
                .with_context(|| format!("recovering {} into {}", file.display(), output.display()))?;
            let out = logs::check(&output)?;
            if json {
                println!(
                    "{}",
                    term::json(
                        &serde_json::json!({
                            "input": file, "output": output, "messages": r.messages, "chunks": r.chunks,
                            "input_problem": r.problem, "output_check": out,
                        }),
                        true
                    )?
                );
            } else {
                println!(
                    "{}: {} messages in {} chunks recovered into {}",
                    file.display(),
                    r.messages,
                    r.chunks,
                    output.display()
                );
                if let Some(p) = &r.problem {
                    println!("  the input ended with: {}", esc(p));
                }
            }
            if !out.ok() || out.messages != r.messages {
                bail!("the recovered file does not check: {:?}", out.problem);
            }
            if !json {
                println!("  {} checks ok ({} messages)", output.display(), out.messages);
            }
            Ok(())
        }
    }
}
