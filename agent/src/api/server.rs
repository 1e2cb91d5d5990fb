//! Accept loop: at most `api.max_connections` connections served at once (a permit is taken
//! before `accept`, so further clients wait in the kernel's backlog), HTTP/1.1 via hyper with
//! a header read timeout, until the stop signal.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use hyper::server::conn::http1;
use hyper::service::service_fn;
use hyper_util::rt::{TokioIo, TokioTimer};
use tracing::{debug, error};

use super::routes::{self, Shared};

pub(super) async fn serve(
    listener: std::net::TcpListener,
    shared: Arc<Shared>,
    mut stop: tokio::sync::oneshot::Receiver<()>,
) {
    let listener = match tokio::net::TcpListener::from_std(listener) {
        Ok(l) => l,
        Err(e) => {
            error!("HTTP API: cannot register the listener: {e}");
            return;
        }
    };
    let permits = Arc::new(tokio::sync::Semaphore::new(shared.cfg.max_connections));
    let header_timeout = Duration::from_secs_f64(shared.cfg.header_read_timeout_s);
    loop {
        let permit = tokio::select! {
            _ = &mut stop => break,
            p = permits.clone().acquire_owned() => match p {
                Ok(p) => p,
                Err(_) => break,
            },
        };
        let (stream, peer) = tokio::select! {
            _ = &mut stop => break,
            r = listener.accept() => match r {
                Ok(s) => s,
                Err(e) => {
                    // EMFILE and friends: back off instead of spinning.
                    debug!("HTTP API accept failed: {e}");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
        };
        let shared = shared.clone();
        tokio::spawn(async move {
            shared.counters.connections.fetch_add(1, Ordering::Relaxed);
            let svc_shared = shared.clone();
            let service = service_fn(move |req| {
                let s = svc_shared.clone();
                async move { Ok::<_, std::convert::Infallible>(routes::handle(&s, req).await) }
            });
            let conn = http1::Builder::new()
                .timer(TokioTimer::new())
                .header_read_timeout(header_timeout)
                .max_buf_size(64 * 1024)
                .serve_connection(TokioIo::new(stream), service);
            if let Err(e) = conn.await {
                debug!(%peer, "HTTP API connection ended: {e}");
            }
            shared.counters.connections.fetch_sub(1, Ordering::Relaxed);
            drop(permit);
        });
    }
}
