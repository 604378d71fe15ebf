//! The bridge's settings and its access token.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use crate::protocol::Limits;

/// The highest pressure any plan may command, bar, whatever the rig allows (the authors'
/// excitations reach 0.86 bar).
pub const MAX_PLAN_PRESSURE: f64 = 0.9;

/// How often the bridge pings its controller's socket (a browser answers pings itself, as it
/// reads the socket: a controller whose socket is not read stops answering).
pub const PING_PERIOD: Duration = Duration::from_millis(250);

/// Bridge settings.
#[derive(Clone, Debug)]
pub struct BridgeConfig {
    /// Address to listen on (127.0.0.1:8080 by default).
    pub listen: SocketAddr,
    /// The app's files.
    pub static_dir: PathBuf,
    /// Where recordings of executed plans go.
    pub recordings_dir: PathBuf,
    /// The per-start access token (WebSocket and recordings).
    pub token: String,
    /// Extra allowed origins (the bridge's own `http://host:port` origins always are).
    pub allowed_origins: Vec<String>,
    /// Extra `Host` header values the bridge answers to (`name:port`), for a bridge reached
    /// by a name on the lab network. Its own loopback names always are; any other Host is
    /// refused, so a DNS-rebinding page cannot read through a name it controls.
    pub allowed_hosts: Vec<String>,
    /// Plan limits (`dt`: the rig's step, set from the rig at start).
    pub limits: Limits,
    /// The shape of the rig's camera frames, sent in `welcome` (set from the rig at start).
    pub frame: Option<scr_core::data::FrameShape>,
    /// Rest pressure, bar per channel.
    pub rest: Vec<f64>,
    /// A streaming plan stops when the controller's heartbeats are older than this.
    pub heartbeat_timeout: Duration,
    /// An idle controller that has sent no heartbeat, or not answered the bridge's pings,
    /// for this long loses control (a frozen page would otherwise hold the rig forever)
    /// (default: 10 s).
    pub idle_control_timeout: Duration,
    /// Connections not yet upgraded (file transfers, request heads) served at once; more are
    /// refused at accept, so a flood of slow readers cannot use up the open-file limit.
    pub max_connections: usize,
    /// Connections not yet upgraded from one address (loopback addresses share
    /// `max_connections`) (default: 32). Over either cap, the connection that has waited
    /// longest for its request head is closed for the new one ([`crate::admission`]).
    pub max_connections_per_ip: usize,
    /// Public file transfers (the app's files) at once; more get 503 at once. Requests with
    /// the token (recordings) are not counted, so a flood of slow downloads of the app cannot
    /// keep the lab from its recordings.
    pub max_transfers: usize,
    /// Authenticated WebSocket sessions at once.
    pub max_sessions: usize,
    /// A request head must arrive whole within this.
    pub request_timeout: Duration,
    /// The rig's pressure controller model (`--actuator`), sent to every client in
    /// `welcome` so that plans go through it.
    pub actuator: Option<scr_core::actuator::ActuatorModel>,
    /// Each model's speed against the rig (`--model-speeds`, by model name), sent to every
    /// client in `welcome`.
    pub model_speeds: std::collections::BTreeMap<String, f64>,
    /// The model file digest each of those speeds was fitted for, where its fit names one.
    pub model_speed_digests: std::collections::BTreeMap<String, String>,
}

impl BridgeConfig {
    /// Defaults for a rig with `channels` channels and valve limit `max_pressure`: plans up to
    /// 10 minutes, at most 0.9 bar (and never above the rig's limit), 0.1 bar per step.
    pub fn new(listen: SocketAddr, token: String, channels: usize, max_pressure: f64) -> Self {
        Self {
            listen,
            static_dir: PathBuf::from("static"),
            recordings_dir: PathBuf::from("recordings"),
            token,
            allowed_origins: Vec::new(),
            allowed_hosts: Vec::new(),
            limits: Limits {
                max_pressure: vec![MAX_PLAN_PRESSURE.min(max_pressure); channels],
                max_step_change: 0.1,
                max_steps: 30_000,
                dt: crate::rig::DEFAULT_DT,
            },
            frame: None,
            rest: vec![scr_core::control::REST_PRESSURE as f64; channels],
            heartbeat_timeout: Duration::from_millis(1000),
            idle_control_timeout: Duration::from_secs(10),
            max_connections: 256,
            max_connections_per_ip: 32,
            max_transfers: 192,
            max_sessions: 128,
            request_timeout: Duration::from_secs(10),
            actuator: None,
            model_speeds: Default::default(),
            model_speed_digests: Default::default(),
        }
    }

