//! `scr-bridge`: serves the browser app and streams plans to the rig at 50 Hz. SIGINT
//! (Ctrl-C) and SIGTERM (systemd stop, `kill`) both stop a running plan the safe way
//! (ramp to rest, vent, recording saved) before the process exits.
//!
//! ```text
//! scr-bridge                                  # the physics twin, http://127.0.0.1:8080
//! scr-bridge --rig serial --serial-port /dev/ttyUSB0
//! scr-bridge --rig emulator                   # the twin behind a pseudo-terminal
//! scr-bridge --rig serial --serial-port /dev/ttyUSB0 --camera v4l2:/dev/video0 --camera-crop 80,0,480,480
//! scr-bridge --camera replay:recordings/run.npz  # the twin's pressures, a recording's frames
//! ```

use std::io::BufRead;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Parser;
use scr_bridge::rig::serial::SerialRig;
use scr_bridge::rig::twin::TwinRig;
use scr_bridge::rig::{Rig, RigInfo};
use scr_bridge::server::{Bridge, BridgeConfig, ShutdownSignal};

/// Which rig to drive.
#[derive(Clone, Debug, PartialEq, Eq)]
enum RigKind {
    /// The physics twin in-process, in real time.
    Twin,
    /// The pressure controller on a serial port (--serial-port).
    Serial,
    /// The twin behind a pseudo-terminal (scr-rig-emulator), through the serial driver.
    Emulator,
    /// A rig made from a model file: a learned model of a robot, not the robot.
    Model(PathBuf),
}

fn parse_rig(s: &str) -> Result<RigKind, String> {
    match s.split_once(':') {
        _ if s == "twin" => Ok(RigKind::Twin),
        _ if s == "serial" => Ok(RigKind::Serial),
        _ if s == "emulator" => Ok(RigKind::Emulator),
        Some(("model", file)) if !file.is_empty() => Ok(RigKind::Model(PathBuf::from(file))),
        _ => Err(format!(
            "the rig is twin, serial, emulator or model:FILE.scrmodel, got `{s}`"
        )),
    }
}

