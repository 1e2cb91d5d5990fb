//! The log routes: the run logs in the record folder, listed, and pulled whole or by byte
//! range with their SHA-256 (hashed once per unchanged file); a log still being written is
//! refused.

use bytes::Bytes;
use http_body_util::{BodyExt, Full};
use hyper::header::{self, HeaderValue};
use hyper::{Response, StatusCode};

use super::{Resp, Shared, error, json};
use crate::api::files::{self, Range};
use crate::api::model::{self, LogList};

async fn log_listing(s: &Shared) -> Vec<(model::LogEntry, files::Listed)> {
    let dir = s.ctx.record_dir.clone();
    let writing = s.ctx.record.as_ref().and_then(|w| w.current_file());
    tokio::task::spawn_blocking(move || files::log_entries(&dir, writing.as_deref()))
        .await
        .unwrap_or_default()
}

pub(super) async fn logs(s: &Shared) -> Resp {
    let logs = log_listing(s).await.into_iter().map(|(e, _)| e).collect();
    json(StatusCode::OK, &LogList { logs })
}

pub(super) async fn log_file(s: &Shared, name: &str, range: Option<&str>, head: bool) -> Resp {
    let Some((entry, listed)) = log_listing(s).await.into_iter().find(|(e, _)| e.name == name) else {
        return error(StatusCode::NOT_FOUND, "not_found", &format!("no log {name:?} (see GET /v1/logs)"));
    };
    if entry.writing {
        return error(
            StatusCode::CONFLICT,
            "still_writing",
            &format!("log {name} is still being written; pull it after the run stops"),
        );
    }
    let sha = match s.sha.get(&listed) {
        Some(h) => h,
        None => {
            let (path, cache, l) = (listed.path.clone(), s.sha.clone(), listed.clone());
            match tokio::task::spawn_blocking(move || {
                let h = files::sha256_file(&path)?;
                // Only a version that did not change while it was hashed is remembered.
                let now = files::list(path.parent().unwrap_or(&path), &l.name, "")
                    .into_iter()
                    .find(|x| x.name == l.name);
                if now.is_some_and(|n| n.bytes == l.bytes && n.mtime_ns == l.mtime_ns) {
                    cache.put(&l, h.clone());
                    Ok(Some(h))
                } else {
                    Ok::<_, std::io::Error>(None)
                }
            })
            .await
            {
                Ok(Ok(Some(h))) => h,
                Ok(Ok(None)) => {
                    return error(
                        StatusCode::SERVICE_UNAVAILABLE,
                        "changing",
                        "the file changed while hashed; retry",
                    );
                }
                Ok(Err(e)) => {
                    return error(StatusCode::INTERNAL_SERVER_ERROR, "internal", &format!("{name}: {e}"));
                }
                Err(e) => return error(StatusCode::INTERNAL_SERVER_ERROR, "internal", &e.to_string()),
            }
        }
    };
    let len = listed.bytes;
    let (status, start, count) = match files::parse_range(range, len) {
        Range::Full => (StatusCode::OK, 0, len),
        Range::Part { start, end } => (StatusCode::PARTIAL_CONTENT, start, end - start + 1),
        Range::Unsatisfiable => {
            let mut r =
                error(StatusCode::RANGE_NOT_SATISFIABLE, "range", &format!("the file has {len} bytes"));
            if let Ok(v) = HeaderValue::from_str(&format!("bytes */{len}")) {
                r.headers_mut().insert(header::CONTENT_RANGE, v);
            }
            return r;
        }
    };
    let body = if head || count == 0 {
        Full::new(Bytes::new()).map_err(|never| match never {}).boxed()
    } else {
        files::stream_file(listed.path.clone(), start, count, s.counters.file_bytes_served.clone()).boxed()
    };
    let mut r = Response::new(body);
    *r.status_mut() = status;
    let h = r.headers_mut();
    h.insert(header::CONTENT_TYPE, HeaderValue::from_static("application/octet-stream"));
    h.insert(header::ACCEPT_RANGES, HeaderValue::from_static("bytes"));
    h.insert(header::CONTENT_LENGTH, HeaderValue::from(count));
    if let Ok(v) = HeaderValue::from_str(&sha) {
        h.insert(model::SHA256_HEADER, v.clone());
        if let Ok(etag) = HeaderValue::from_str(&format!("\"{sha}\"")) {
            h.insert(header::ETAG, etag);
        }
    }
    if status == StatusCode::PARTIAL_CONTENT
        && let Ok(v) = HeaderValue::from_str(&format!("bytes {start}-{}/{len}", start + count - 1))
    {
        h.insert(header::CONTENT_RANGE, v);
    }
    r
}
