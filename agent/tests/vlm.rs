//! The VLM clients and schedule against loopback servers that speak the exact Ollama and
//! OpenAI wire formats (no model runs here; see `tests/src/vlm_server.rs`, shared with the
//! multi-process tests).
//!
//! Timing is only ever asserted as a lower bound (a rate limit can only make requests later
//! under load, never earlier) or with generous waits, so these tests do not flake on a busy
//! machine.
#![allow(clippy::unwrap_used, clippy::expect_used)]

// The loopback servers live with the multi-process harness (`tests::vlm_server`), which runs
// them behind the real agent; this crate cannot depend on `tests` (it depends on `agent`).
#[path = "../../tests/src/vlm_server.rs"]
mod vlm_support;

use std::path::PathBuf;
use std::time::{Duration, Instant};

use agent::vlm::{
    Admission, AnswerFormat, ClusterJob, ClusterResult, ClusterStatus, Mode, PAPER_PROMPT, Provider,
    Scheduler, SubmitError, VlmClient, VlmConfig, VlmError, answer_schema,
};
use serde_json::json;
use vlm_support::{Protocol, Reply, Server, jpeg, refused_port, wait_for};

fn config(provider: Provider, url: &str) -> VlmConfig {
    VlmConfig {
        provider,
        url: url.into(),
        model: "qwen2.5vl:7b".into(),
        timeout_s: 10.0,
        connect_timeout_s: 2.0,
        retries: 2,
        backoff_initial_s: 0.01,
        backoff_max_s: 0.05,
        max_concurrent: 1,
        ..VlmConfig::default()
    }
}

fn block_on<F: std::future::Future>(f: F) -> F::Output {
    tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap().block_on(f)
}