/// The lab-PC bridge: serves the app and streams plans to the robot's pressure controller.
#[derive(Parser, Debug)]
// A flag given twice takes its last value (`./demo.sh --rig emulator` after the script's own
// `--rig twin`), as most daemons' command lines do.
#[command(name = "scr-bridge", version, about, args_override_self = true)]
struct Args {
    /// Address to listen on. Only 127.0.0.1 is safe without further measures.
    #[arg(long, default_value = "127.0.0.1:8080")]
    listen: SocketAddr,
    /// Which rig to drive: `twin` (in-process), `serial` (a pressure controller on
    /// --serial-port), `emulator` (the twin behind a pseudo-terminal) or `model:FILE.scrmodel`
    /// (a rig made from a model: its dynamics behind the twin's pressure loop, its decoder as
    /// the camera; a learned model of a robot, not the robot).
    #[arg(long, default_value = "twin", value_parser = parse_rig)]
    rig: RigKind,
    /// Serial device of the pressure controller (with --rig serial).
    #[arg(long)]
    serial_port: Option<String>,
    /// Serial baud rate.
    #[arg(long, default_value_t = 115_200)]
    baud: u32,
    /// The app's directory.
    #[arg(long, default_value = "static")]
    static_dir: PathBuf,
    /// Where recordings of executed plans are written.
    #[arg(long, default_value = "recordings")]
    recordings_dir: PathBuf,
    /// Another allowed WebSocket Origin (repeatable), e.g. the static site that hosts the page
    /// (`https://group.github.io`: scheme, host and port, no path); the bridge's own origins
    /// always are.
    #[arg(long, value_parser = scr_bridge::config::parse_origin)]
    allow_origin: Vec<String>,
    /// Another name the bridge answers to, as `name:port` in the Host header (repeatable),
    /// e.g. `lab-pc.local:8080` when it listens beyond loopback. Requests naming any other
    /// host are refused (DNS rebinding).
    #[arg(long)]
    allow_host: Vec<String>,
    /// Abort a streaming plan when the controller's heartbeats stop this long (ms; 100-10000).
    #[arg(long, default_value_t = 1000)]
    heartbeat_timeout_ms: u64,
    /// Highest pressure a plan may command, bar (at most 0.9 and the rig's own limit; a higher
    /// value is refused at start).
    #[arg(long, default_value_t = 0.9)]
    max_pressure: f64,
    /// Largest step-to-step change, bar (at most the rig's own rating, 0.1 bar unless it
    /// says otherwise; a higher value is refused at start).
    #[arg(long, default_value_t = 0.1)]
    max_step_change: f64,
    /// Use this token instead of the stored one (for scripted tests only; at least 16
    /// characters; the token file is not touched).
    #[arg(long, hide = true)]
    token: Option<String>,
    /// Where the access token is kept across restarts, readable by the user alone (made on
    /// the first start) (default: `~/.config/scr/bridge-token`).
    #[arg(long)]
    token_file: Option<PathBuf>,
    /// Make a new access token and keep it (every page opened with the old one is refused).
    #[arg(long, conflicts_with = "token")]
    new_token: bool,
    /// The rig's pressure controller model (`scr identify-actuator --out actuator.json`),
    /// given to every client so that plans are optimised through it.
    #[arg(long)]
    actuator: Option<PathBuf>,
    /// Each model's speed against this rig (`scr fit-speed --recording recordings/ --out
    /// speeds.json`), given to every client: plans through the controller model run each
    /// model at its speed.
    #[arg(long)]
    model_speeds: Option<PathBuf>,
    /// Twin seed.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// A twin variant for --rig twin (TOML, keys as in static/twin/default.toml; a partial
    /// file overrides only what it names); for --rig model: its `[pressure]` loop and
    /// `pixel_noise`.
    #[arg(long)]
    twin_config: Option<PathBuf>,
    /// A camera for the rig: `v4l2:/dev/video0` (Linux) or `replay:FILE.npz` (a recording's
    /// frames, one per step, for tests). Its frames replace the rig's own (the twin's).
    #[arg(long)]
    camera: Option<String>,
    /// The part of the camera image that shows the robot, `X,Y,W,H` in its pixels
    /// (default: all of it), before the resize to 32x32.
    #[arg(long)]
    camera_crop: Option<scr_bridge::camera::Crop>,
    /// Clockwise rotation after the crop, so the robot's base is at the top: 0, 90, 180 or 270.
    #[arg(long, default_value_t = 0, value_parser = parse_rotation)]
    camera_rotate: u16,
    /// The capture size to ask a V4L2 camera for, `WxH` (the driver picks the nearest).
    #[arg(long, default_value = "640x480", value_parser = parse_size)]
    camera_size: (u32, u32),
    /// The V4L2 pixel format: grey, yuyv, mjpeg or rgb24 (default: the first of these the
    /// camera offers).
    #[arg(long, value_parser = parse_pixel_format)]
    camera_format: Option<scr_bridge::camera::PixelFormat>,
}

fn parse_rotation(s: &str) -> Result<u16, String> {
    match s.parse::<u16>() {
        Ok(d @ (0 | 90 | 180 | 270)) => Ok(d),
        _ => Err(format!("the rotation is 0, 90, 180 or 270 degrees, got `{s}`")),
    }
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let bad = || format!("a capture size is WxH in pixels, e.g. 640x480, got `{s}`");
    let (w, h) = s.split_once('x').ok_or_else(bad)?;
    match (w.parse::<u32>(), h.parse::<u32>()) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => Ok((w, h)),
        _ => Err(bad()),
    }
}

