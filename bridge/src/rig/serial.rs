//! The serial pressure controller ([`crate::serial::frame`] protocol) as a rig.
//!
//! Handshake: `$HELLO,1` -> `$FW,<version>,<channels>,<max_mbar>` within [`HANDSHAKE_TIMEOUT`].
//! Each tick writes `$SP,<seq>,...` and waits up to [`MEASUREMENT_TIMEOUT`] for the
//! matching `$MEAS,<seq>,...`; while idle the bridge sends `$PING,<seq>` every half second and
//! expects the matching `$ACK` as fast. Garbage, bad checksums and stale measurements are logged and
//! skipped; silence past the timeout is a lost rig (the firmware vents by itself after 100 ms
//! without frames).

use std::io::{ErrorKind, Read, Write};
use std::time::{Duration, Instant};

use super::{Rig, RigError, RigInfo, Sample, check_setpoint};
use crate::serial::frame::{Frame, LineReader, SERIAL_PROTOCOL, decode_lines, encode};

/// Longest wait for the firmware's handshake reply.
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_millis(1000);
/// Longest wait for a measurement after a setpoint.
pub const MEASUREMENT_TIMEOUT: Duration = Duration::from_millis(60);

/// How long a run from rest waits after the last pressurised setpoint, vented: the robot's
/// slowest mode decays in about 1.2 s (the twin's), so after 6 s it hangs still.
pub const SETTLE_TIME: Duration = Duration::from_secs(6);

/// A byte stream to the firmware with a short read timeout (a serial port or a pty).
pub trait Port: Read + Write + Send {}
impl<T: Read + Write + Send> Port for T {}

/// A pressure controller on a serial port, driven through the line protocol of [`crate::serial::frame`].
pub struct SerialRig {
    port: Box<dyn Port>,
    reader: LineReader,
    seq: u32,
    info: RigInfo,
    last: Vec<f64>,
    /// When a setpoint above rest was last sent (a run from rest waits [`SETTLE_TIME`]).
    pressurised_at: Option<Instant>,
    settle_time: Duration,
}

impl SerialRig {
    /// Handshakes over `port` (which must have a read timeout of a few ms). `kind` is
    /// `serial` or `emulator`.
    pub fn connect(mut port: Box<dyn Port>, kind: &str) -> Result<Self, RigError> {
        write_frame(
            &mut port,
            &Frame::Hello {
                protocol: SERIAL_PROTOCOL,
            },
        )?;
        let mut reader = LineReader::new();
        let deadline = Instant::now() + HANDSHAKE_TIMEOUT;
        loop {
            for f in read_frames(&mut port, &mut reader, deadline)? {
                match f {
                    Ok(Frame::Firmware {
                        version,
                        channels,
                        max_mbar,
                    }) => {
                        if channels == 0 || channels > 16 {
                            return Err(RigError::Protocol(format!("firmware reports {channels} channels")));
                        }
                        let info = RigInfo::new(kind, version, channels, max_mbar as f64 / 1000.0, super::DEFAULT_DT);
                        return Ok(Self {
                            port,
                            reader,
                            seq: 0,
                            last: vec![0.0; channels],
                            pressurised_at: None,
                            settle_time: SETTLE_TIME,
                            info,
                        });
                    }
                    Ok(other) => tracing::warn!("serial handshake: ignoring {other:?}"),
                    Err(e) => tracing::warn!("serial handshake: {e}"),
                }
            }
            if Instant::now() >= deadline {
                return Err(RigError::Lost(format!(
                    "no `$FW` handshake reply within {} ms",
                    HANDSHAKE_TIMEOUT.as_millis()
                )));
            }
        }
    }

    /// Another settling time than [`SETTLE_TIME`] (a stiffer robot, or a test).
    pub fn with_settle_time(mut self, t: Duration) -> Self {
        self.settle_time = t;
        self
    }

    fn wait_measurement(&mut self, seq: u32) -> Result<Vec<f64>, RigError> {
        let deadline = Instant::now() + MEASUREMENT_TIMEOUT;
        loop {
            for f in read_frames(&mut self.port, &mut self.reader, deadline)? {
                match f {
                    Ok(Frame::Measurement { seq: s, mbar, .. }) if s == seq => {
                        if mbar.len() != self.info.channels {
                            return Err(RigError::Protocol(format!(
                                "measurement with {} channels, expected {}",
                                mbar.len(),
                                self.info.channels
                            )));
                        }
                        self.last = mbar.iter().map(|m| *m as f64 / 1000.0).collect();
                        return Ok(self.last.clone());
                    }
                    Ok(Frame::Error { code, text }) => {
                        return Err(RigError::Protocol(format!("firmware error {code}: {text}")));
                    }
                    Ok(_) => {}
                    Err(e) => tracing::warn!("serial: skipping a bad frame: {e}"),
                }
            }
            if Instant::now() >= deadline {
                return Err(RigError::Lost(format!(
                    "no measurement for setpoint {seq} within {} ms",
                    MEASUREMENT_TIMEOUT.as_millis()
                )));
            }
        }
    }
}

