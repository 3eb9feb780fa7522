//! Clients of a running server, for the command line. `zsg finetune` starts a job on the
//! server's captured samples, prints its progress until the end and the report, and stops the
//! job when the user presses Ctrl-C; the job itself runs in the server (`crate::finetune`), this
//! only speaks HTTP to it, so it works the same against a server on another machine. `zsg
//! probe` asks one health route (a container's HEALTHCHECK, which has no curl).

use std::io::{IsTerminal, Write};
use std::time::Duration;

use serde_json::Value;

/// How to reach the server.
#[derive(Clone, Debug)]
pub struct Remote {
    /// The server's base URL, without a trailing slash.
    base: String,
    /// Its bearer token, when it asks for one.
    token: Option<String>,
    /// Connections kept between polls.
    http: reqwest::Client,
}

/// What a job is asked to do, as the `POST /finetune` body; `None` leaves the server's default.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct JobOptions {
    /// Fine-tuning steps.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub steps: Option<usize>,
    /// Every Nth captured sample is held out to check the result.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub holdout_every: Option<usize>,
    /// Rendered scenes mixed into every batch against forgetting.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub replay_scenes: Option<usize>,
    /// A dataset directory on the server to check the result on.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub holdout: Option<String>,
}

impl JobOptions {
    /// The `POST /finetune` body: only what was set.
    fn body(&self) -> Value {
        // Plain numbers and strings: serialising them cannot fail.
        serde_json::to_value(self).unwrap_or_default()
    }
}

/// How a followed job ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// Started and not followed (`detach`).
    Started,
    /// Better on the check, and in service.
    Deployed,
    /// Not better: the serving model stays.
    Rejected,
    /// Failed or cancelled.
    Stopped,
}

impl Remote {
    /// A client of the server at `base` (e.g. `http://127.0.0.1:8080`).
    pub fn new(base: &str, token: Option<String>) -> anyhow::Result<Self> {
        let http = reqwest::Client::builder().connect_timeout(Duration::from_secs(5)).timeout(Duration::from_secs(60)).build()?;
        Ok(Self { base: base.trim_end_matches('/').to_string(), token, http })
    }

    /// One call; a non-2xx answer becomes an error carrying the server's own message.
    async fn call(&self, method: reqwest::Method, path: &str, body: Option<Value>) -> anyhow::Result<Value> {
        let url = format!("{}{path}", self.base);
        let mut req = self.http.request(method.clone(), &url);
        if let Some(t) = &self.token {
            req = req.bearer_auth(t);
        }
        if let Some(b) = body {
            req = req.json(&b);
        }
        let resp = req.send().await.map_err(|e| anyhow::anyhow!("cannot reach the server at {}: {e}; is `zsg serve` running there (--server / ZSG_SERVER)?", self.base))?;
        let status = resp.status();
        let text = resp.text().await?;
        let value: Value = serde_json::from_str(&text).unwrap_or(Value::String(text));
        if status.is_success() {
            return Ok(value);
        }
        let said = value["error"].as_str().map(str::to_string).unwrap_or_else(|| value.to_string());
        let hint = if status == reqwest::StatusCode::UNAUTHORIZED { " (give the server's ZSG_ADMIN_KEY with --admin-key, or set ZSG_ADMIN_KEY)" } else { "" };
        anyhow::bail!("{method} {path}: {status}: {said}{hint}")
    }

    /// Starts a job.
    pub async fn start(&self, opts: &JobOptions) -> anyhow::Result<Value> {
        self.call(reqwest::Method::POST, "/finetune", Some(opts.body())).await
    }

    /// The current or last job.
    pub async fn status(&self) -> anyhow::Result<Value> {
        self.call(reqwest::Method::GET, "/finetune", None).await
    }

    /// Stops the running job.
    pub async fn cancel(&self) -> anyhow::Result<Value> {
        self.call(reqwest::Method::DELETE, "/finetune", None).await
    }
}

