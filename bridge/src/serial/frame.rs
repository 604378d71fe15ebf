//! The serial line protocol between the bridge and the pressure controller's firmware.
//!
//! ASCII, one frame per line (`\n`, an optional `\r` before it), at most [`MAX_LINE`] bytes:
//!
//! ```text
//! $<TYPE>[,<field>...]*<CRC>\n
//! ```
//!
//! `<CRC>` is the CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF) of the bytes between `$` and
//! `*`, as four upper-case hex digits. Pressures travel as integer millibar.
//!
//! | direction | frame | meaning |
//! |---|---|---|
//! | host -> fw | `$HELLO,<protocol>` | handshake request (protocol 1) |
//! | fw -> host | `$FW,<version>,<channels>,<max_mbar>` | handshake reply: firmware version, channel count, valve limit |
//! | host -> fw | `$SP,<seq>,<p1>,...,<pN>` | setpoint in mbar (0..=max_mbar), `seq` increments per frame |
//! | fw -> host | `$MEAS,<seq>,<t_ms>,<m1>,...,<mN>` | measured mbar (may be slightly negative), time since boot |
//! | host -> fw | `$VENT,<seq>` | vent all chambers now |
//! | host -> fw | `$PING,<seq>` | liveness; the firmware answers `$ACK,<seq>` |
//! | fw -> host | `$ACK,<seq>` | acknowledgement |
//! | fw -> host | `$ERR,<code>,<text>` | firmware error |
//!
//! Firmware must vent on its own if no frame arrives for 100 ms (five missed 50 Hz setpoints):
//! the bridge cannot reach a device it has lost, so this is what vents within 100 ms then.
//!
//! Example: `$SP,42,1,200,0,100*2E36`.

use std::fmt::Write as _;

/// Longest accepted line, without the newline.
pub const MAX_LINE: usize = 120;
/// Serial protocol version sent in `HELLO`.
pub const SERIAL_PROTOCOL: u32 = 1;

const CRC: crc::Crc<u16> = crc::Crc::<u16>::new(&crc::CRC_16_IBM_3740);

/// One frame.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Frame {
    /// Handshake request.
    Hello {
        /// Protocol version.
        protocol: u32,
    },
    /// Handshake reply.
    Firmware {
        /// Version string (no commas).
        version: String,
        /// Pressure channels.
        channels: usize,
        /// Valve limit, mbar.
        max_mbar: u32,
    },
    /// Setpoints the firmware applies at once (host to firmware).
    Setpoint {
        /// Sequence number.
        seq: u32,
        /// mbar per channel.
        mbar: Vec<u32>,
    },
    /// Measured pressures (firmware to host).
    Measurement {
        /// Sequence number.
        seq: u32,
        /// Firmware time, ms.
        t_ms: u64,
        /// mbar per channel.
        mbar: Vec<i32>,
    },
    /// Vent now.
    Vent {
        /// Sequence number.
        seq: u32,
    },
    /// Liveness request.
    Ping {
        /// Sequence number.
        seq: u32,
    },
    /// Reply to a `PING`, echoing its sequence number.
    Ack {
        /// Sequence number.
        seq: u32,
    },
    /// Firmware error.
    Error {
        /// Firmware-defined error code; the bridge reports it with the text as a rig error.
        code: u32,
        /// Text (no commas or `*`).
        text: String,
    },
}

impl Frame {
    /// The frame's type as it appears on the line (`SP`, `MEAS`, ...), for messages.
    pub fn kind(&self) -> &'static str {
        match self {
            Frame::Hello { .. } => "HELLO",
            Frame::Firmware { .. } => "FW",
            Frame::Setpoint { .. } => "SP",
            Frame::Measurement { .. } => "MEAS",
            Frame::Vent { .. } => "VENT",
            Frame::Ping { .. } => "PING",
            Frame::Ack { .. } => "ACK",
            Frame::Error { .. } => "ERR",
        }
    }
}

/// Why a line is not a valid frame.
#[derive(Debug, thiserror::Error, Clone, PartialEq, Eq)]
pub enum FrameError {
    /// Longer than [`MAX_LINE`].
    #[error("serial line of {0} bytes exceeds {MAX_LINE}")]
    TooLong(usize),
    /// Not ASCII text.
    #[error("serial line is not ASCII text")]
    NotAscii,
    /// Does not start with `$` or lacks `*CRC`.
    #[error("malformed serial frame `{0}`: expected `$TYPE,...*CRC`")]
    Malformed(String),
    /// Checksum mismatch.
    #[error("serial frame checksum mismatch: frame says {found}, computed {expected}")]
    Checksum {
        /// From the frame.
        found: String,
        /// CRC16 of the frame body as we compute it.
        expected: String,
    },
    /// Unknown frame type.
    #[error("unknown serial frame type `{0}`")]
    UnknownType(String),
    /// A field is missing, extra or not a number.
    #[error("serial frame `{kind}`: {why}")]
    Field {
        /// Frame type.
        kind: String,
        /// What is wrong.
        why: String,
    },
}

