//! Loopback VLM servers: for the VLM client and schedule tests (`agent/tests/vlm.rs`
//! includes this file) and behind the real agent in the multi-process tests.
//!
//! No model runs on the development machines or in CI, so the clients are tested against
//! these: HTTP/1.1 servers on 127.0.0.1 written with plain tokio TCP that speak the exact
//! Ollama `/api/chat` and OpenAI `/v1/chat/completions` request/response formats, record
//! every request (path, headers, JSON body, arrival time, what was answered), check the
//! request shape the way the real servers do (400 otherwise), answer from the composed image
//! ([`Reply::Compare`]: is the inside of the blue box on the right different from the same
//! place on the left?), and misbehave on a script: error statuses, slow answers, dropped or
//! hung connections, garbage, disappearing and coming back on the same port.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use base64::Engine as _;
use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Which wire format the server speaks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    /// Ollama's `POST /api/chat`.
    Ollama,
    /// OpenAI's `POST /v1/chat/completions`.
    OpenAi,
}

/// What the server does with one request.
#[derive(Debug, Clone)]
pub enum Reply {
    /// 200 with this text as the model's answer, wrapped in the protocol's response object.
    Answer(String),
    /// 200 answering from the image: its last byte before the end marker is `T` (true),
    /// `F` (false) or anything else (a prose answer with no boolean).
    ByImage,
    /// This status with this body.
    Status(u16, String),
    /// Sleep, then do the inner reply.
    Slow(Duration, Box<Reply>),
    /// Read the request and close the connection without answering.
    Close,
    /// 200 with this raw body (not the protocol's JSON).
    RawBody(String),
    /// 200 answering as a model would from the composed image (baseline left, current right,
    /// blue box on the right): `true` when the inside of the box differs from the same place
    /// on the left ([`compare_halves`]), in the paper's JSON; prose when there is no box.
    Compare,
    /// Read the request and keep the connection open without a byte of answer, until the
    /// server stops (a hung server or a half-open TCP connection).
    Hang,
}

/// One request as received.
#[derive(Debug, Clone)]
pub struct Recorded {
    /// HTTP method.
    pub method: String,
    /// Request target.
    pub path: String,
    /// Header names lower-cased.
    pub headers: Vec<(String, String)>,
    /// The JSON body (`Null` when it was not JSON).
    pub body: Value,
    /// Arrival time.
    pub at: Instant,
    /// Status code sent (0: none — closed, hung, or the server stopped first).
    pub status: u16,
    /// The boolean the answer carried ([`Reply::Compare`] only; `None` for prose or others).
    pub answer: Option<bool>,
    /// How long the server waited before answering ([`Reply::Slow`]): a client whose timeout
    /// is shorter never read the answer.
    pub delayed: Duration,
}

impl Recorded {
    /// A header's value (name lower-case).
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers.iter().find(|(n, _)| n == name).map(|(_, v)| v.as_str())
    }

    /// The JPEG bytes the request carried, decoded from base64 / the data URI.
    pub fn images(&self) -> Vec<Vec<u8>> {
        self.try_images().unwrap_or_default()
    }

    /// [`images`](Self::images), `None` when the body does not carry them as the protocol says.
    pub fn try_images(&self) -> Option<Vec<Vec<u8>>> {
        let b64 = base64::engine::general_purpose::STANDARD;
        let msg = &self.body["messages"][0];
        match &msg["content"] {
            Value::Array(parts) => parts
                .iter()
                .filter_map(|p| p["image_url"]["url"].as_str())
                .map(|u| b64.decode(u.strip_prefix("data:image/jpeg;base64,")?).ok())
                .collect(),
            _ => msg["images"].as_array()?.iter().map(|i| b64.decode(i.as_str()?).ok()).collect(),
        }
    }
}

struct Behaviour {
    script: VecDeque<Reply>,
    default: Reply,
}