fn ask(client: &VlmClient, prompt: &str, image: &[u8]) -> agent::vlm::Reply {
    block_on(client.ask(prompt, image, None))
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vigil-vlm-test-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn job(run_id: u64, cluster_id: u64, priority: f64, views: Vec<Vec<u8>>) -> ClusterJob {
    ClusterJob {
        run_id,
        cluster_id,
        query: "chair".into(),
        priority,
        prompt: String::new(),
        views,
        context: None,
    }
}

/// The folder of a persisted job of query "chair".
fn job_folder(run_id: u64, cluster_id: u64) -> String {
    format!("{run_id}-{:08x}-{cluster_id}", agent::vlm::query_id("chair"))
}

/// Polls until `n` results have come out, failing after `secs`.
fn results(s: &Scheduler, n: usize, secs: u64) -> Vec<ClusterResult> {
    let mut got = Vec::new();
    wait_for(secs, &format!("{n} results"), || {
        got.extend(s.poll());
        (got.len() >= n).then_some(())
    });
    got.sort_by_key(|r| (r.run_id, r.cluster_id));
    got
}

// ---------------------------------------------------------------- clients, exact requests

#[test]
fn ollama_request_is_exactly_the_documented_format() {
    let server = Server::start(Protocol::Ollama, vec![], Reply::Answer("{\"is_new_object\": true}".into()));
    let mut c = config(Provider::Ollama, &server.url());
    c.keep_alive = "7m".into();
    let image = jpeg(1, b'T');
    let reply = ask(&VlmClient::new(&c).unwrap(), PAPER_PROMPT, &image);
    assert_eq!(reply.result.unwrap(), "{\"is_new_object\": true}");
    assert_eq!(reply.attempts, 1);

    let reqs = server.requests();
    assert_eq!(reqs.len(), 1);
    let r = &reqs[0];
    assert_eq!((r.method.as_str(), r.path.as_str()), ("POST", "/api/chat"));
    assert_eq!(r.header("content-type"), Some("application/json"));
    assert_eq!(r.header("authorization"), None);
    assert_eq!(r.images(), vec![image.clone()]);
    let b64 = r.body["messages"][0]["images"][0].clone();
    assert_eq!(
        r.body,
        json!({
            "model": "qwen2.5vl:7b",
            "messages": [{"role": "user", "content": PAPER_PROMPT, "images": [b64]}],
            "stream": false,
            "format": "json",
            "options": {"temperature": 0},
            "keep_alive": "7m",
        })
    );

    // The schema format sends the schema object itself.
    c.format = AnswerFormat::Schema;
    let reply = ask(&VlmClient::new(&c).unwrap(), "q", &image);
    assert!(reply.result.is_ok());
    assert_eq!(server.requests()[1].body["format"], answer_schema());
}

#[test]
fn openai_request_is_exactly_the_documented_format() {
    let server = Server::start(Protocol::OpenAi, vec![], Reply::Answer("{'is_new_object': False}".into()));
    let key_file = tmpdir("key");
    std::fs::create_dir_all(&key_file).unwrap();
    let key_file = key_file.join("api-key");
    std::fs::write(&key_file, "sk-vigil-test\n").unwrap();
    let mut c = config(Provider::Openai, &format!("{}/v1", server.url()));
    c.api_key_file = Some(key_file.clone());
    let image = jpeg(2, b'F');
    let reply = ask(&VlmClient::new(&c).unwrap(), PAPER_PROMPT, &image);
    assert_eq!(reply.result.unwrap(), "{'is_new_object': False}");

    let r = &server.requests()[0];
    assert_eq!((r.method.as_str(), r.path.as_str()), ("POST", "/v1/chat/completions"));
    assert_eq!(r.header("authorization"), Some("Bearer sk-vigil-test"));
    assert_eq!(r.images(), vec![image.clone()]);
    let url = r.body["messages"][0]["content"][1]["image_url"]["url"].clone();
    assert!(url.as_str().unwrap().starts_with("data:image/jpeg;base64,/9j/"), "JPEG magic in base64");
    assert_eq!(
        r.body,
        json!({
            "model": "qwen2.5vl:7b",
            "messages": [{"role": "user", "content": [
                {"type": "text", "text": PAPER_PROMPT},
                {"type": "image_url", "image_url": {"url": url}},
            ]}],
            "temperature": 0,
            "response_format": {"type": "json_object"},
        })
    );

    c.format = AnswerFormat::Schema;
    assert!(ask(&VlmClient::new(&c).unwrap(), "q", &image).result.is_ok());
    assert_eq!(
        server.requests()[1].body["response_format"],
        json!({"type": "json_schema", "json_schema": {"name": "change_answer", "schema": answer_schema(), "strict": true}})
    );
    let _ = std::fs::remove_file(key_file);
}

// ---------------------------------------------------------------- clients, failures

#[test]
fn connection_refused_is_retried_then_a_connect_error() {
    let c = config(Provider::Ollama, &format!("http://127.0.0.1:{}", refused_port()));
    let reply = ask(&VlmClient::new(&c).unwrap(), "q", &jpeg(1, b'T'));
    assert!(matches!(reply.result, Err(VlmError::Connect(_))), "{:?}", reply.result);
    assert_eq!(reply.attempts, 3);
}

#[test]
fn server_errors_are_retried_until_success() {
    for protocol in [Protocol::Ollama, Protocol::OpenAi] {
        let server = Server::start(
            protocol,
            vec![Reply::Status(503, "{\"error\":\"busy\"}".into()), Reply::Status(500, "oops".into())],
            Reply::Answer("True".into()),
        );
        let provider = if protocol == Protocol::Ollama { Provider::Ollama } else { Provider::Openai };
        let reply = ask(&VlmClient::new(&config(provider, &server.url())).unwrap(), "q", &jpeg(1, b'T'));
        assert_eq!(reply.result.unwrap(), "True");
        assert_eq!(reply.attempts, 3);
        assert_eq!(server.request_count(), 3);
    }
}

#[test]
fn too_many_requests_is_retried_and_client_errors_are_not() {
    let server = Server::start(
        Protocol::Ollama,
        vec![Reply::Status(429, "{\"error\":\"slow down\"}".into())],
        Reply::Answer("false".into()),
    );
    let client = VlmClient::new(&config(Provider::Ollama, &server.url())).unwrap();
    let reply = ask(&client, "q", &jpeg(1, b'T'));
    assert_eq!((reply.result.unwrap().as_str(), reply.attempts), ("false", 2));

    for status in [400, 401, 404] {
        let server =
            Server::start(Protocol::OpenAi, vec![], Reply::Status(status, "{\"error\":\"no\"}".into()));
        let client = VlmClient::new(&config(Provider::Openai, &server.url())).unwrap();
        let reply = ask(&client, "q", &jpeg(1, b'T'));
        assert!(matches!(reply.result, Err(VlmError::Status { status: s, .. }) if s == status));
        assert_eq!(reply.attempts, 1, "HTTP {status} is not retried");
        assert_eq!(server.request_count(), 1);
    }
}

#[test]
fn a_slow_server_times_out() {
    let server = Server::start(
        Protocol::Ollama,
        vec![],
        Reply::Slow(Duration::from_secs(5), Box::new(Reply::Answer("true".into()))),
    );
    let mut c = config(Provider::Ollama, &server.url());
    c.timeout_s = 0.3;
    c.retries = 1;
    let start = Instant::now();
    let reply = ask(&VlmClient::new(&c).unwrap(), "q", &jpeg(1, b'T'));
    assert!(matches!(reply.result, Err(VlmError::Timeout(_))), "{:?}", reply.result);
    assert_eq!(reply.attempts, 2);
    assert!(start.elapsed() >= Duration::from_millis(600));
}

#[test]
fn garbage_bodies_and_dropped_connections() {
    let server = Server::start(Protocol::OpenAi, vec![], Reply::RawBody("<html>proxy error</html>".into()));
    let reply = ask(&VlmClient::new(&config(Provider::Openai, &server.url())).unwrap(), "q", &jpeg(1, b'T'));
    assert!(matches!(reply.result, Err(VlmError::BadResponse(_))));
    assert_eq!(reply.attempts, 1);

    let server = Server::start(Protocol::Ollama, vec![], Reply::RawBody("{\"message\": {}}".into()));
    let reply = ask(&VlmClient::new(&config(Provider::Ollama, &server.url())).unwrap(), "q", &jpeg(1, b'T'));
    assert!(matches!(reply.result, Err(VlmError::BadResponse(_))));

    // A connection closed without an answer is a transport failure, retried.
    let server = Server::start(Protocol::Ollama, vec![Reply::Close], Reply::Answer("yes".into()));
    let reply = ask(&VlmClient::new(&config(Provider::Ollama, &server.url())).unwrap(), "q", &jpeg(1, b'T'));
    assert_eq!((reply.result.unwrap().as_str(), reply.attempts), ("yes", 2));
}

#[test]
fn plain_http_to_a_remote_host_is_refused() {
    let c = config(Provider::Openai, "http://192.0.2.10:8000");
    assert!(matches!(VlmClient::new(&c), Err(VlmError::Config(_))));
}

// ---------------------------------------------------------------- schedule

#[test]
fn schedule_asks_every_view_and_records_the_exchanges() {
    let server = Server::start(Protocol::Ollama, vec![], Reply::ByImage);
    let s = Scheduler::new(&config(Provider::Ollama, &server.url())).unwrap();
    let views = vec![jpeg(1, b'T'), jpeg(2, b'?'), jpeg(3, b'F')];
    assert_eq!(s.submit(job(7, 42, 1.0, views.clone())), Ok(Admission::Queued));
    let r = results(&s, 1, 30).remove(0);
    assert_eq!(
        (r.run_id, r.cluster_id, r.query.as_str(), r.status),
        (7, 42, "chair", ClusterStatus::Completed)
    );
    assert_eq!(r.answers, vec![Some(true), None, Some(false)]);
    assert_eq!(r.likelihood(), Some(0.5));
    assert_eq!(r.exchanges.len(), 3);
    let garbage = &r.exchanges[1];
    assert_eq!(garbage.raw_answer.as_deref(), Some("I am not able to compare these images."));
    assert!(garbage.error.as_deref().unwrap().contains("unparseable"));
    for (i, e) in r.exchanges.iter().enumerate() {
        assert_eq!(e.view, i);
        assert_eq!(e.prompt, PAPER_PROMPT);
        assert_eq!(e.model, "qwen2.5vl:7b");
        assert_eq!(e.url, format!("{}/api/chat", server.url()));
        assert_eq!(e.attempts, 1);
    }
    let mut sent: Vec<Vec<u8>> = server.requests().iter().flat_map(|r| r.images()).collect();
    sent.sort();
    let mut want = views;
    want.sort();
    assert_eq!(sent, want, "every view sent once, bytes intact");
    let st = s.stats();
    assert_eq!((st.sent, st.answered, st.unparseable, st.failed, st.queue_depth), (3, 2, 1, 0, 0));
    assert!(st.server_reachable && st.last_latency_ms.is_some() && st.median_latency_ms.is_some());
}

#[test]
fn schedule_records_timeouts_and_errors_as_unanswered_views() {
    let server = Server::start(
        Protocol::OpenAi,
        vec![
            Reply::Slow(Duration::from_secs(5), Box::new(Reply::Answer("true".into()))),
            Reply::Status(400, "{\"error\":{\"message\":\"bad image\"}}".into()),
        ],
        Reply::Answer("{\"is_new_object\": true}".into()),
    );
    let mut c = config(Provider::Openai, &server.url());
    c.timeout_s = 0.3;
    c.retries = 0;
    let s = Scheduler::new(&c).unwrap();
    s.submit(job(1, 1, 1.0, vec![jpeg(1, b'T'), jpeg(2, b'T'), jpeg(3, b'T')])).unwrap();
    let r = results(&s, 1, 30).remove(0);
    assert_eq!(r.answers, vec![None, None, Some(true)]);
    assert!(r.exchanges[0].error.as_deref().unwrap().contains("timed out"));
    assert!(r.exchanges[1].error.as_deref().unwrap().contains("HTTP 400"));
    let st = s.stats();
    assert_eq!((st.failed, st.answered), (2, 1));
}

#[test]
fn a_server_that_disappears_mid_run_gets_the_jobs_when_it_returns() {
    let mut server = Server::start(Protocol::Ollama, vec![], Reply::ByImage);
    let mut c = config(Provider::Ollama, &server.url());
    c.retries = 1;
    c.backoff_max_s = 0.2;
    let s = Scheduler::new(&c).unwrap();
    s.submit(job(1, 1, 1.0, vec![jpeg(1, b'T'), jpeg(2, b'T')])).unwrap();
    assert_eq!(results(&s, 1, 30)[0].answers, vec![Some(true); 2]);

    server.stop();
    s.submit(job(1, 2, 1.0, vec![jpeg(3, b'F'), jpeg(4, b'F'), jpeg(5, b'T')])).unwrap();
    wait_for(30, "the server to be marked unreachable", || (!s.stats().server_reachable).then_some(()));
    wait_for(30, "a few failed probes", || (s.stats().unavailable >= 3).then_some(()));
    assert!(s.poll().is_empty(), "the job is kept, not failed");
    let st = s.stats();
    assert_eq!((st.queue_depth, st.failed), (1, 0));

    server.restart();
    let r = results(&s, 1, 30).remove(0);
    assert_eq!((r.cluster_id, r.status), (2, ClusterStatus::Completed));
    assert_eq!(r.answers, vec![Some(false), Some(false), Some(true)]);
    assert!(s.stats().server_reachable);
}

#[test]
fn pending_jobs_survive_a_scheduler_restart() {
    let dir = tmpdir("persist");
    let port = refused_port();
    let mut c = config(Provider::Openai, &format!("http://127.0.0.1:{port}"));
    c.persist_dir = Some(dir.clone());
    c.retries = 0;
    c.backoff_max_s = 0.2;
    let a = vec![jpeg(10, b'T'), jpeg(11, b'F')];
    let b = vec![jpeg(12, b'T')];
    {
        let s = Scheduler::new(&c).unwrap();
        s.submit(job(3, 1, 2.0, a.clone())).unwrap();
        s.submit(job(3, 2, 1.0, b.clone())).unwrap();
        wait_for(30, "the server to be found unreachable", || (s.stats().unavailable >= 2).then_some(()));
        assert!(s.poll().is_empty());
        // Dropped with both jobs pending.
    }
    for (cluster, file) in
        [(1, "job.json"), (1, "view-0.jpg"), (1, "view-1.jpg"), (2, "job.json"), (2, "view-0.jpg")]
    {
        let path = dir.join(job_folder(3, cluster)).join(file);
        assert!(path.is_file(), "{} on disk", path.display());
    }
    assert_eq!(std::fs::read(dir.join(job_folder(3, 1)).join("view-1.jpg")).unwrap(), a[1]);

    let server = Server::start_on(Protocol::OpenAi, port, vec![], Reply::ByImage);
    let s = Scheduler::new(&c).unwrap();
    assert_eq!(s.stats().reloaded, 2);
    let r = results(&s, 2, 30);
    assert_eq!(
        (r[0].cluster_id, r[0].status, r[0].answers.clone()),
        (1, ClusterStatus::Completed, vec![Some(true), Some(false)])
    );
    assert_eq!((r[1].cluster_id, r[1].answers.clone()), (2, vec![Some(true)]));
    let mut sent: Vec<Vec<u8>> = server.requests().iter().flat_map(|r| r.images()).collect();
    sent.sort();
    let mut want = [a, b].concat();
    want.sort();
    assert_eq!(sent, want);
    wait_for(10, "the job folders to be removed", || {
        (std::fs::read_dir(&dir).unwrap().count() == 0).then_some(())
    });
    drop(s);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn views_answered_before_a_restart_are_not_asked_again() {
    let dir = tmpdir("partial");
    // The first server answers one view, then drops every connection: the server is away.
    let first =
        Server::start(Protocol::Ollama, vec![Reply::Answer("{'is_new_object': True}".into())], Reply::Close);
    let mut c = config(Provider::Ollama, &first.url());
    c.persist_dir = Some(dir.clone());
    c.retries = 0;
    c.backoff_max_s = 0.2;
    {
        let s = Scheduler::new(&c).unwrap();
        s.submit(job(5, 1, 1.0, vec![jpeg(1, b'F'), jpeg(2, b'F')])).unwrap();
        wait_for(30, "the second view to find the server away", || {
            (s.stats().unavailable >= 1).then_some(())
        });
        assert_eq!(s.stats().answered, 1);
    }
    let meta: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join(job_folder(5, 1)).join("job.json")).unwrap()).unwrap();
    assert_eq!(meta["outcomes"][0]["answer"], json!(true));
    assert!(meta["outcomes"][1].is_null());
    drop(first);

    let second = Server::start(Protocol::Ollama, vec![], Reply::ByImage);
    c.url = second.url();
    let s = Scheduler::new(&c).unwrap();
    let r = results(&s, 1, 30).remove(0);
    assert_eq!(r.answers, vec![Some(true), Some(false)], "view 0 from before the restart, view 1 after");
    assert_eq!(second.requests().iter().flat_map(|r| r.images()).collect::<Vec<_>>(), vec![jpeg(2, b'F')]);
    drop(s);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_queue_bound_evicts_the_lowest_priority_and_refuses_lower_ones() {
    let server = Server::start(Protocol::Ollama, vec![], Reply::ByImage);
    let mut c = config(Provider::Ollama, &server.url());
    c.mode = Mode::EndOfRun;
    c.queue_capacity = 2;
    let s = Scheduler::new(&c).unwrap();
    assert_eq!(s.submit(job(1, 1, 1.0, vec![jpeg(1, b'T')])), Ok(Admission::Queued));
    assert_eq!(s.submit(job(1, 2, 3.0, vec![jpeg(2, b'T')])), Ok(Admission::Queued));
    // A newer assessment of cluster 2 (new evidence) replaces its held job.
    assert_eq!(s.submit(job(1, 2, 9.0, vec![jpeg(5, b'F')])), Ok(Admission::Replaced));
    let evicted = agent::vlm::JobKey::new(1, "chair", 1);
    assert_eq!(s.submit(job(1, 3, 2.0, vec![jpeg(3, b'F')])), Ok(Admission::QueuedEvicting(evicted)));
    assert_eq!(
        s.submit(job(1, 4, 0.5, vec![jpeg(4, b'T')])),
        Err(SubmitError::QueueFull { run_id: 1, cluster_id: 4, capacity: 2 })
    );
    let out = s.poll();
    assert_eq!(out.len(), 1);
    assert_eq!(
        (out[0].cluster_id, out[0].status, out[0].answers.clone()),
        (1, ClusterStatus::Evicted, vec![None])
    );
    assert!(out[0].exchanges.is_empty());
    let st = s.stats();
    assert_eq!((st.queue_depth, st.held_back, st.evicted, st.refused, st.replaced), (2, 2, 1, 1, 1));

    // Nothing is sent before the end of the run; then the higher priority goes first.
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(server.request_count(), 0);
    s.release();
    let r = results(&s, 2, 30);
    assert_eq!((r[0].cluster_id, r[0].answers.clone()), (2, vec![Some(false)]), "the replacing views");
    assert_eq!((r[1].cluster_id, r[1].answers.clone()), (3, vec![Some(false)]));
    let order: Vec<Vec<u8>> = server.requests().iter().flat_map(|r| r.images()).collect();
    assert_eq!(order, vec![jpeg(5, b'F'), jpeg(3, b'F')]);
}

#[test]
fn clusters_of_two_queries_with_the_same_id_are_two_jobs() {
    // Cluster ids are unique per query only: "chair" #4 and "lamp" #4 are different clusters.
    let server = Server::start(Protocol::OpenAi, vec![], Reply::ByImage);
    let s = Scheduler::new(&config(Provider::Openai, &server.url())).unwrap();
    let lamp = ClusterJob { query: "lamp".into(), ..job(1, 4, 1.0, vec![jpeg(2, b'F')]) };
    assert_eq!(s.submit(job(1, 4, 1.0, vec![jpeg(1, b'T')])), Ok(Admission::Queued));
    assert_eq!(s.submit(lamp), Ok(Admission::Queued));
    let mut r = results(&s, 2, 30);
    r.sort_by(|a, b| a.query.cmp(&b.query));
    let got: Vec<_> = r.iter().map(|r| (r.query.as_str(), r.cluster_id, r.answers.clone())).collect();
    assert_eq!(got, [("chair", 4, vec![Some(true)]), ("lamp", 4, vec![Some(false)])]);
}

#[test]
fn the_rate_limit_spaces_requests() {
    let server = Server::start(Protocol::Ollama, vec![], Reply::ByImage);
    let mut c = config(Provider::Ollama, &server.url());
    c.requests_per_minute = 150; // one every 0.4 s
    c.max_concurrent = 4;
    let s = Scheduler::new(&c).unwrap();
    s.submit(job(1, 1, 1.0, (0..5).map(|i| jpeg(i, b'T')).collect())).unwrap();
    let r = results(&s, 1, 60).remove(0);
    assert_eq!(r.answers, vec![Some(true); 5]);
    let times: Vec<Instant> = server.requests().iter().map(|r| r.at).collect();
    assert_eq!(times.len(), 5);
    for pair in times.windows(2) {
        // A lower bound only: load can delay requests, never bring them forward. 0.35 s
        // leaves room for the difference between send and arrival times.
        assert!(pair[1].duration_since(pair[0]) >= Duration::from_millis(350), "{:?}", pair[1] - pair[0]);
    }
}

#[test]
fn interval_mode_releases_on_ticks_and_end_of_run_on_release() {
    let server = Server::start(Protocol::Ollama, vec![], Reply::ByImage);
    let mut c = config(Provider::Ollama, &server.url());
    c.mode = Mode::Interval;
    c.interval_s = 1.0;
    let started = Instant::now();
    let s = Scheduler::new(&c).unwrap();
    s.submit(job(1, 1, 1.0, vec![jpeg(1, b'T')])).unwrap();
    assert_eq!(results(&s, 1, 30)[0].answers, vec![Some(true)]);
    let first = server.requests()[0].at;
    assert!(first.duration_since(started) >= Duration::from_millis(950), "held until the first tick");
    drop(s);

    let mut c = config(Provider::Ollama, &server.url());
    c.mode = Mode::EndOfRun;
    let s = Scheduler::new(&c).unwrap();
    s.submit(job(2, 1, 1.0, vec![jpeg(2, b'F')])).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(server.request_count(), 1, "held until release");
    assert_eq!(s.stats().held_back, 1);
    s.release();
    assert_eq!(results(&s, 1, 30)[0].answers, vec![Some(false)]);

    // Closing hands back what was never released, so no cluster goes unreported.
    s.submit(job(2, 2, 1.0, vec![jpeg(3, b'T'), jpeg(4, b'T')])).unwrap();
    let left = s.close();
    assert_eq!(left.len(), 1);
    assert_eq!(
        (left[0].cluster_id, left[0].status, left[0].answers.clone()),
        (2, ClusterStatus::Unfinished, vec![None, None])
    );
}

#[test]
fn invalid_jobs_are_refused() {
    let server = Server::start(Protocol::Ollama, vec![], Reply::ByImage);
    let s = Scheduler::new(&config(Provider::Ollama, &server.url())).unwrap();
    assert!(matches!(s.submit(job(1, 1, 1.0, vec![])), Err(SubmitError::Invalid(_))));
    assert!(matches!(s.submit(job(1, 1, f64::NAN, vec![jpeg(1, b'T')])), Err(SubmitError::Invalid(_))));
    assert!(matches!(s.submit(job(1, 1, 1.0, vec![vec![]])), Err(SubmitError::Invalid(_))));
    assert!(matches!(Scheduler::new(&VlmConfig::default()), Err(VlmError::Disabled)));
}