    /// How long a streaming controller's socket may leave the session's pings (every
    /// [`PING_PERIOD`]) unanswered: the heartbeat timeout, but at least four pings.
    pub fn pong_timeout(&self) -> Duration {
        self.heartbeat_timeout.max(4 * PING_PERIOD)
    }

    /// Lowers the connection and session caps to fit `open_files`, the process's limit on
    /// open files: a connection can hold two (its socket and a file it streams), and 32 stay
    /// free for the recordings, the rig and the runtime, so a flood of connections can never
    /// take the file a run's recording needs.
    pub fn fit_open_files(&mut self, open_files: u64) {
        let budget = open_files.saturating_sub(32) as usize;
        self.max_sessions = self.max_sessions.min(budget / 4).max(1);
        self.max_connections = self.max_connections.min((budget - budget / 4) / 2).max(1);
        self.max_transfers = self.max_transfers.min(self.max_connections);
    }

    /// The `Host` values this bridge answers to: its loopback names at its port, the
    /// listen address itself (unless it is 0.0.0.0 or ::), and [`Self::allowed_hosts`].
    pub fn hosts(&self, addr: SocketAddr) -> Vec<String> {
        let port = addr.port();
        let mut hosts = vec![
            format!("127.0.0.1:{port}"),
            format!("localhost:{port}"),
            format!("[::1]:{port}"),
        ];
        if !addr.ip().is_unspecified() {
            hosts.push(addr.to_string());
        }
        if port == 80 {
            hosts.extend(["127.0.0.1", "localhost", "[::1]"].map(String::from));
        }
        hosts.extend(self.allowed_hosts.iter().map(|h| h.to_ascii_lowercase()));
        hosts
    }

    /// The Origins allowed to open the WebSocket: the page as served from each of
    /// [`Self::hosts`], and [`Self::allowed_origins`].
    pub fn origins(&self, addr: SocketAddr) -> Vec<String> {
        let mut origins: Vec<String> = self.hosts(addr).iter().map(|h| format!("http://{h}")).collect();
        origins.extend(self.allowed_origins.iter().cloned());
        origins
    }
}

/// Checks an `--allow-origin` value: an Origin as browsers send it, `scheme://host[:port]`
/// (http or https, no path, no trailing slash), since it is compared exactly; a value with a
/// path (the site's URL pasted whole) would never match, so it is refused with the fix.
pub fn parse_origin(value: &str) -> Result<String, String> {
    let v = value.trim();
    let Some((scheme, rest)) = v.split_once("://") else {
        return Err(format!(
            "origin `{v}` has no scheme: write it as https://HOST or http://HOST:PORT"
        ));
    };
    if scheme != "http" && scheme != "https" {
        return Err(format!(
            "origin `{v}`: a page's origin is http:// or https://, not {scheme}://"
        ));
    }
    if rest.is_empty() {
        return Err(format!("origin `{v}` names no host"));
    }
    if let Some(i) = rest.find(['/', '?', '#']) {
        return Err(format!(
            "origin `{v}` has a path: an origin is scheme, host and port only (--allow-origin {scheme}://{})",
            &rest[..i]
        ));
    }
    Ok(v.to_ascii_lowercase())
}

