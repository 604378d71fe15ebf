//! `scr-rig-emulator`: the physics twin behind a pseudo-terminal, speaking the serial
//! pressure-controller protocol ([`scr_bridge::serial::frame`]) exactly as firmware must, so
//! the bridge's serial path runs end to end without hardware.
//!
//! It prints `SCR_RIG_PTY=<path>` (the device to pass as `--serial-port`) and serves until
//! killed. Each `$SP` commands the twin, advances it 20 ms and answers `$MEAS` with the same
//! sequence number; `$VENT` vents; `$PING` is acknowledged; like firmware, it vents by
//! itself when no frame arrives for 100 ms.
//!
//! Usage: `scr-rig-emulator [--link PATH] [--seed N] [--log FILE]` (`--help` for the flags)

use std::io::{ErrorKind, Read, Write};
use std::time::{Duration, Instant};

use clap::Parser;
use scr_bridge::serial::frame::{Frame, FrameError, LineReader, encode};
use scr_core::twin::{Twin, TwinConfig};
use serialport::{SerialPort, TTYPort};

/// The physics twin behind a pseudo-terminal, speaking the serial pressure-controller protocol.
#[derive(Parser, Debug)]
#[command(name = "scr-rig-emulator", version, about)]
struct Args {
    /// Also make a symlink at PATH to the pseudo-terminal (a stable name for --serial-port).
    #[arg(long, value_name = "PATH")]
    link: Option<String>,
    /// Seed of the twin's sensor noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Log every setpoint and vent received to FILE, one line each: microseconds since the
    /// Unix epoch, then the setpoint in bar (`vent` for a vent), for checkers of what the rig
    /// was sent.
    #[arg(long, value_name = "FILE")]
    log: Option<std::path::PathBuf>,
}

/// Like firmware, vent when no frame arrived for this long (five missed 50 Hz setpoints).
const SILENCE_VENT: Duration = Duration::from_millis(100);

fn main() -> anyhow::Result<()> {
    let args = Args::parse();
    // The slave side stays open for the process's life, so the pty survives a bridge that
    // closes and reopens it.
    let (mut master, _slave) = open_pty(args.link.as_deref())?;
    let mut firmware = Firmware::new(args.seed)?;
    if let Some(path) = &args.log {
        let file = std::fs::File::create(path)
            .map_err(|e| anyhow::anyhow!("cannot create the log {}: {e}", path.display()))?;
        firmware.log = Some(std::io::LineWriter::new(file));
    }
    let mut reader = LineReader::new();
    let mut buf = [0u8; 512];
    loop {
        let n = read_some(&mut master, &mut buf);
        for frame in reader.push(&buf[..n]) {
            if let Some(reply) = firmware.answer(frame)? {
                let _ = master.write_all(encode(&reply).as_bytes());
            }
        }
        firmware.vent_if_silent()?;
    }
}

/// Opens the pseudo-terminal pair and prints the device's path (`SCR_RIG_PTY=...`);
/// returns (master, slave).
fn open_pty(link: Option<&str>) -> anyhow::Result<(TTYPort, TTYPort)> {
    let (mut master, slave) = TTYPort::pair().map_err(|e| anyhow::anyhow!("cannot open a pseudo-terminal: {e}"))?;
    let path = slave
        .name()
        .ok_or_else(|| anyhow::anyhow!("the pseudo-terminal has no name"))?;
    if let Some(l) = link {
        let _ = std::fs::remove_file(l);
        std::os::unix::fs::symlink(&path, l).map_err(|e| anyhow::anyhow!("cannot link {l} to {path}: {e}"))?;
    }
    master.set_timeout(Duration::from_millis(5))?;
    println!("SCR_RIG_PTY={path}");
    std::io::stdout().flush()?;
    Ok((master, slave))
}