fn write_frame(port: &mut Box<dyn Port>, f: &Frame) -> Result<(), RigError> {
    port.write_all(encode(f).as_bytes())
        .and_then(|()| port.flush())
        .map_err(|e| RigError::Lost(format!("serial write: {e}")))
}

/// Reads what is available (blocking at most until the port's timeout) and decodes lines.
fn read_frames(
    port: &mut Box<dyn Port>,
    reader: &mut LineReader,
    deadline: Instant,
) -> Result<Vec<Result<Frame, crate::serial::frame::FrameError>>, RigError> {
    let mut buf = [0u8; 512];
    loop {
        match port.read(&mut buf) {
            Ok(0) => return Err(RigError::Lost("serial device closed".into())),
            Ok(n) => return Ok(decode_lines(reader, &buf[..n])),
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                ) =>
            {
                if Instant::now() >= deadline {
                    return Ok(Vec::new());
                }
            }
            Err(e) => return Err(RigError::Lost(format!("serial read: {e}"))),
        }
    }
}

impl Rig for SerialRig {
    fn info(&self) -> RigInfo {
        self.info.clone()
    }

    fn tick(&mut self, setpoint: &[f64]) -> Result<Sample, RigError> {
        check_setpoint(&self.info, setpoint)?;
        self.seq = self.seq.wrapping_add(1);
        let mbar = setpoint.iter().map(|p| (p * 1000.0).round() as u32).collect();
        write_frame(&mut self.port, &Frame::Setpoint { seq: self.seq, mbar })?;
        if setpoint.iter().any(|&p| p > 0.02) {
            self.pressurised_at = Some(Instant::now());
        }
        let measured = self.wait_measurement(self.seq)?;
        Ok(Sample {
            measured,
            ..Sample::default()
        })
    }

    fn vent(&mut self) -> Result<(), RigError> {
        self.seq = self.seq.wrapping_add(1);
        write_frame(&mut self.port, &Frame::Vent { seq: self.seq })
    }

    /// Vents and waits out the rest of the settling time (the firmware keeps the valves
    /// open while no setpoints come).
    fn settle(&mut self) -> Result<(), RigError> {
        self.vent()?;
        if let Some(t) = self.pressurised_at {
            let until = t + self.settle_time;
            if let Some(left) = until.checked_duration_since(Instant::now()) {
                tracing::info!("waiting {left:.1?} for the robot to settle before the run");
                std::thread::sleep(left);
            }
        }
        Ok(())
    }

    /// `$PING` and its `$ACK` within [`MEASUREMENT_TIMEOUT`].
    fn check(&mut self) -> Result<(), RigError> {
        self.seq = self.seq.wrapping_add(1);
        let seq = self.seq;
        write_frame(&mut self.port, &Frame::Ping { seq })?;
        let deadline = Instant::now() + MEASUREMENT_TIMEOUT;
        loop {
            for f in read_frames(&mut self.port, &mut self.reader, deadline)? {
                match f {
                    Ok(Frame::Ack { seq: s }) if s == seq => return Ok(()),
                    Ok(Frame::Error { code, text }) => {
                        return Err(RigError::Protocol(format!("firmware error {code}: {text}")));
                    }
                    Ok(_) => {}
                    Err(e) => tracing::warn!("serial: skipping a bad frame: {e}"),
                }
            }
            if Instant::now() >= deadline {
                return Err(RigError::Lost(format!(
                    "no `$ACK` to `$PING,{seq}` within {} ms",
                    MEASUREMENT_TIMEOUT.as_millis()
                )));
            }
        }
    }

    fn observe(&mut self) -> Result<Sample, RigError> {
        self.seq = self.seq.wrapping_add(1);
        write_frame(&mut self.port, &Frame::Ping { seq: self.seq })?;
        Ok(Sample {
            measured: self.last.clone(),
            ..Sample::default()
        })
    }
}
