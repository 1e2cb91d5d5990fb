//! `vigil evidence ID -o DIR`: downloads a cluster's evidence images (baseline view left,
//! current view right, the cluster boxed) from `GET /v1/clusters/{id}`.

use agent::api::model::Cluster;
use anyhow::{Context, bail};
use reqwest::Method;

use crate::cli::EvidenceArgs;
use crate::http::{Api, segment};
use crate::term::{self, esc};

pub fn run(api: &Api, args: EvidenceArgs, json: bool) -> anyhow::Result<()> {
    let c: Cluster = api.get(&format!("/v1/clusters/{}", segment(&args.id)))?;
    let images = c.evidence.clone().unwrap_or_default();
    if images.is_empty() {
        bail!(
            "cluster {} has no evidence images (verdict {}, decided by {:?})",
            c.id,
            c.verdict,
            c.decided_by
        );
    }
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let mut written = Vec::new();
    for e in &images {
        let bytes = api.rt.block_on(async {
            let resp = api.send(api.request(Method::GET, &e.url)?).await?;
            anyhow::Ok(resp.bytes().await.context("reading the image")?)
        })?;
        // The name comes from the agent: keep only a plain file name.
        let name = std::path::Path::new(&e.name).file_name().context("bad image name")?;
        let path = args.out.join(name);
        std::fs::write(&path, &bytes).with_context(|| format!("writing {}", path.display()))?;
        written.push(serde_json::json!({ "name": e.name, "bytes": bytes.len(), "path": path }));
        if !json {
            println!("{} ({} bytes)", esc(&path.display().to_string()), bytes.len());
        }
    }
    if json {
        println!("{}", term::json(&serde_json::json!({ "cluster": c, "files": written }), true)?);
    }
    Ok(())
}