fn parse_pixel_format(s: &str) -> Result<scr_bridge::camera::PixelFormat, String> {
    use scr_bridge::camera::PixelFormat::*;
    match s.to_ascii_lowercase().as_str() {
        "grey" | "gray" => Ok(Grey),
        "yuyv" => Ok(Yuyv),
        "mjpeg" | "mjpg" => Ok(Mjpeg),
        "rgb24" | "rgb" => Ok(Rgb24),
        _ => Err(format!("the pixel format is grey, yuyv, mjpeg or rgb24, got `{s}`")),
    }
}

/// The `--camera` joined to `rig`, or the rig alone.
fn with_camera(rig: Box<dyn Rig>, args: &Args) -> anyhow::Result<Box<dyn Rig>> {
    let Some(spec) = &args.camera else {
        anyhow::ensure!(
            args.camera_crop.is_none(),
            "--camera-crop needs --camera (the twin's camera is already 32x32)"
        );
        return Ok(rig);
    };
    let preprocess = scr_bridge::camera::Preprocess {
        crop: args.camera_crop,
        quarter_turns: (args.camera_rotate / 90) as u8,
        ..Default::default()
    };
    let request = scr_bridge::camera::CaptureRequest {
        size: args.camera_size,
        format: args.camera_format,
    };
    let camera = scr_bridge::camera::open(spec, preprocess, request).with_context(|| format!("--camera {spec}"))?;
    tracing::info!("camera: {}", camera.describe());
    Ok(Box::new(scr_bridge::rig::camera::CameraRig::new(rig, camera)))
}

fn twin_config(path: Option<&std::path::Path>) -> anyhow::Result<scr_core::twin::TwinConfig> {
    let Some(path) = path else {
        return Ok(scr_core::twin::TwinConfig::default());
    };
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read the twin config {}", path.display()))?;
    scr_core::twin::TwinConfig::from_toml(&text).with_context(|| format!("--twin-config {}", path.display()))
}

/// The process's soft limit on open files (`ulimit -n`).
#[cfg(unix)]
fn open_file_limit() -> Option<u64> {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit only writes the one struct it is given, which we own.
    let ok = unsafe { libc::getrlimit(libc::RLIMIT_NOFILE, &mut r) } == 0;
    ok.then_some(r.rlim_cur)
}

#[cfg(not(unix))]
fn open_file_limit() -> Option<u64> {
    None
}

fn open_serial(path: &str, baud: u32, kind: &str) -> anyhow::Result<Box<dyn Rig>> {
    let port = serialport::new(path, baud)
        .timeout(Duration::from_millis(5))
        .open_native()
        .with_context(|| format!("cannot open serial port {path}"))?;
    Ok(Box::new(SerialRig::connect(Box::new(port), kind).with_context(
        || format!("no pressure controller answers on {path}"),
    )?))
}

fn start_emulator(seed: u64) -> anyhow::Result<(std::process::Child, String)> {
    let exe = std::env::current_exe()?.with_file_name("scr-rig-emulator");
    let mut child = std::process::Command::new(&exe)
        .args(["--seed", &seed.to_string()])
        .stdout(std::process::Stdio::piped())
        .spawn()
        .with_context(|| format!("cannot start {}", exe.display()))?;
    let stdout = child.stdout.take().context("emulator stdout")?;
    let mut line = String::new();
    std::io::BufReader::new(stdout).read_line(&mut line)?;
    let path = line
        .trim()
        .strip_prefix("SCR_RIG_PTY=")
        .with_context(|| format!("unexpected emulator output `{line}`"))?
        .to_owned();
    Ok((child, path))
}

