//! The CLI's HTTP client of the agent API: base URL, bearer token, timeouts, and errors that
//! say what to do (agent down, bad token → 401, not found → 404).

use std::path::Path;
use std::time::Duration;

use agent::api::model::ApiErrorBody;
use anyhow::{Context, anyhow, bail};
use reqwest::{Method, StatusCode};
use serde::Serialize;
use serde::de::DeserializeOwned;

/// A connection to one agent's API.
pub struct Api {
    base: reqwest::Url,
    token: Option<String>,
    http: reqwest::Client,
    timeout: Duration,
    /// The CLI is synchronous; requests run on this runtime.
    pub rt: tokio::runtime::Runtime,
}

/// Encodes one path segment (cluster ids and log names are plain, but input is input).
pub fn segment(s: &str) -> String {
    s.bytes()
        .map(|b| {
            if b.is_ascii_alphanumeric() || b"-_.~".contains(&b) {
                (b as char).to_string()
            } else {
                format!("%{b:02X}")
            }
        })
        .collect()
}

impl Api {
    /// Client for `url` with the token from `token_file` (if any).
    pub fn new(url: &str, token_file: Option<&Path>, timeout_s: f64) -> anyhow::Result<Self> {
        let base = reqwest::Url::parse(url).with_context(|| format!("--url {url:?} is not a URL"))?;
        if !matches!(base.scheme(), "http" | "https") {
            bail!("--url {url:?}: http:// or https:// expected");
        }
        let token = match token_file {
            Some(p) => {
                let t = std::fs::read_to_string(p)
                    .with_context(|| format!("reading the token file {}", p.display()))?;
                let t = t.trim().to_owned();
                if t.is_empty() {
                    bail!("the token file {} is empty", p.display());
                }
                Some(t)
            }
            None => None,
        };
        // reqwest is built without a bundled TLS provider (see the workspace manifest); it
        // wants one even for plain http.
        #[allow(deprecated)]
        let _ = rustls::crypto::ring::default_provider().install_default();
        let timeout = Duration::from_secs_f64(timeout_s.max(0.1));
        let mut b = reqwest::Client::builder()
            .connect_timeout(timeout.min(Duration::from_secs(10)))
            .read_timeout(timeout)
            .user_agent(concat!("vigil/", env!("CARGO_PKG_VERSION")));
        let host = base.host_str().unwrap_or("").trim_matches(['[', ']']);
        let loopback = host == "localhost" || host.parse::<std::net::IpAddr>().is_ok_and(|a| a.is_loopback());
        if loopback {
            b = b.no_proxy();
        }
        let http = b.build().context("HTTP client")?;
        let rt =
            tokio::runtime::Builder::new_current_thread().enable_all().build().context("tokio runtime")?;
        Ok(Self { base, token, http, timeout, rt })
    }

    /// The agent's base URL.
    pub fn base(&self) -> &reqwest::Url {
        &self.base
    }

    /// A request builder for `path` (absolute, starting with `/v1/`).
    pub fn request(&self, method: Method, path: &str) -> anyhow::Result<reqwest::RequestBuilder> {
        let url = self.base.join(path).with_context(|| format!("bad path {path:?}"))?;
        let mut r = self.http.request(method, url);
        if let Some(t) = &self.token {
            r = r.bearer_auth(t);
        }
        Ok(r)
    }

    /// Sends, turning transport failures into "cannot reach the agent" and non-2xx answers
    /// into clear errors.
    pub async fn send(&self, r: reqwest::RequestBuilder) -> anyhow::Result<reqwest::Response> {
        let resp = r.send().await.map_err(|e| {
            let mut msg = format!("cannot reach the agent at {}: {e}", self.base);
            let mut src = std::error::Error::source(&e);
            while let Some(s) = src {
                msg.push_str(&format!(": {s}"));
                src = s.source();
            }
            anyhow!("{msg} (is vigil-agent running with its API on this address? see --url / VIGIL_URL)")
        })?;
        if resp.status().is_success() {
            return Ok(resp);
        }
        let status = resp.status();
        let text = resp.text().await.unwrap_or_default();
        let message =
            serde_json::from_str::<ApiErrorBody>(&text).map(|b| b.message).unwrap_or_else(|_| text.clone());
        Err(match status {
            StatusCode::UNAUTHORIZED => anyhow!(
                "unauthorized (401): the agent refused the token ({message}); pass --token-file or set VIGIL_TOKEN_FILE"
            ),
            StatusCode::NOT_FOUND => anyhow!("not found (404): {message}"),
            s => anyhow!("the agent answered {s}: {message}"),
        })
    }

    /// GET a JSON document.
    pub fn get<T: DeserializeOwned>(&self, path: &str) -> anyhow::Result<T> {
        self.call(Method::GET, path, None::<&()>)
    }

    /// A JSON request and answer.
    pub fn call<B: Serialize, T: DeserializeOwned>(
        &self,
        method: Method,
        path: &str,
        body: Option<&B>,
    ) -> anyhow::Result<T> {
        let mut r = self.request(method, path)?;
        if let Some(b) = body {
            r = r.header(reqwest::header::CONTENT_TYPE, "application/json").body(serde_json::to_vec(b)?);
        }
        self.rt.block_on(async {
            let work = async {
                let resp = self.send(r).await?;
                let bytes = resp.bytes().await.context("reading the answer")?;
                serde_json::from_slice::<T>(&bytes).context("the agent's answer is not the expected JSON")
            };
            tokio::time::timeout(self.timeout, work)
                .await
                .map_err(|_| anyhow!("the agent at {} did not answer within {:?}", self.base, self.timeout))?
        })
    }
}
