//! The end-to-end lab: the real bridge (in-process, twin rig, serving the repository's
//! `static/` with the built app and the shipped models) and headless Chromium driven through
//! chromedriver (WebDriver). Used by `browser.rs` (the tests) and `benches/live_fps.rs`.
//!
//! Needs `chromium` and `chromium-driver` (Debian; `./test.sh` installs them) and the built app
//! (`app/build.sh`, also run by `./test.sh`). Screenshots go to `artifacts/browser/`.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::time::{Duration, Instant};

use anyhow::{Context, bail};
use fantoccini::{Client, ClientBuilder, Locator};
use scr_bridge::rig::twin::TwinRig;
use scr_bridge::server::{Bridge, BridgeConfig};
use serde_json::{Value, json};

/// The repository root.
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

/// Where screenshots are kept (CI artefacts).
pub fn artifacts() -> PathBuf {
    let dir = repo().join("artifacts/browser");
    let _ = std::fs::create_dir_all(&dir);
    dir
}

fn free_port() -> anyhow::Result<u16> {
    Ok(TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

/// A started chromedriver with one headless Chromium session.
pub struct Browser {
    /// The WebDriver session.
    pub client: Client,
    driver: tokio::process::Child,
}

/// Chromium flags that give headless Chromium WebGPU on a machine without a GPU: SwiftShader's
/// software adapter (correct, not fast; TOOLCHAIN.md).
pub const WEBGPU_FLAGS: &[&str] = &[
    "--enable-unsafe-webgpu",
    "--use-webgpu-adapter=swiftshader",
    "--enable-unsafe-swiftshader",
];

impl Browser {
    /// Starts chromedriver and a headless Chromium (`extra` flags appended; with
    /// [`WEBGPU_FLAGS`] the GPU process is kept, else it is disabled).
    pub async fn start(extra: &[&str]) -> anyhow::Result<Self> {
        let driver_bin = std::env::var("CHROMEDRIVER").unwrap_or_else(|_| "/usr/bin/chromedriver".into());
        let chromium = std::env::var("CHROMIUM").unwrap_or_else(|_| "/usr/bin/chromium".into());
        for (what, p) in [("chromedriver", &driver_bin), ("chromium", &chromium)] {
            if !Path::new(p).exists() {
                bail!("{what} not found at {p}: apt-get install -y chromium chromium-driver (./test.sh does)");
            }
        }
        let port = free_port()?;
        // Its own process group, so dropping the harness (a failed test) takes Chromium too.
        let driver = tokio::process::Command::new(&driver_bin)
            .arg(format!("--port={port}"))
            .process_group(0)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .kill_on_drop(true)
            .spawn()
            .with_context(|| format!("cannot start {driver_bin}"))?;
        let profile = tempfile::tempdir()?.keep();
        let mut args = vec![
            "--headless".to_string(),
            "--no-sandbox".into(),
            "--disable-quic".into(),
            "--no-first-run".into(),
            "--disable-background-networking".into(),
            "--disable-component-update".into(),
            "--disable-sync".into(),
            "--window-size=1280,2400".into(),
            format!("--user-data-dir={}", profile.display()),
        ];
        if !extra.contains(&"--enable-unsafe-webgpu") {
            args.push("--disable-gpu".into());
        }
        args.extend(extra.iter().map(|s| s.to_string()));
        let caps = json!({"goog:chromeOptions": {"binary": chromium, "args": args}});
        let caps = caps.as_object().cloned().unwrap_or_default();
        let url = format!("http://127.0.0.1:{port}");
        let deadline = Instant::now() + Duration::from_secs(20);
        let client = loop {
            match ClientBuilder::new(hyper_util::client::legacy::connect::HttpConnector::new())
                .capabilities(caps.clone())
                .connect(&url)
                .await
            {
                Ok(c) => break c,
                Err(e) if Instant::now() > deadline => bail!("chromedriver at {url}: {e}"),
                Err(_) => tokio::time::sleep(Duration::from_millis(200)).await,
            }
        };
        Ok(Self { client, driver })
    }

    /// Ends the session and the driver.
    pub async fn close(self) {
        let _ = self.client.clone().close().await;
        // Drop kills the process group.
    }

    /// Runs `script` (a function body; `arguments[i]` are `args`) and returns its value.
    pub async fn js(&self, script: &str, args: Vec<Value>) -> anyhow::Result<Value> {
        Ok(self.client.execute(script, args).await?)
    }

    /// Runs an asynchronous `script` that calls `done(value)` (its last argument).
    pub async fn js_async(&self, script: &str) -> anyhow::Result<Value> {
        let body = format!("const done = arguments[arguments.length - 1]; {script}");
        Ok(self.client.execute_async(&body, vec![]).await?)
    }

    /// The text of element `#id` ("" if absent).
    pub async fn text(&self, id: &str) -> String {
        self.js(
            "const e = document.getElementById(arguments[0]); return e ? e.textContent : '';",
            vec![json!(id)],
        )
        .await
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_default()
    }

    /// Waits until `#id`'s text satisfies `ok`, or fails with the last text seen.
    pub async fn wait_text(&self, id: &str, timeout: Duration, ok: impl Fn(&str) -> bool) -> anyhow::Result<String> {
        let deadline = Instant::now() + timeout;
        loop {
            let t = self.text(id).await;
            if ok(&t) {
                return Ok(t);
            }
            if Instant::now() > deadline {
                let notice = self.text("notice").await;
                let (link, exec) = (self.text("link").await, self.text("exec-error").await);
                let _ = self.screenshot(&format!("failed-{id}")).await;
                bail!(
                    "#{id} never matched within {timeout:?}; last text: {t:?}; notice: {notice:?}; bridge: {link:?} {exec:?}"
                );
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// Clicks `#id`.
    pub async fn click(&self, id: &str) -> anyhow::Result<()> {
        self.client
            .find(Locator::Id(id))
            .await
            .with_context(|| format!("no #{id}"))?
            .click()
            .await
            .with_context(|| format!("cannot click #{id}"))?;
        Ok(())
    }

    /// The pixels of canvas `#id` as RGBA bytes (via `getImageData`).
    pub async fn canvas(&self, id: &str) -> anyhow::Result<Vec<u8>> {
        let v = self
            .js(
                "const c = document.getElementById(arguments[0]); if (!c) return null; \
                 return Array.from(c.getContext('2d').getImageData(0, 0, c.width, c.height).data);",
                vec![json!(id)],
            )
            .await?;
        let arr = v.as_array().with_context(|| format!("no canvas #{id}"))?;
        Ok(arr.iter().map(|x| x.as_u64().unwrap_or(0) as u8).collect())
    }

    /// Saves a screenshot of element `#id` alone as `artifacts/browser/<name>.png`.
    pub async fn screenshot_of(&self, id: &str, name: &str) -> anyhow::Result<PathBuf> {
        let png = self
            .client
            .find(Locator::Id(id))
            .await
            .with_context(|| format!("no #{id}"))?
            .screenshot()
            .await?;
        let path = artifacts().join(format!("{name}.png"));
        std::fs::write(&path, png)?;
        Ok(path)
    }

    /// Saves a screenshot as `artifacts/browser/<name>.png`.
    pub async fn screenshot(&self, name: &str) -> anyhow::Result<PathBuf> {
        let png = self.client.screenshot().await?;
        let path = artifacts().join(format!("{name}.png"));
        std::fs::write(&path, png)?;
        Ok(path)
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        if let Some(pid) = self.driver.id() {
            // SAFETY: kill(2) on our child's process group; no memory is touched.
            unsafe {
                libc::kill(-(pid as i32), libc::SIGKILL);
            }
        }
    }
}

/// The bridge with the twin rig serving the repository's `static/`.
pub struct Lab {
    /// The bridge under test, in-process.
    pub bridge: Bridge,
    /// Recordings go here.
    pub dir: tempfile::TempDir,
}

impl Lab {
    /// Starts it; `edit` may change the configuration (e.g. tighter limits).
    pub async fn start(edit: impl FnOnce(&mut BridgeConfig)) -> anyhow::Result<Self> {
        Self::start_with(Box::new(TwinRig::new(0)?), edit).await
    }

    /// Starts it on another rig (e.g. a rig made from a model).
    pub async fn start_with(
        rig: Box<dyn scr_bridge::rig::Rig>,
        edit: impl FnOnce(&mut BridgeConfig),
    ) -> anyhow::Result<Self> {
        let stat = repo().join("static");
        if !stat.join("pkg/scr-app_bg.wasm").exists() {
            bail!("the app is not built: run app/build.sh (./test.sh does)");
        }
        let dir = tempfile::tempdir()?;
        let info = rig.info();
        let mut cfg = BridgeConfig::new(
            "127.0.0.1:0".parse()?,
            scr_bridge::server::new_token(),
            info.channels,
            info.max_pressure,
        );
        cfg.static_dir = stat;
        cfg.recordings_dir = dir.path().join("recordings");
        edit(&mut cfg);
        let bridge = Bridge::start(cfg, rig).await?;
        Ok(Self { bridge, dir })
    }

    /// The page URL with the token.
    pub fn url(&self) -> String {
        self.bridge.url()
    }
}

/// A plain static file server (Python's `http.server`: no compression, no server features)
/// serving `dir` on a port of its own, as any static host would serve the site.
pub struct StaticSite {
    /// Its port on 127.0.0.1.
    pub port: u16,
    server: Option<std::process::Child>,
}

impl StaticSite {
    /// Serves `dir` (built by `app/build.sh --site dir`).
    pub fn serve(dir: &Path) -> anyhow::Result<Self> {
        if !dir.join("index.html").exists() {
            bail!(
                "no site in {}: run app/build.sh --site {} (./test.sh does)",
                dir.display(),
                dir.display()
            );
        }
        let port = free_port()?;
        let python = std::env::var("SCR_PYTHON").unwrap_or_else(|_| "python3".into());
        let server = std::process::Command::new(python)
            .args([
                "-m",
                "http.server",
                &port.to_string(),
                "--bind",
                "127.0.0.1",
                "--directory",
            ])
            .arg(dir)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .context("cannot start python3 -m http.server")?;
        let deadline = Instant::now() + Duration::from_secs(10);
        while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
            if Instant::now() > deadline {
                bail!("the static server on port {port} did not start");
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        Ok(Self {
            port,
            server: Some(server),
        })
    }

    /// `http://127.0.0.1:<port>`: the page's origin.
    pub fn origin(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    /// Stops serving (the network is down for this origin).
    pub fn stop(&mut self) {
        if let Some(mut s) = self.server.take() {
            let _ = s.kill();
            let _ = s.wait();
        }
    }
}

impl Drop for StaticSite {
    fn drop(&mut self) {
        self.stop();
    }
}

/// The site folder the tests serve (`./test.sh` builds it with `app/build.sh --site dist`).
pub fn site_dir() -> PathBuf {
    repo().join("dist")
}