/// Whether `url` answers 2xx within `timeout`; the error says what it answered instead.
pub async fn probe(url: &str, timeout: Duration) -> anyhow::Result<()> {
    let resp = reqwest::Client::builder().timeout(timeout).build()?.get(url).send().await.map_err(|e| anyhow::anyhow!("{url}: {e}"))?;
    anyhow::ensure!(resp.status().is_success(), "{url}: {}", resp.status());
    Ok(())
}

/// Starts a job and follows it to its end, printing its progress to stderr and its final status
/// (JSON) to stdout; Ctrl-C stops the job. With `detach`, prints the started job and returns.
pub async fn finetune(remote: &Remote, opts: &JobOptions, detach: bool, poll: Duration) -> anyhow::Result<Outcome> {
    let started = remote.start(opts).await?;
    let id = started["id"].as_u64().unwrap_or_default();
    eprintln!("job {id} started on the server (its directory: {})", started["dir"].as_str().unwrap_or("?"));
    if detach {
        println!("{started}");
        return Ok(Outcome::Started);
    }
    let tty = std::io::stderr().is_terminal();
    let mut last = String::new();
    let status = loop {
        tokio::select! {
            _ = tokio::signal::ctrl_c() => {
                eprintln!();
                eprintln!("stopping job {id} (Ctrl-C)");
                remote.cancel().await?;
            }
            _ = tokio::time::sleep(poll) => {}
        }
        let s = remote.status().await?;
        if s["id"].as_u64() != Some(id) {
            anyhow::bail!("the server's job is no longer job {id} (it restarted, or another client started one)");
        }
        let line = progress_line(&s["progress"]);
        if line != last {
            if tty {
                eprint!("\r{line:<78}");
                let _ = std::io::stderr().flush();
            } else {
                eprintln!("{line}");
            }
            last = line;
        }
        if s["state"] != "running" {
            break s;
        }
    };
    if tty {
        eprintln!();
    }
    eprintln!("{}: {}", status["state"].as_str().unwrap_or("?"), status["message"].as_str().unwrap_or_default());
    println!("{status}");
    Ok(match status["state"].as_str() {
        Some("deployed") => Outcome::Deployed,
        Some("rejected") => Outcome::Rejected,
        _ => Outcome::Stopped,
    })
}

/// The job's progress file as one line: stage, step, loss, rate, time left.
fn progress_line(p: &Value) -> String {
    let stage = p["stage"].as_str().unwrap_or("starting");
    let mut line = stage.to_string();
    if let (Some(step), Some(steps)) = (p["step"].as_u64(), p["steps"].as_u64().filter(|s| *s > 0)) {
        if stage == "training" {
            line += &format!(" step {step}/{steps}");
        }
    }
    if let Some(loss) = p["loss"].as_f64() {
        line += &format!(", loss {loss:.3}");
    }
    if let Some(rate) = p["images_per_s"].as_f64() {
        line += &format!(", {rate:.1} images/s");
    }
    if let Some(eta) = p["eta_s"].as_f64() {
        line += &format!(", {:.0} s left", eta.max(0.0));
    }
    if let Some(msg) = p["message"].as_str().filter(|m| !m.is_empty()) {
        line += &format!(" ({msg})");
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn the_start_body_carries_only_what_was_set() {
        assert_eq!(JobOptions::default().body(), json!({}));
        let o = JobOptions { steps: Some(40), holdout: Some("/data/check".into()), ..Default::default() };
        assert_eq!(o.body(), json!({"steps": 40, "holdout": "/data/check"}));
    }

    #[test]
    fn the_progress_line_says_stage_step_loss_rate_and_time_left() {
        let p = json!({"stage": "training", "step": 40, "steps": 120, "loss": 0.8123, "images_per_s": 3.06, "eta_s": 95.4, "message": "16 samples"});
        assert_eq!(progress_line(&p), "training step 40/120, loss 0.812, 3.1 images/s, 95 s left (16 samples)");
        assert_eq!(progress_line(&json!({"stage": "scoring_before", "step": 0, "steps": 120})), "scoring_before");
        assert_eq!(progress_line(&Value::Null), "starting");
    }
}