#[tokio::main]
async fn main() -> std::process::ExitCode {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .with_target(false)
        .init();
    match run(Args::parse()).await {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

/// The rig of `--rig`, and the emulator process behind it (if any).
fn open_rig(args: &Args) -> anyhow::Result<(Box<dyn Rig>, Option<std::process::Child>)> {
    Ok(match &args.rig {
        RigKind::Model(path) => (open_model_rig(path, args)?, None),
        RigKind::Twin => (
            Box::new(TwinRig::with_config(
                twin_config(args.twin_config.as_deref())?,
                args.seed,
            )?),
            None,
        ),
        RigKind::Serial => {
            let p = args
                .serial_port
                .as_deref()
                .context("--rig serial needs --serial-port (e.g. /dev/ttyUSB0)")?;
            (open_serial(p, args.baud, "serial")?, None)
        }
        RigKind::Emulator => {
            let (child, path) = start_emulator(args.seed)?;
            tracing::info!("rig emulator on {path}");
            (open_serial(&path, args.baud, "emulator")?, Some(child))
        }
    })
}

/// The rig of `--rig model:FILE`: a truncated, foreign or unusable model stops the start.
fn open_model_rig(path: &std::path::Path, args: &Args) -> anyhow::Result<Box<dyn Rig>> {
    let what = || format!("--rig model:{}", path.display());
    let bytes = std::fs::read(path).with_context(|| format!("{}: cannot read the model", what()))?;
    let model = scr_core::model::file::load_model(&bytes, &burn::prelude::Device::flex()).with_context(what)?;
    let config = match &args.twin_config {
        None => scr_core::model_rig::ModelRigConfig::default(),
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("cannot read the rig config {}", p.display()))?;
            scr_core::model_rig::ModelRigConfig::from_toml(&text).with_context(|| {
                format!(
                    "--twin-config {} (with --rig model: [pressure] and pixel_noise)",
                    p.display()
                )
            })?
        }
    };
    let name = path
        .file_stem()
        .map_or_else(|| "model".into(), |s| s.to_string_lossy().into_owned());
    Ok(Box::new(
        scr_bridge::rig::model::ModelRig::new(model, &name, config, args.seed).with_context(what)?,
    ))
}

/// The bridge's settings from the flags and the rig's own limits.
/// The watchdog's range, ms: below it a run stops between two heartbeats of a healthy page
/// (250 ms apart), above it a lost controller keeps the rig for longer than a lab would accept.
const HEARTBEAT_RANGE_MS: std::ops::RangeInclusive<u64> = 100..=10_000;

/// The shortest `--token`: an empty one switches authentication off, a short one is guessed.
const MIN_TOKEN_CHARS: usize = scr_bridge::token::MIN_TOKEN_CHARS;

/// The access token: `--token`'s, else the one kept in the token file (made there on the
/// first start, or anew with `--new-token`), with a line for the banner saying where it is.
fn access_token(args: &Args) -> anyhow::Result<(String, String)> {
    if let Some(t) = &args.token {
        return Ok((t.clone(), "token: from --token".into()));
    }
    let path = match &args.token_file {
        Some(p) => p.clone(),
        None => scr_bridge::token::default_path()?,
    };
    let (token, made) = scr_bridge::token::load_or_create(&path, args.new_token)?;
    let how = if made { "new, kept in" } else { "kept in" };
    Ok((
        token,
        format!("token: {how} {} (--new-token makes another)", path.display()),
    ))
}