/// Reads what has arrived within the port's 5 ms timeout (0 bytes when nothing did).
fn read_some(master: &mut TTYPort, buf: &mut [u8]) -> usize {
    match master.read(buf) {
        Ok(n) => n,
        Err(e)
            if matches!(
                e.kind(),
                ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
            ) =>
        {
            0
        }
        // No process has the device open (yet, or any more): wait.
        Err(_) => {
            std::thread::sleep(Duration::from_millis(5));
            0
        }
    }
}

/// What the firmware keeps: the twin it drives and when it last heard from the host.
struct Firmware {
    twin: Twin,
    max_mbar: u32,
    boot: Instant,
    last_frame: Instant,
    pressurised: bool,
    /// `--log`: every setpoint and vent received.
    log: Option<std::io::LineWriter<std::fs::File>>,
}

impl Firmware {
    fn new(seed: u64) -> anyhow::Result<Self> {
        let config = TwinConfig::default();
        let max_mbar = (config.pressure.max_pressure * 1000.0) as u32;
        Ok(Self {
            twin: Twin::new(config, seed)?,
            max_mbar,
            boot: Instant::now(),
            last_frame: Instant::now(),
            pressurised: false,
            log: None,
        })
    }

    /// The reply to one received line, as firmware must give it.
    fn answer(&mut self, frame: Result<Frame, FrameError>) -> anyhow::Result<Option<Frame>> {
        self.last_frame = Instant::now();
        let reply = match frame {
            Ok(Frame::Hello { .. }) => Frame::Firmware {
                version: "emu-twin-1".into(),
                channels: 4,
                max_mbar: self.max_mbar,
            },
            Ok(Frame::Setpoint { seq, mbar }) if mbar.len() == 4 => self.setpoint(seq, &mbar)?,
            Ok(Frame::Setpoint { mbar, .. }) => Frame::Error {
                code: 2,
                text: format!("setpoint has {} channels not 4", mbar.len()),
            },
            Ok(Frame::Vent { seq }) => {
                self.log_line("vent");
                self.twin.command([0.0; 4])?;
                self.pressurised = false;
                Frame::Ack { seq }
            }
            Ok(Frame::Ping { seq }) => Frame::Ack { seq },
            Ok(other) => Frame::Error {
                code: 3,
                text: format!("unexpected {} from the host", other.kind()),
            },
            Err(e) => {
                eprintln!("emulator: bad frame: {e}");
                Frame::Error {
                    code: 1,
                    text: "bad frame".into(),
                }
            }
        };
        Ok(Some(reply))
    }

    /// Commands the twin, advances it one 20 ms step and measures.
    fn setpoint(&mut self, seq: u32, mbar: &[u32]) -> anyhow::Result<Frame> {
        let cmd = [0, 1, 2, 3].map(|i| mbar[i] as f64 / 1000.0);
        self.log_line(&cmd.map(|p| p.to_string()).join(" "));
        self.pressurised = cmd.iter().any(|p| *p > 0.0);
        self.twin.command(cmd)?;
        self.twin.advance();
        let measured = self.twin.observe().measured;
        Ok(Frame::Measurement {
            seq,
            t_ms: self.boot.elapsed().as_millis() as u64,
            mbar: measured.iter().map(|p| (p * 1000.0).round() as i32).collect(),
        })
    }

    /// Appends `what` to the `--log` with the time.
    fn log_line(&mut self, what: &str) {
        if let Some(log) = &mut self.log {
            let us = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_micros());
            let _ = writeln!(log, "{us} {what}");
        }
    }

    /// Vents on its own after [`SILENCE_VENT`] without a frame: what vents a rig whose host is lost.
    fn vent_if_silent(&mut self) -> anyhow::Result<()> {
        if self.pressurised && self.last_frame.elapsed() > SILENCE_VENT {
            eprintln!("emulator: no frame for 100 ms, venting");
            self.log_line("vent");
            self.twin.command([0.0; 4])?;
            self.pressurised = false;
        }
        Ok(())
    }
}
