//! `vigil status`: ask the agent for its counters.

use std::time::Duration;

use agent::client::ControlClient;
use agent::status::status_line;
use anyhow::Context;

use crate::cli::StatusArgs;

pub fn run(prefix: &str, args: StatusArgs) -> anyhow::Result<()> {
    let client = ControlClient::connect(prefix).context("connecting to the agent")?;
    let timeout = Duration::from_secs_f64(args.timeout.max(0.01));
    loop {
        let s = client.status(timeout)?;
        if args.json {
            println!("{}", serde_json::to_string_pretty(&s)?);
        } else {
            println!("agent {} on {} up {:.0}s", s.version, s.service_prefix, s.uptime_s);
            println!("  {}", status_line(&s));
            for b in &s.bounded {
                println!("  {:<26} {:>8} / {:<8} dropped {}", b.name, b.len, b.capacity, b.dropped);
            }
        }
        match args.watch {
            Some(every) if every > 0.0 => std::thread::sleep(Duration::from_secs_f64(every)),
            _ => return Ok(()),
        }
    }
}
