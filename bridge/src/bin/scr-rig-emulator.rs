//! `scr-rig-emulator`: the physics twin behind a pseudo-terminal, speaking the serial
//! pressure-controller protocol ([`scr_bridge::serial::frame`]) exactly as firmware must, so
//! the bridge's serial path runs end to end without hardware.
//!
//! It prints `SCR_RIG_PTY=<path>` (the device to pass as `--serial-port`) and serves until
//! killed. Each `$SP` commands the twin, advances it 20 ms and answers `$MEAS` with the same
//! sequence number; `$VENT` vents; `$PING` is acknowledged; like firmware, it vents by
//! itself when no frame arrives for 100 ms.
//!
//! Usage: `scr-rig-emulator [--link PATH] [--seed N]`

use std::io::{ErrorKind, Read, Write};
use std::time::{Duration, Instant};

use scr_bridge::serial::frame::{Frame, LineReader, encode};
use scr_core::twin::{Twin, TwinConfig};
use serialport::SerialPort;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let mut link = None;
    let mut seed = 0u64;
    let mut i = 0;
    while i < args.len() {
        match args[i].as_str() {
            "--link" if i + 1 < args.len() => {
                link = Some(args[i + 1].clone());
                i += 2;
            }
            "--seed" if i + 1 < args.len() => {
                seed = args[i + 1]
                    .parse()
                    .map_err(|_| anyhow::anyhow!("--seed needs a number, got `{}`", args[i + 1]))?;
                i += 2;
            }
            "--help" | "-h" => {
                println!("usage: scr-rig-emulator [--link PATH] [--seed N]");
                return Ok(());
            }
            other => anyhow::bail!("unknown argument `{other}` (try --help)"),
        }
    }
    let (mut master, slave) = serialport::TTYPort::pair()
        .map_err(|e| anyhow::anyhow!("cannot open a pseudo-terminal: {e}"))?;
    let path = slave
        .name()
        .ok_or_else(|| anyhow::anyhow!("the pseudo-terminal has no name"))?;
    if let Some(l) = &link {
        let _ = std::fs::remove_file(l);
        std::os::unix::fs::symlink(&path, l)?;
    }
    master.set_timeout(Duration::from_millis(5))?;
    println!("SCR_RIG_PTY={path}");
    std::io::stdout().flush()?;
    let config = TwinConfig::default();
    let max_mbar = (config.pressure.max_pressure * 1000.0) as u32;
    let mut twin = Twin::new(config, seed)?;
    let mut reader = LineReader::new();
    let mut last_frame = Instant::now();
    let mut pressurised = false;
    let boot = Instant::now();
    let mut buf = [0u8; 512];
    loop {
        let n = match master.read(&mut buf) {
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
        };
        for frame in reader.push(&buf[..n]) {
            last_frame = Instant::now();
            let reply = match frame {
                Ok(Frame::Hello { .. }) => Some(Frame::Firmware {
                    version: "emu-twin-1".into(),
                    channels: 4,
                    max_mbar,
                }),
                Ok(Frame::Setpoint { seq, mbar }) if mbar.len() == 4 => {
                    let cmd = [
                        mbar[0] as f64 / 1000.0,
                        mbar[1] as f64 / 1000.0,
                        mbar[2] as f64 / 1000.0,
                        mbar[3] as f64 / 1000.0,
                    ];
                    pressurised = cmd.iter().any(|p| *p > 0.0);
                    twin.command(cmd)?;
                    twin.advance();
                    let obs = twin.observe();
                    let m = obs
                        .measured
                        .iter()
                        .map(|p| (p * 1000.0).round() as i32)
                        .collect();
                    Some(Frame::Measurement {
                        seq,
                        t_ms: boot.elapsed().as_millis() as u64,
                        mbar: m,
                    })
                }
                Ok(Frame::Setpoint { mbar, .. }) => Some(Frame::Error {
                    code: 2,
                    text: format!("setpoint has {} channels not 4", mbar.len()),
                }),
                Ok(Frame::Vent { seq }) => {
                    twin.command([0.0; 4])?;
                    pressurised = false;
                    Some(Frame::Ack { seq })
                }
                Ok(Frame::Ping { seq }) => Some(Frame::Ack { seq }),
                Ok(other) => Some(Frame::Error {
                    code: 3,
                    text: format!(
                        "unexpected {}",
                        format!("{other:?}")
                            .split_whitespace()
                            .next()
                            .unwrap_or("frame")
                    ),
                }),
                Err(e) => {
                    eprintln!("emulator: bad frame: {e}");
                    Some(Frame::Error {
                        code: 1,
                        text: "bad frame".into(),
                    })
                }
            };
            if let Some(r) = reply {
                let _ = master.write_all(encode(&r).as_bytes());
            }
        }
        if pressurised && last_frame.elapsed() > Duration::from_millis(100) {
            eprintln!("emulator: no frame for 100 ms, venting");
            twin.command([0.0; 4])?;
            pressurised = false;
        }
    }
}