/// The speeds of `file` (`--model-speeds`) that fit the models this bridge serves: a fit made
/// for another file than `models_dir/<name>.scrmodel` (the model retrained since) is left out
/// and its reason returned, so the page never plans a retrained model at an old model's speed;
/// a model the bridge does not serve keeps its fit (the page may load it from a file).
pub fn served_speeds(file: &scr_core::train::speed::ModelSpeeds, models_dir: &std::path::Path) -> ServedSpeeds {
    let mut served = ServedSpeeds::default();
    for (name, fit) in &file.models {
        let bytes = std::fs::read(models_dir.join(format!("{name}.scrmodel")));
        match bytes.map(|bytes| file.speed_of_file(name, &scr_core::model::file::digest(&bytes))) {
            Ok(Err(why)) => served.stale.push(why),
            _ => {
                served.speeds.insert(name.clone(), fit.speed);
                if let Some(digest) = &fit.model {
                    served.digests.insert(name.clone(), digest.clone());
                }
            }
        }
    }
    served
}

/// What [`served_speeds`] keeps of a speeds file, and what it leaves out.
#[derive(Debug, Default)]
pub struct ServedSpeeds {
    /// The kept speeds by model name (`welcome`'s `model_speeds`).
    pub speeds: std::collections::BTreeMap<String, f64>,
    /// The model file digest each kept speed was fitted for, where its fit names one
    /// (`welcome`'s `model_speed_digests`: the page checks its own file against it).
    pub digests: std::collections::BTreeMap<String, String>,
    /// Why each left-out fit was left out.
    pub stale: Vec<String>,
}

/// A fresh random access token (128 bits, hex).
pub fn new_token() -> String {
    use rand::{Rng, SeedableRng};
    let mut rng = rand::rngs::StdRng::from_os_rng();
    (0..16).map(|_| format!("{:02x}", rng.random::<u8>())).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn speeds_fitted_for_another_model_file_are_left_out() {
        use scr_core::model::file::digest as model_digest;
        use scr_core::train::speed::{ModelSpeeds, SPEEDS_VERSION, SpeedFit};
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("von.scrmodel"), b"the weights fitted").unwrap();
        std::fs::write(dir.path().join("mlp.scrmodel"), b"retrained weights").unwrap();
        let fit = |speed: f64, model: Option<String>| SpeedFit {
            speed,
            table: vec![],
            windows: 1,
            horizon: 50,
            model,
        };
        let file = ModelSpeeds {
            version: SPEEDS_VERSION,
            recording: "runs".into(),
            models: [
                ("von".to_string(), fit(0.942, Some(model_digest(b"the weights fitted")))),
                ("mlp".to_string(), fit(1.009, Some(model_digest(b"the weights before")))),
                ("koopman".to_string(), fit(0.96, None)),
                (
                    "oscillator".to_string(),
                    fit(0.954, Some(model_digest(b"not served here"))),
                ),
            ]
            .into(),
        };
        let ServedSpeeds { speeds, digests, stale } = served_speeds(&file, dir.path());
        assert_eq!(
            speeds,
            [
                ("koopman".to_string(), 0.96),
                ("oscillator".to_string(), 0.954),
                ("von".to_string(), 0.942)
            ]
            .into()
        );
        // The kept fits' digests go with them (the koopman's fit names none); the stale one's not.
        assert_eq!(
            digests,
            [
                ("oscillator".to_string(), model_digest(b"not served here")),
                ("von".to_string(), model_digest(b"the weights fitted"))
            ]
            .into()
        );
        assert_eq!(stale.len(), 1);
        assert!(
            stale[0].contains("`mlp`") && stale[0].contains("fit it again"),
            "{}",
            stale[0]
        );
    }

    #[test]
    fn origins_are_scheme_host_and_port_only() {
        assert_eq!(
            parse_origin("https://Group.github.io").unwrap(),
            "https://group.github.io"
        );
        assert_eq!(parse_origin("http://127.0.0.1:9000").unwrap(), "http://127.0.0.1:9000");
        let e = parse_origin("https://group.github.io/scr/").unwrap_err();
        assert!(e.contains("--allow-origin https://group.github.io"), "{e}");
        assert!(parse_origin("group.github.io").unwrap_err().contains("no scheme"));
        assert!(parse_origin("ws://lab:8080").unwrap_err().contains("not ws://"));
        assert!(parse_origin("https://").unwrap_err().contains("no host"));
    }
}