fn checksum(body: &str) -> String {
    format!("{:04X}", CRC.checksum(body.as_bytes()))
}

/// Encodes a frame as one line (with `\n`).
pub fn encode(frame: &Frame) -> String {
    let mut body = String::new();
    let list = |b: &mut String, v: &[String]| {
        for x in v {
            b.push(',');
            b.push_str(x);
        }
    };
    match frame {
        Frame::Hello { protocol } => {
            let _ = write!(body, "HELLO,{protocol}");
        }
        Frame::Firmware {
            version,
            channels,
            max_mbar,
        } => {
            let _ = write!(body, "FW,{version},{channels},{max_mbar}");
        }
        Frame::Setpoint { seq, mbar } => {
            let _ = write!(body, "SP,{seq}");
            list(&mut body, &mbar.iter().map(u32::to_string).collect::<Vec<_>>());
        }
        Frame::Measurement { seq, t_ms, mbar } => {
            let _ = write!(body, "MEAS,{seq},{t_ms}");
            list(&mut body, &mbar.iter().map(i32::to_string).collect::<Vec<_>>());
        }
        Frame::Vent { seq } => {
            let _ = write!(body, "VENT,{seq}");
        }
        Frame::Ping { seq } => {
            let _ = write!(body, "PING,{seq}");
        }
        Frame::Ack { seq } => {
            let _ = write!(body, "ACK,{seq}");
        }
        Frame::Error { code, text } => {
            let clean: String = text
                .chars()
                .filter(|c| c.is_ascii() && !matches!(c, ',' | '*' | '$' | '\n' | '\r'))
                .collect();
            let _ = write!(body, "ERR,{code},{clean}");
        }
    }
    let crc = checksum(&body);
    format!("${body}*{crc}\n")
}

fn num<T: std::str::FromStr>(kind: &str, name: &str, s: &str) -> Result<T, FrameError> {
    s.parse().map_err(|_| FrameError::Field {
        kind: kind.into(),
        why: format!("{name} `{s}` is not a valid number"),
    })
}

/// Decodes one line (without or with its trailing `\r`/`\n`).
pub fn decode(line: &[u8]) -> Result<Frame, FrameError> {
    let body = checked_body(line)?;
    let fields: Vec<&str> = body.split(',').collect();
    parse_fields(fields[0], &fields[1..])
}

/// The text between `$` and `*` of a line whose length, characters and checksum are right.
fn checked_body(line: &[u8]) -> Result<&str, FrameError> {
    let mut line = line;
    while let [rest @ .., b'\n' | b'\r'] = line {
        line = rest;
    }
    if line.len() > MAX_LINE {
        return Err(FrameError::TooLong(line.len()));
    }
    let text = std::str::from_utf8(line)
        .ok()
        .filter(|t| t.is_ascii())
        .ok_or(FrameError::NotAscii)?;
    let show = || text.chars().take(40).collect::<String>();
    let inner = text.strip_prefix('$').ok_or_else(|| FrameError::Malformed(show()))?;
    let (body, crc) = inner.rsplit_once('*').ok_or_else(|| FrameError::Malformed(show()))?;
    let expected = checksum(body);
    if !crc.eq_ignore_ascii_case(&expected) {
        return Err(FrameError::Checksum {
            found: crc.into(),
            expected,
        });
    }
    Ok(body)
}

/// Millibar values (unsigned setpoints, signed measurements).
fn pressures<T: std::str::FromStr>(kind: &str, fields: &[&str]) -> Result<Vec<T>, FrameError> {
    fields.iter().map(|s| num(kind, "pressure", s)).collect()
}

/// The frame of type `kind` from its fields, each checked.
fn parse_fields(kind: &str, args: &[&str]) -> Result<Frame, FrameError> {
    let count = |ok: bool, want: String| {
        if ok {
            Ok(())
        } else {
            Err(FrameError::Field {
                kind: kind.into(),
                why: format!("expected {want} fields, got {}", args.len()),
            })
        }
    };
    let arity = |n: usize| count(args.len() == n, n.to_string());
    let at_least = |n: usize| count(args.len() >= n, format!("at least {n}"));
    let seq = || num(kind, "seq", args[0]);
    Ok(match kind {
        "HELLO" => {
            arity(1)?;
            Frame::Hello {
                protocol: num(kind, "protocol", args[0])?,
            }
        }
        "FW" => {
            arity(3)?;
            Frame::Firmware {
                version: args[0].to_owned(),
                channels: num(kind, "channels", args[1])?,
                max_mbar: num(kind, "max_mbar", args[2])?,
            }
        }
        "SP" => {
            at_least(2)?;
            Frame::Setpoint {
                seq: seq()?,
                mbar: pressures(kind, &args[1..])?,
            }
        }
        "MEAS" => {
            at_least(3)?;
            Frame::Measurement {
                seq: seq()?,
                t_ms: num(kind, "t_ms", args[1])?,
                mbar: pressures(kind, &args[2..])?,
            }
        }
        "VENT" => {
            arity(1)?;
            Frame::Vent { seq: seq()? }
        }
        "PING" => {
            arity(1)?;
            Frame::Ping { seq: seq()? }
        }
        "ACK" => {
            arity(1)?;
            Frame::Ack { seq: seq()? }
        }
        "ERR" => {
            arity(2)?;
            Frame::Error {
                code: num(kind, "code", args[0])?,
                text: args[1].to_owned(),
            }
        }
        other => return Err(FrameError::UnknownType(other.chars().take(16).collect())),
    })
}