/// A running loopback server; stops (closing every connection) when dropped.
pub struct Server {
    /// Where it listens.
    pub addr: SocketAddr,
    /// What it speaks.
    pub protocol: Protocol,
    requests: Arc<Mutex<Vec<Recorded>>>,
    behaviour: Arc<Mutex<Behaviour>>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Server {
    /// Starts on a free port, answering `default` after the script runs out.
    pub fn start(protocol: Protocol, script: Vec<Reply>, default: Reply) -> Server {
        Self::start_on(protocol, 0, script, default)
    }

    /// Starts on `port` (0 = any free one).
    pub fn start_on(protocol: Protocol, port: u16, script: Vec<Reply>, default: Reply) -> Server {
        let behaviour = Arc::new(Mutex::new(Behaviour { script: script.into(), default }));
        let requests = Arc::new(Mutex::new(Vec::new()));
        Self::spawn(protocol, port, requests, behaviour)
    }

    fn spawn(
        protocol: Protocol,
        port: u16,
        requests: Arc<Mutex<Vec<Recorded>>>,
        behaviour: Arc<Mutex<Behaviour>>,
    ) -> Server {
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel();
        let (addr_tx, addr_rx) = std::sync::mpsc::channel();
        let (req, beh) = (requests.clone(), behaviour.clone());
        let thread = std::thread::spawn(move || {
            let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
            rt.block_on(async move {
                let listener = tokio::net::TcpListener::bind(("127.0.0.1", port)).await.unwrap();
                addr_tx.send(listener.local_addr().unwrap()).unwrap();
                let accept = async {
                    loop {
                        let Ok((sock, _)) = listener.accept().await else { continue };
                        tokio::spawn(handle(sock, protocol, req.clone(), beh.clone()));
                    }
                };
                tokio::select! {
                    _ = accept => {}
                    _ = stop_rx => {}
                }
            });
            // Dropping the runtime cancels every connection task: the server is gone.
        });
        let addr = addr_rx.recv_timeout(Duration::from_secs(10)).expect("server address");
        Server { addr, protocol, requests, behaviour, stop: Some(stop_tx), thread: Some(thread) }
    }

    /// `http://127.0.0.1:<port>`.
    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    /// Every request received so far, in arrival order.
    pub fn requests(&self) -> Vec<Recorded> {
        self.requests.lock().unwrap().clone()
    }

    /// Requests received so far.
    pub fn request_count(&self) -> usize {
        self.requests.lock().unwrap().len()
    }

    /// Replies to the next requests, before the default (appended to what is left).
    pub fn script(&self, replies: Vec<Reply>) {
        self.behaviour.lock().unwrap().script.extend(replies);
    }

    /// The reply once the script has run out.
    pub fn set_default(&self, reply: Reply) {
        self.behaviour.lock().unwrap().default = reply;
    }

    /// Stops the server: the listener closes and open connections are dropped.
    pub fn stop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.thread.take() {
            t.join().unwrap();
        }
    }

    /// Starts again on the same port, keeping the record and the script.
    pub fn restart(&mut self) {
        self.stop();
        let again =
            Self::spawn(self.protocol, self.addr.port(), self.requests.clone(), self.behaviour.clone());
        *self = again;
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.stop();
    }
}

/// A free loopback port with nothing listening on it.
pub fn refused_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}

/// A fake composed JPEG: SOI, an id, the answer tag (`T`/`F`/other), EOI.
pub fn jpeg(id: u32, tag: u8) -> Vec<u8> {
    let mut v = vec![0xFF, 0xD8, 0xFF, 0xE0];
    v.extend_from_slice(&id.to_le_bytes());
    v.extend(std::iter::repeat_n(0x5A, 300));
    v.push(tag);
    v.extend_from_slice(&[0xFF, 0xD9]);
    v
}