fn bridge_config(args: &Args, info: &RigInfo, token: String) -> anyhow::Result<BridgeConfig> {
    if !(args.max_pressure.is_finite() && args.max_pressure > 0.0) {
        anyhow::bail!("--max-pressure must be > 0 bar, got {}", args.max_pressure);
    }
    // A flag that cannot be enforced is refused, not silently lowered.
    let cap = scr_bridge::config::MAX_PLAN_PRESSURE.min(info.max_pressure);
    if args.max_pressure > cap + 1e-12 {
        anyhow::bail!(
            "--max-pressure {} bar is above what this bridge enforces on the {} rig ({cap:.2} bar: the lower of the bridge's cap and the rig's own limit); give at most {cap:.2}",
            args.max_pressure,
            info.kind
        );
    }
    if !HEARTBEAT_RANGE_MS.contains(&args.heartbeat_timeout_ms) {
        anyhow::bail!(
            "--heartbeat-timeout-ms {} is outside {}-{} ms: the watchdog stops a run whose controller is silent that long, and must neither stop healthy runs nor leave a lost one running",
            args.heartbeat_timeout_ms,
            HEARTBEAT_RANGE_MS.start(),
            HEARTBEAT_RANGE_MS.end()
        );
    }
    // NaN or infinity would switch the rate limit off (every comparison with NaN is false).
    if !(args.max_step_change.is_finite() && args.max_step_change > 0.0) {
        anyhow::bail!(
            "--max-step-change must be a finite change in bar per step > 0, got {}",
            args.max_step_change
        );
    }
    if args.max_step_change > info.max_step_change + 1e-12 {
        anyhow::bail!(
            "--max-step-change {} bar is above the {} rig's own rating of {} bar per step; give at most {}",
            args.max_step_change,
            info.kind,
            info.max_step_change,
            info.max_step_change
        );
    }
    if let Some(t) = &args.token
        && t.chars().count() < MIN_TOKEN_CHARS
    {
        anyhow::bail!(
            "--token has {} characters: a token shorter than {MIN_TOKEN_CHARS} can be guessed by any page on this machine (leave the flag out for a random one)",
            t.chars().count()
        );
    }
    let mut config = BridgeConfig::new(
        args.listen,
        token,
        info.channels,
        info.max_pressure.min(args.max_pressure),
    );
    config.static_dir = args.static_dir.clone();
    config.recordings_dir = args.recordings_dir.clone();
    config.allowed_origins = args.allow_origin.clone();
    config.allowed_hosts = args.allow_host.clone();
    if let Some(path) = &args.actuator {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the actuator model {}", path.display()))?;
        config.actuator = Some(
            scr_core::actuator::ActuatorModel::from_json(&text, info.channels)
                .with_context(|| format!("--actuator {}", path.display()))?,
        );
    }
    if let Some(path) = &args.model_speeds {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the model speeds {}", path.display()))?;
        let speeds = scr_core::train::speed::ModelSpeeds::from_json(&text)
            .with_context(|| format!("--model-speeds {}", path.display()))?;
        let served = scr_bridge::config::served_speeds(&speeds, &args.static_dir.join("models"));
        for why in served.stale {
            tracing::warn!("--model-speeds {}: {why}; left out", path.display());
        }
        config.model_speeds = served.speeds;
        config.model_speed_digests = served.digests;
    }
    config.heartbeat_timeout = Duration::from_millis(args.heartbeat_timeout_ms);
    if let Some(n) = open_file_limit() {
        config.fit_open_files(n);
        tracing::info!(
            "open-file limit {n}: at most {} connections and {} clients at once",
            config.max_connections,
            config.max_sessions
        );
    }
    config.limits.max_step_change = args.max_step_change;
    Ok(config)
}

async fn run(args: Args) -> anyhow::Result<()> {
    let (rig, emulator) = open_rig(&args)?;
    let rig = with_camera(rig, &args)?;
    let info = rig.info();
    let (token, token_note) = access_token(&args)?;
    let config = bridge_config(&args, &info, token)?;
    let enforced = config.limits.max_pressure.iter().copied().fold(f64::INFINITY, f64::min);
    if !args.static_dir.join("index.html").is_file() {
        tracing::warn!(
            "{} has no index.html: the app is not built there",
            args.static_dir.display()
        );
    }
    let bridge = Bridge::start(config, rig).await?;
    // Caught from here on: a signal right after the URL is printed still ramps and vents.
    let mut signals = ShutdownSignal::install().context("cannot install the SIGINT and SIGTERM handlers")?;
    println!(
        "scr-bridge: rig {} ({}), {} channels, {:.1} Hz, plans up to {:.2} bar and {:.3} bar per step, camera: {}, controller model: {}, model speeds: {}",
        info.kind,
        info.firmware,
        info.channels,
        1.0 / info.dt,
        enforced,
        args.max_step_change,
        info.camera.as_deref().unwrap_or("none"),
        // Said at the start: a lab sees which model the pages will plan through.
        args.actuator
            .as_ref()
            .map_or("none".to_string(), |p| p.display().to_string()),
        args.model_speeds
            .as_ref()
            .map_or("none".to_string(), |p| p.display().to_string())
    );
    println!("{token_note}");
    println!("open {}", bridge.url());
    use std::io::Write;
    std::io::stdout().flush()?;
    let signal = signals.wait().await.context("waiting for SIGINT or SIGTERM")?;
    println!("{signal}: shutting down: a running plan ramps to rest, vents and is recorded first");
    std::io::stdout().flush()?;
    bridge.shutdown().await;
    if let Some(mut c) = emulator {
        let _ = c.kill();
    }
    println!("vented; bye");
    Ok(())
}