/// Feeds `bytes` to `reader` and returns the decoded frames (convenience for drivers).
pub fn decode_lines(reader: &mut LineReader, bytes: &[u8]) -> Vec<Result<Frame, FrameError>> {
    reader.push(bytes)
}

/// Splits a byte stream into lines, dropping lines that grow past [`MAX_LINE`] (reported
/// once as [`FrameError::TooLong`]) until the next newline.
#[derive(Debug, Default)]
pub struct LineReader {
    buf: Vec<u8>,
    overflow: bool,
}

impl LineReader {
    /// An empty reader.
    pub fn new() -> Self {
        Self::default()
    }

    /// Feeds bytes; returns every complete line decoded (or its error).
    pub fn push(&mut self, bytes: &[u8]) -> Vec<Result<Frame, FrameError>> {
        let mut out = Vec::new();
        for &b in bytes {
            if b == b'\n' {
                if self.overflow {
                    self.overflow = false;
                } else if !self.buf.iter().all(|c| *c == b'\r') {
                    out.push(decode(&self.buf));
                }
                self.buf.clear();
            } else if !self.overflow {
                self.buf.push(b);
                if self.buf.len() > MAX_LINE + 1 {
                    out.push(Err(FrameError::TooLong(self.buf.len())));
                    self.buf.clear();
                    self.overflow = true;
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn documented_example_is_valid() {
        let f = Frame::Setpoint {
            seq: 42,
            mbar: vec![1, 200, 0, 100],
        };
        let line = encode(&f);
        assert_eq!(decode(line.as_bytes()).unwrap(), f);
        let doc = include_str!("frame.rs");
        assert!(
            doc.contains(&format!("Example: `{}`", line.trim_end())),
            "update the doc example to {}",
            line.trim_end()
        );
    }

    #[test]
    fn kind_is_the_type_on_the_line() {
        let frames = [
            Frame::Hello { protocol: 1 },
            Frame::Firmware {
                version: "v".into(),
                channels: 4,
                max_mbar: 900,
            },
            Frame::Setpoint {
                seq: 1,
                mbar: vec![0; 4],
            },
            Frame::Measurement {
                seq: 1,
                t_ms: 2,
                mbar: vec![0; 4],
            },
            Frame::Vent { seq: 1 },
            Frame::Ping { seq: 1 },
            Frame::Ack { seq: 1 },
            Frame::Error {
                code: 1,
                text: "x".into(),
            },
        ];
        for f in frames {
            let line = encode(&f);
            assert!(line.starts_with(&format!("${},", f.kind())), "{line} vs {}", f.kind());
        }
    }

    #[test]
    fn garbage_is_rejected_with_a_reason() {
        assert!(matches!(decode(b"hello"), Err(FrameError::Malformed(_))));
        assert!(matches!(decode(b"$SP,1,2,3"), Err(FrameError::Malformed(_))));
        let mut line = encode(&Frame::Ping { seq: 7 });
        line = line.replace("PING,7", "PING,8");
        assert!(matches!(decode(line.as_bytes()), Err(FrameError::Checksum { .. })));
        let body = "ZAP,1";
        let l = format!("${body}*{}", super::checksum(body));
        assert_eq!(decode(l.as_bytes()), Err(FrameError::UnknownType("ZAP".into())));
        let body = "SP,1,x";
        let l = format!("${body}*{}", super::checksum(body));
        assert!(decode(l.as_bytes()).unwrap_err().to_string().contains("`x`"));
        assert!(matches!(decode(&[b'$'; 200]), Err(FrameError::TooLong(_))));
        assert_eq!(decode(&[b'$', 0xff, b'*']), Err(FrameError::NotAscii));
    }

    #[test]
    fn line_reader_splits_and_recovers_from_garbage() {
        let mut r = LineReader::new();
        let mut stream = encode(&Frame::Ack { seq: 1 }).into_bytes();
        stream.extend(vec![b'x'; 500]);
        stream.push(b'\n');
        stream.extend(encode(&Frame::Ack { seq: 2 }).as_bytes());
        let half = stream.len() / 2;
        let mut got = r.push(&stream[..half]);
        got.extend(r.push(&stream[half..]));
        assert_eq!(got.len(), 3);
        assert_eq!(got[0], Ok(Frame::Ack { seq: 1 }));
        assert!(matches!(got[1], Err(FrameError::TooLong(_))));
        assert_eq!(got[2], Ok(Frame::Ack { seq: 2 }));
    }
}