/// Polls `f` every 10 ms until it returns `Some`, failing the test after `secs`.
pub fn wait_for<T>(secs: u64, what: &str, mut f: impl FnMut() -> Option<T>) -> T {
    let end = Instant::now() + Duration::from_secs(secs);
    loop {
        if let Some(t) = f() {
            return t;
        }
        assert!(Instant::now() < end, "timed out after {secs} s waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// Mean absolute difference (0..=255, grey levels) between the inside of the blue box on the
/// right half of a composed view and the same pixels of the left half, or `None` when the
/// right half has no blue box. The box's own pixels (and a margin for JPEG ringing) are left
/// out. Only the inside of the box is compared, as the prompt asks.
pub fn compare_halves(rgb: &[u8], width: u32, height: u32) -> Option<f64> {
    let (w, h) = (width as usize, height as usize);
    let half = w / 2;
    if half == 0 || rgb.len() < w * h * 3 {
        return None;
    }
    let px = |x: usize, y: usize| {
        let i = (y * w + x) * 3;
        (i32::from(rgb[i]), i32::from(rgb[i + 1]), i32::from(rgb[i + 2]))
    };
    let blue = |(r, g, b): (i32, i32, i32)| b >= 150 && r <= 110 && g <= 110 && b - r.max(g) >= 80;
    let (mut u0, mut v0, mut u1, mut v1) = (usize::MAX, usize::MAX, 0, 0);
    let mut n_blue = 0usize;
    for y in 0..h {
        for x in half..w {
            if blue(px(x, y)) {
                n_blue += 1;
                (u0, v0, u1, v1) = (u0.min(x), v0.min(y), u1.max(x), v1.max(y));
            }
        }
    }
    if n_blue < 8 {
        return None;
    }
    // Inside the 3-pixel border, with 2 pixels more against JPEG ringing.
    let m = 5;
    let (x0, x1, y0, y1) = (u0 + m, u1.saturating_sub(m), v0 + m, v1.saturating_sub(m));
    let (x0, x1, y0, y1) = if x0 < x1 && y0 < y1 { (x0, x1, y0, y1) } else { (u0, u1, v0, v1) };
    let grey = |(r, g, b): (i32, i32, i32)| f64::from(r * 299 + g * 587 + b * 114) / 1000.0;
    let (mut sum, mut n) = (0.0, 0usize);
    for y in y0..=y1 {
        for x in x0..=x1 {
            let right = px(x, y);
            if blue(right) {
                continue;
            }
            sum += (grey(right) - grey(px(x - half, y))).abs();
            n += 1;
        }
    }
    (n > 0).then(|| sum / n as f64)
}

/// Grey-level difference above which [`Reply::Compare`] answers "new object".
pub const COMPARE_THRESHOLD: f64 = 20.0;

/// The answer text and its boolean for [`Reply::Compare`].
fn compare_answer(rec: &Recorded) -> (String, Option<bool>) {
    let decoded =
        rec.try_images().and_then(|mut v| v.pop()).and_then(|jpeg| agent::codec::decode_jpeg(&jpeg).ok());
    let Some(rgb) = decoded else {
        return ("The image could not be read.".into(), None);
    };
    match compare_halves(&rgb, rgb.width(), rgb.height()) {
        // Answers as models do: the paper's Python-style JSON, sometimes in a code fence.
        Some(d) if d > COMPARE_THRESHOLD => ("```json\n{\"is_new_object\": true}\n```".into(), Some(true)),
        Some(_) => ("{'is_new_object': False}".into(), Some(false)),
        None => ("I cannot find a blue box in the right image.".into(), None),
    }
}

async fn handle(
    mut sock: tokio::net::TcpStream,
    protocol: Protocol,
    requests: Arc<Mutex<Vec<Recorded>>>,
    behaviour: Arc<Mutex<Behaviour>>,
) {
    let Some((method, path, headers, body)) = read_request(&mut sock).await else { return };
    let at = Instant::now();
    let json: Value = serde_json::from_slice(&body).unwrap_or(Value::Null);
    let rec =
        Recorded { method, path, headers, body: json, at, status: 0, answer: None, delayed: Duration::ZERO };
    let index = {
        let mut r = requests.lock().unwrap();
        r.push(rec.clone());
        r.len() - 1
    };
    let reply = {
        let mut b = behaviour.lock().unwrap();
        b.script.pop_front().unwrap_or_else(|| b.default.clone())
    };
    let mut reply = reply;
    let mut delayed = Duration::ZERO;
    while let Reply::Slow(d, inner) = reply {
        tokio::time::sleep(d).await;
        delayed += d;
        reply = *inner;
    }
    let mut answer = None;
    let (status, body) = match reply {
        Reply::Close => return,
        Reply::Hang => {
            // Until the server stops (its runtime drops this task).
            std::future::pending::<()>().await;
            return;
        }
        Reply::Status(s, b) => (s, b),
        Reply::RawBody(b) => (200, b),
        Reply::Answer(text) => respond(protocol, &rec).unwrap_or_else(|| (200, wrap(protocol, &rec, &text))),
        Reply::ByImage => respond(protocol, &rec).unwrap_or_else(|| {
            let img = rec.images().pop().unwrap_or_default();
            let tag = img.len().checked_sub(3).map(|i| img[i]).unwrap_or(0);
            let text = match tag {
                b'T' => "```json\n{\"is_new_object\": true}\n```".to_string(),
                b'F' => "{'is_new_object': False}".to_string(),
                _ => "I am not able to compare these images.".to_string(),
            };
            (200, wrap(protocol, &rec, &text))
        }),
        Reply::Compare => respond(protocol, &rec).unwrap_or_else(|| {
            let (text, a) = compare_answer(&rec);
            answer = a;
            (200, wrap(protocol, &rec, &text))
        }),
        Reply::Slow(..) => unreachable!(),
    };
    if let Some(r) = requests.lock().unwrap().get_mut(index) {
        r.status = status;
        r.answer = answer;
        r.delayed = delayed;
    }
    let reason = match status {
        200 => "OK",
        400 => "Bad Request",
        404 => "Not Found",
        429 => "Too Many Requests",
        500 => "Internal Server Error",
        502 => "Bad Gateway",
        503 => "Service Unavailable",
        _ => "Status",
    };
    let head = format!(
        "HTTP/1.1 {status} {reason}\r\nContent-Type: application/json; charset=utf-8\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    let _ = sock.write_all(head.as_bytes()).await;
    let _ = sock.write_all(body.as_bytes()).await;
    let _ = sock.shutdown().await;
}

/// The server's own check of the request shape, as a real server would refuse it: `Some` is
/// the error response.
fn respond(protocol: Protocol, rec: &Recorded) -> Option<(u16, String)> {
    let b = &rec.body;
    let bad = |m: &str| Some((400, json!({"error": m}).to_string()));
    if rec.method != "POST" {
        return Some((405, json!({"error": "method not allowed"}).to_string()));
    }
    let want_path = match protocol {
        Protocol::Ollama => "/api/chat",
        Protocol::OpenAi => "/v1/chat/completions",
    };
    if rec.path != want_path {
        return Some((404, "404 page not found".into()));
    }
    if !b["model"].is_string() {
        return bad("model is required");
    }
    let Some(msg) = b["messages"].get(0) else { return bad("messages is required") };
    match protocol {
        Protocol::Ollama => {
            if msg["role"] != "user" || !msg["content"].is_string() || !msg["images"].is_array() {
                return bad("invalid message");
            }
            if b["stream"] != json!(false) {
                return bad("this test server only answers stream=false");
            }
        }
        Protocol::OpenAi => {
            let parts = msg["content"].as_array();
            if msg["role"] != "user" || parts.is_none_or(|p| p.is_empty()) {
                return bad("invalid message");
            }
        }
    }
    let b64 = base64::engine::general_purpose::STANDARD;
    let images_ok = match protocol {
        Protocol::Ollama => msg["images"]
            .as_array()
            .into_iter()
            .flatten()
            .all(|i| i.as_str().is_some_and(|s| b64.decode(s).is_ok())),
        Protocol::OpenAi => {
            msg["content"].as_array().into_iter().flatten().filter(|p| p["type"] == "image_url").all(|p| {
                p["image_url"]["url"]
                    .as_str()
                    .and_then(|u| u.strip_prefix("data:image/jpeg;base64,"))
                    .is_some_and(|s| b64.decode(s).is_ok())
            })
        }
    };
    if !images_ok {
        return bad("invalid image data");
    }
    None
}

/// The protocol's response object around the answer text.
fn wrap(protocol: Protocol, rec: &Recorded, text: &str) -> String {
    let model = rec.body["model"].as_str().unwrap_or_default();
    match protocol {
        Protocol::Ollama => json!({
            "model": model,
            "created_at": "2026-12-13T04:00:00.000000Z",
            "message": {"role": "assistant", "content": text},
            "done_reason": "stop",
            "done": true,
            "total_duration": 1_000_000,
            "load_duration": 1000,
            "prompt_eval_count": 600,
            "prompt_eval_duration": 1000,
            "eval_count": 9,
            "eval_duration": 1000,
        }),
        Protocol::OpenAi => json!({
            "id": "chatcmpl-vigil-test",
            "object": "chat.completion",
            "created": 1_797_000_000,
            "model": model,
            "choices": [{"index": 0, "message": {"role": "assistant", "content": text}, "finish_reason": "stop"}],
            "usage": {"prompt_tokens": 600, "completion_tokens": 9, "total_tokens": 609},
        }),
    }
    .to_string()
}

async fn read_request(
    sock: &mut tokio::net::TcpStream,
) -> Option<(String, String, Vec<(String, String)>, Vec<u8>)> {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 8192];
    let head_end = loop {
        let n = sock.read(&mut chunk).await.ok()?;
        if n == 0 {
            return None;
        }
        buf.extend_from_slice(&chunk[..n]);
        if let Some(i) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            break i;
        }
        if buf.len() > 1 << 20 {
            return None;
        }
    };
    let head = String::from_utf8_lossy(&buf[..head_end]).to_string();
    let mut lines = head.split("\r\n");
    let mut first = lines.next()?.split(' ');
    let method = first.next()?.to_string();
    let path = first.next()?.to_string();
    let headers: Vec<(String, String)> = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(n, v)| (n.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    let len: usize =
        headers.iter().find(|(n, _)| n == "content-length").and_then(|(_, v)| v.parse().ok()).unwrap_or(0);
    let mut body = buf[head_end + 4..].to_vec();
    while body.len() < len {
        let n = sock.read(&mut chunk).await.ok()?;
        if n == 0 {
            return None;
        }
        body.extend_from_slice(&chunk[..n]);
    }
    Some((method, path, headers, body))
}
