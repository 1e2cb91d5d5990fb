//! The evidence routes: the VLM evidence images of a cluster, found by listing the run's
//! evidence folder (names are matched against the listing, never joined blindly), listed and
//! served as JPEG.

use std::sync::atomic::Ordering;

use hyper::StatusCode;
use ipc_types::RunStatus;

use super::{MAX_EVIDENCE_BYTES, Resp, Shared, error, find_cluster, full};
use crate::api::files;
use crate::api::model::EvidenceEntry;

/// A sub-folder of `parent` named `name`, found in the listing (never joined blindly).
fn find_dir(parent: &std::path::Path, name: &str) -> Option<std::path::PathBuf> {
    std::fs::read_dir(parent).ok()?.flatten().find_map(|e| {
        let is_dir = e.file_type().ok()?.is_dir();
        (is_dir && files::safe_name(name) && e.file_name().to_str() == Some(name)).then(|| e.path())
    })
}

fn evidence_dir(s: &Shared, run: &RunStatus) -> Option<std::path::PathBuf> {
    let site = find_dir(&s.ctx.data_dir.join("sites"), &run.site)?;
    find_dir(&find_dir(&site, &run.name)?, "evidence")
}

fn evidence_files(s: &Shared, run: Option<&RunStatus>, id: &str) -> Vec<files::Listed> {
    run.and_then(|r| evidence_dir(s, r)).map_or_else(Vec::new, |d| files::list(&d, &format!("{id}-"), ".jpg"))
}

pub(super) async fn evidence_list(s: &Shared, id: &str) -> Result<Vec<EvidenceEntry>, Resp> {
    let (c, run) = find_cluster(s, id).await?;
    Ok(evidence_files(s, run.as_ref(), &c.id)
        .into_iter()
        .map(|l| EvidenceEntry {
            url: format!("/v1/clusters/{}/evidence/{}", c.id, l.name),
            name: l.name,
            bytes: l.bytes,
        })
        .collect())
}

pub(super) async fn evidence_image(s: &Shared, id: &str, name: &str) -> Resp {
    let (c, run) = match find_cluster(s, id).await {
        Ok(c) => c,
        Err(r) => return r,
    };
    let Some(l) = evidence_files(s, run.as_ref(), &c.id).into_iter().find(|l| l.name == name) else {
        return error(
            StatusCode::NOT_FOUND,
            "not_found",
            &format!("cluster {id} has no evidence image {name:?}"),
        );
    };
    if l.bytes > MAX_EVIDENCE_BYTES {
        return error(StatusCode::INTERNAL_SERVER_ERROR, "internal", "evidence image too large");
    }
    let path = l.path.clone();
    match tokio::task::spawn_blocking(move || std::fs::read(path)).await {
        Ok(Ok(bytes)) => {
            s.counters.file_bytes_served.fetch_add(bytes.len() as u64, Ordering::Relaxed);
            full(StatusCode::OK, "image/jpeg", bytes)
        }
        Ok(Err(e)) => error(StatusCode::INTERNAL_SERVER_ERROR, "internal", &format!("{name}: {e}")),
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, "internal", &e.to_string()),
    }
}
