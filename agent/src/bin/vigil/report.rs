//! `vigil report RUN.mcap -o report.html [--truth FILE]`: the run's self-contained HTML report
//! (see `agent::report`).

use anyhow::Context;

use agent::report::{self, ReportOptions, Truth};

use crate::cli::ReportArgs;
use crate::term::{self, esc};

pub fn run(args: ReportArgs, json: bool) -> anyhow::Result<()> {
    let truth = match &args.truth {
        Some(p) => Some(Truth::load(p).context("reading the ground truth")?),
        None => None,
    };
    let opts = ReportOptions {
        max_images: args.max_images,
        max_images_per_cluster: args.max_images_per_cluster,
        max_images_per_unchanged: args.max_images_per_unchanged,
        max_image_bytes: args.max_image_mib.saturating_mul(1024 * 1024),
        max_unchanged: args.max_unchanged,
        ..ReportOptions::default()
    };
    let (log, page) = report::build(&args.file, &args.output, truth.as_ref(), &opts)
        .with_context(|| format!("report of {}", args.file.display()))?;
    if json {
        let summary = serde_json::json!({
            "output": args.output, "bytes": page.html.len(), "log_ok": log.check.ok(),
            "log_problem": log.check.problem, "clusters": log.clusters.len(), "page": page,
            "verdicts": log.clusters.values().collect::<Vec<_>>(),
        });
        println!("{}", term::json(&summary, true)?);
        return Ok(());
    }
    println!("{} -> {} ({} bytes)", args.file.display(), args.output.display(), page.html.len());
    if let Some(p) = &log.check.problem {
        println!("  the log is not finished: {}; reported up to there", esc(p));
    }
    for (q, n) in &page.counts {
        println!(
            "  {:<20} changed {:>3}  unchanged {:>3}  unverified {:>3}  undecided {:>3}",
            esc(q),
            n[0],
            n[1],
            n[2],
            n[3]
        );
    }
    println!("  images embedded {}, left out {}", page.images_embedded, page.images_omitted);
    if let Some(r) = &page.roc {
        println!(
            "  ROC over {} clusters: AUC {:.3}, best HM {:.3} at likelihood >= {:.2}",
            r.positives + r.negatives,
            r.auc,
            r.best_hm,
            r.best.threshold
        );
    } else if let Some((n, orphans)) = page.truth {
        println!(
            "  ground truth: {n} clusters labelled, {orphans} labels name no cluster; no ROC (needs both classes)"
        );
    }
    Ok(())
}
