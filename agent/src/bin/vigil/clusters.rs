//! `vigil clusters [--changed] [--verdict V] [--query Q] [--run R]`: the object hypotheses of
//! the current or last run (`GET /v1/clusters`), largest first.

use agent::api::model::ClusterList;

use crate::cli::ClustersArgs;
use crate::http::{Api, segment};
use crate::term::{self, esc};

fn f(x: Option<f32>) -> String {
    x.map_or("-".into(), |v| format!("{v:.2}"))
}

pub fn run(api: &Api, args: ClustersArgs, json: bool) -> anyhow::Result<()> {
    let mut params = Vec::new();
    let verdict = if args.changed { Some("changed".to_owned()) } else { args.verdict };
    for (k, v) in [("verdict", verdict), ("query", args.query), ("run", args.run)] {
        if let Some(v) = v {
            params.push(format!("{k}={}", segment(&v)));
        }
    }
    let path = if params.is_empty() {
        "/v1/clusters".to_owned()
    } else {
        format!("/v1/clusters?{}", params.join("&"))
    };
    let list: ClusterList = api.get(&path)?;
    if json {
        println!("{}", term::json(&list, true)?);
        return Ok(());
    }
    match &list.run {
        Some(r) => {
            println!("{} clusters of run {} ({:?}, site {})", list.total, esc(&r.name), r.kind, esc(&r.site));
        }
        None => println!("{} clusters (no run yet)", list.total),
    }
    if list.clusters.is_empty() {
        return Ok(());
    }
    println!(
        "  {:<22} {:<16} {:>6} {:<10} {:>5} {:<9} {:>6} {:<9} centroid (m)",
        "id", "query", "voxels", "verdict", "lik.", "by", "pre", "prefilter"
    );
    for c in &list.clusters {
        println!(
            "  {:<22} {:<16} {:>6} {:<10} {:>5} {:<9} {:>6} {:<9} {:.2} {:.2} {:.2}",
            esc(&c.id),
            esc(&c.query),
            c.voxels,
            esc(&c.verdict),
            f(c.likelihood),
            esc(&c.decided_by),
            f(c.prefilter_score),
            esc(&c.prefilter),
            c.centroid_m[0],
            c.centroid_m[1],
            c.centroid_m[2]
        );
        if !c.reason.is_empty() {
            println!("  {:<22} why: {}", "", esc(&c.reason));
        }
    }
    Ok(())
}