#[cfg(test)]
mod tests {
    use clap::Parser;

    use super::{Args, RigKind};

    /// Flags that would switch a safety off, or promise what is not enforced, stop the start.
    #[test]
    fn safety_flags_out_of_range_are_refused_by_name() {
        let info = super::RigInfo::new("twin", "twin-1".into(), 4, 2.0, 0.02);
        let config = |flags: &[&str]| {
            let args = Args::try_parse_from(["scr-bridge"].iter().chain(flags)).unwrap();
            super::bridge_config(&args, &info, "0123456789abcdef".into())
                .map(|c| c.limits.max_pressure[0])
                .map_err(|e| e.to_string())
        };
        assert_eq!(config(&[]).unwrap(), 0.9);
        for (flags, needle) in [
            (
                &["--heartbeat-timeout-ms", "18446744073709551615"][..],
                "outside 100-10000 ms",
            ),
            (&["--heartbeat-timeout-ms", "0"], "outside 100-10000 ms"),
            (&["--max-pressure", "1.5"], "above what this bridge enforces"),
            (
                &["--max-step-change", "5"],
                "above the twin rig's own rating of 0.1 bar",
            ),
            (&["--max-step-change", "1e9"], "above the twin rig's own rating"),
            (&["--max-step-change", "NaN"], "must be a finite change"),
            (&["--token", ""], "has 0 characters"),
            (&["--token", "short-token"], "has 11 characters"),
        ] {
            let e = config(flags).unwrap_err();
            assert!(e.contains(flags[0]) && e.contains(needle), "{flags:?}: {e}");
        }
        assert_eq!(
            config(&["--max-pressure", "0.3", "--heartbeat-timeout-ms", "100"]).unwrap(),
            0.3
        );
        assert!(config(&["--max-step-change", "0.05", "--token", "0123456789abcdef"]).is_ok());
    }

    /// demo.sh passes its own flags first and the user's after them: the user's win.
    #[test]
    fn a_flag_given_again_takes_the_later_value() {
        let args = Args::try_parse_from([
            "scr-bridge",
            "--rig",
            "twin",
            "--seed",
            "1",
            "--rig",
            "emulator",
            "--seed",
            "7",
        ])
        .unwrap();
        assert_eq!(args.rig, RigKind::Emulator);
        assert_eq!(args.seed, 7);
        let args = Args::try_parse_from(["scr-bridge", "--rig", "model:m/k.scrmodel"]).unwrap();
        assert_eq!(args.rig, RigKind::Model("m/k.scrmodel".into()));
        let e = Args::try_parse_from(["scr-bridge", "--rig", "model:"])
            .unwrap_err()
            .to_string();
        assert!(e.contains("model:FILE.scrmodel"), "{e}");
        // Repeatable flags still collect every value.
        let args = Args::try_parse_from(["scr-bridge", "--allow-host", "a:1", "--allow-host", "b:2"]).unwrap();
        assert_eq!(args.allow_host, ["a:1", "b:2"]);
    }
}
