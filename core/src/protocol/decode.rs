//! Decoding a client message within a memory bound: a 4 MB message costs at most about
//! twice its size, whatever it holds.
//!
//! Hand-written around two derived passes rather than one derived enum: serde's internally
//! tagged enums (`"type"` in the object) and `flatten` (the `"v"` beside the body) buffer the
//! whole message into a tree of `Content` values before they read it, and a 4 MB message of
//! `[{"":0},...]` became 240 MB of tree. Here both passes read straight from the text:
//! values nobody asked for are skipped unbuilt, ids and tokens are refused past
//! [`MAX_WIRE_TEXT`] bytes, and pressures past [`MAX_WIRE_STEPS`] rows of
//! [`MAX_WIRE_CHANNELS`] values, before they are stored. Duplicate keys and unknown fields
//! are refused, as a derived deserialiser refuses them.

use std::borrow::Cow;
use std::fmt;

use serde::Deserialize;
use serde::de::{self, IgnoredAny, MapAccess, SeqAccess, Visitor};

use super::{ClientMessage, DecodeError, ErrorCode, MAX_MESSAGE_BYTES, PROTOCOL_VERSION, Role, RunStart};
use crate::data::PlanScoring;
use crate::data::scoring::{MAX_SCORED_TARGETS, MAX_TARGET_VALUES};

/// Most rows of a plan or amendment on the wire: 10 minutes at 60 Hz (a bridge's own
/// `max_steps` is lower or equal; more is refused while it is read).
pub const MAX_WIRE_STEPS: usize = 36_000;
/// Most values in one row of pressures (a rig has at most 16 channels).
pub const MAX_WIRE_CHANNELS: usize = 16;
/// Longest plan id or token read, in bytes (ids are 1-64 characters; tokens 32).
pub const MAX_WIRE_TEXT: usize = 256;

/// The message types, in the order the docs list them.
const TYPES: [&str; 8] = [
    "hello",
    "upload_plan",
    "validate",
    "execute",
    "abort",
    "vent",
    "amend",
    "heartbeat",
];

/// Parses one client message, checking size and version first.
pub fn decode_client(text: &str) -> Result<ClientMessage, DecodeError> {
    if text.len() > MAX_MESSAGE_BYTES {
        let message = format!(
            "message of {} bytes exceeds the limit of {MAX_MESSAGE_BYTES}",
            text.len()
        );
        return Err(DecodeError {
            code: ErrorCode::TooLarge,
            message,
        });
    }
    let bad = |message: String| DecodeError {
        code: ErrorCode::BadMessage,
        message,
    };
    let head: Head = serde_json::from_str(text).map_err(|e| {
        bad(if e.is_data() {
            format!("bad message: {e}")
        } else {
            format!("not JSON: {e}")
        })
    })?;
    check_version(head.v)?;
    let kind = head
        .kind
        .ok_or_else(|| bad("bad message: missing field `type`".into()))?;
    if !TYPES.contains(&kind.as_ref()) {
        return Err(bad(format!(
            "bad message: unknown message type `{}`, expected one of {}",
            clip(&kind),
            TYPES.join(", ")
        )));
    }
    let fields: Fields = serde_json::from_str(text).map_err(|e| bad(format!("bad message: {e}")))?;
    fields.into_message(&kind).map_err(|e| bad(format!("bad message: {e}")))
}

fn check_version(v: Option<Version>) -> Result<(), DecodeError> {
    let refuse = |message: String| {
        Err(DecodeError {
            code: ErrorCode::BadVersion,
            message,
        })
    };
    match v {
        Some(Version::Int(v)) if v == PROTOCOL_VERSION as u64 => Ok(()),
        Some(Version::Int(v)) => refuse(format!(
            "protocol version {v} is not supported (this bridge speaks {PROTOCOL_VERSION})"
        )),
        Some(Version::Other) => refuse(format!("protocol version `v` must be the integer {PROTOCOL_VERSION}")),
        None => refuse("missing protocol version `v`".into()),
    }
}

/// At most 40 characters of a client's text, for messages.
fn clip(s: &str) -> String {
    s.chars().take(40).collect()
}

/// The first pass: the version and the type, every other value skipped unbuilt.
#[derive(Deserialize)]
struct Head<'a> {
    #[serde(default)]
    v: Option<Version>,
    #[serde(rename = "type", borrow, default)]
    kind: Option<Cow<'a, str>>,
}

/// What `v` holds: an integer, or anything else (skipped unbuilt).
enum Version {
    Int(u64),
    Other,
}

impl<'de> Deserialize<'de> for Version {
    fn deserialize<D: de::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Version;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a protocol version")
            }
            fn visit_u64<E>(self, v: u64) -> Result<Version, E> {
                Ok(Version::Int(v))
            }
            fn visit_i64<E>(self, v: i64) -> Result<Version, E> {
                Ok(u64::try_from(v).map_or(Version::Other, Version::Int))
            }
            fn visit_f64<E>(self, _: f64) -> Result<Version, E> {
                Ok(Version::Other)
            }
            fn visit_str<E>(self, _: &str) -> Result<Version, E> {
                Ok(Version::Other)
            }
            fn visit_bool<E>(self, _: bool) -> Result<Version, E> {
                Ok(Version::Other)
            }
            fn visit_unit<E>(self) -> Result<Version, E> {
                Ok(Version::Other)
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Version, A::Error> {
                while seq.next_element::<IgnoredAny>()?.is_some() {}
                Ok(Version::Other)
            }
            fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<Version, A::Error> {
                while map.next_entry::<IgnoredAny, IgnoredAny>()?.is_some() {}
                Ok(Version::Other)
            }
        }
        d.deserialize_any(V)
    }
}

/// The second pass: every field any message has, each read bounded; which belong to the
/// message's type is checked after.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Fields {
    #[serde(rename = "v")]
    _v: Option<IgnoredAny>,
    #[serde(rename = "type")]
    _kind: Option<IgnoredAny>,
    token: Option<Text>,
    role: Option<Role>,
    plan_id: Option<Text>,
    dt: Option<f64>,
    pressures: Option<Rows>,
    start: Option<RunStart>,
    from_step: Option<usize>,
    seq: Option<u64>,
    scoring: Option<Scoring>,
}

impl Fields {
    /// The fields present, by name.
    fn present(&self) -> Vec<&'static str> {
        [
            ("token", self.token.is_some()),
            ("role", self.role.is_some()),
            ("plan_id", self.plan_id.is_some()),
            ("dt", self.dt.is_some()),
            ("pressures", self.pressures.is_some()),
            ("start", self.start.is_some()),
            ("from_step", self.from_step.is_some()),
            ("seq", self.seq.is_some()),
            ("scoring", self.scoring.is_some()),
        ]
        .into_iter()
        .filter_map(|(name, here)| here.then_some(name))
        .collect()
    }

    /// The message of type `kind`, refusing a field of another type and naming a missing one.
    fn into_message(self, kind: &str) -> Result<ClientMessage, String> {
        let allowed: &[&str] = match kind {
            "hello" => &["token", "role"],
            "upload_plan" => &["plan_id", "dt", "pressures", "scoring"],
            "validate" => &["plan_id"],
            "execute" => &["plan_id", "start"],
            "amend" => &["plan_id", "from_step", "pressures"],
            "heartbeat" => &["seq"],
            _ => &[],
        };
        if let Some(extra) = self.present().into_iter().find(|f| !allowed.contains(f)) {
            return Err(format!(
                "unknown field `{extra}` for `{kind}`, expected {}",
                fields_list(allowed)
            ));
        }
        fn need<T>(v: Option<T>, name: &str) -> Result<T, String> {
            v.ok_or_else(|| format!("missing field `{name}`"))
        }
        Ok(match kind {
            "hello" => ClientMessage::Hello {
                token: need(self.token, "token")?.0,
                role: need(self.role, "role")?,
            },
            "upload_plan" => ClientMessage::UploadPlan {
                plan_id: need(self.plan_id, "plan_id")?.0,
                dt: need(self.dt, "dt")?,
                pressures: need(self.pressures, "pressures")?.0,
                scoring: self.scoring.map(|s| Box::new(s.into_scoring())),
            },
            "validate" => ClientMessage::Validate {
                plan_id: need(self.plan_id, "plan_id")?.0,
            },
            "execute" => ClientMessage::Execute {
                plan_id: need(self.plan_id, "plan_id")?.0,
                start: self.start.unwrap_or_default(),
            },
            "abort" => ClientMessage::Abort {},
            "vent" => ClientMessage::Vent {},
            "amend" => ClientMessage::Amend {
                plan_id: need(self.plan_id, "plan_id")?.0,
                from_step: need(self.from_step, "from_step")?,
                pressures: need(self.pressures, "pressures")?.0,
            },
            _ => ClientMessage::Heartbeat {
                seq: need(self.seq, "seq")?,
            },
        })
    }
}

fn fields_list(allowed: &[&str]) -> String {
    if allowed.is_empty() {
        return "none".into();
    }
    allowed.iter().map(|f| format!("`{f}`")).collect::<Vec<_>>().join(", ")
}

/// A string of at most [`MAX_WIRE_TEXT`] bytes, refused before it is copied.
struct Text(String);

impl<'de> Deserialize<'de> for Text {
    fn deserialize<D: de::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl Visitor<'_> for V {
            type Value = Text;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                write!(f, "a string of at most {MAX_WIRE_TEXT} bytes")
            }
            fn visit_str<E: de::Error>(self, s: &str) -> Result<Text, E> {
                if s.len() > MAX_WIRE_TEXT {
                    return Err(E::custom(format!(
                        "a string of {} bytes, the most an id or token has is {MAX_WIRE_TEXT}",
                        s.len()
                    )));
                }
                Ok(Text(s.to_owned()))
            }
        }
        d.deserialize_str(V)
    }
}

/// Pressures, one row per step: at most [`MAX_WIRE_STEPS`] rows of at most
/// [`MAX_WIRE_CHANNELS`] finite numbers, refused at the first row or value past the bound.
struct Rows(Vec<Vec<f64>>);

impl<'de> Deserialize<'de> for Rows {
    fn deserialize<D: de::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Rows;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("rows of pressures, [[p1,...,pN],...]")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Rows, A::Error> {
                let mut rows = Vec::new();
                while let Some(Row(row)) = seq.next_element()? {
                    if rows.len() == MAX_WIRE_STEPS {
                        return Err(de::Error::custom(format!(
                            "`pressures` has more than {MAX_WIRE_STEPS} rows, the most a plan may have"
                        )));
                    }
                    rows.push(row);
                }
                Ok(Rows(rows))
            }
        }
        d.deserialize_seq(V)
    }
}

/// One row of [`Rows`].
struct Row(Vec<f64>);

impl<'de> Deserialize<'de> for Row {
    fn deserialize<D: de::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Row;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a row of pressures in bar, [p1,...,pN]")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<Row, A::Error> {
                // Four channels is the common rig: most rows need no second allocation.
                let mut row = Vec::with_capacity(4);
                while let Some(p) = seq.next_element::<f64>()? {
                    if row.len() == MAX_WIRE_CHANNELS {
                        return Err(de::Error::custom(format!(
                            "a row of `pressures` has more than {MAX_WIRE_CHANNELS} values, the most channels a rig has"
                        )));
                    }
                    row.push(p);
                }
                Ok(Row(row))
            }
        }
        d.deserialize_seq(V)
    }
}

/// `upload_plan`'s `scoring`, every part bounded: texts as ids, at most
/// [`MAX_WIRE_STEPS`] pairs, [`MAX_SCORED_TARGETS`] targets of [`MAX_TARGET_VALUES`] values.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct Scoring {
    model: Text,
    model_digest: Text,
    rule: Text,
    pairs: Pairs,
    targets: Images,
    rest: Image,
}

impl Scoring {
    fn into_scoring(self) -> PlanScoring {
        PlanScoring {
            model: self.model.0,
            model_digest: self.model_digest.0,
            rule: self.rule.0,
            pairs: self.pairs.0,
            targets: self.targets.0,
            rest: self.rest.0,
        }
    }
}

/// A bounded sequence of `T`, refused at the first element past `MAX`.
fn bounded_seq<'de, A: SeqAccess<'de>, T: Deserialize<'de>>(
    mut seq: A,
    max: usize,
    what: &str,
) -> Result<Vec<T>, A::Error> {
    let mut out = Vec::new();
    while let Some(x) = seq.next_element()? {
        if out.len() == max {
            return Err(de::Error::custom(format!("`{what}` has more than {max} entries")));
        }
        out.push(x);
    }
    Ok(out)
}

/// The scored pairs `[state, target or null]`.
struct Pairs(Vec<(usize, Option<usize>)>);

impl<'de> Deserialize<'de> for Pairs {
    fn deserialize<D: de::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Pairs;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("pairs [[state, target or null], ...]")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, seq: A) -> Result<Pairs, A::Error> {
                bounded_seq(seq, MAX_WIRE_STEPS, "scoring.pairs").map(Pairs)
            }
        }
        d.deserialize_seq(V)
    }
}

/// The target images.
struct Images(Vec<Vec<f32>>);

impl<'de> Deserialize<'de> for Images {
    fn deserialize<D: de::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Images;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("target images [[v, ...], ...]")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, seq: A) -> Result<Images, A::Error> {
                let images: Vec<Image> = bounded_seq(seq, MAX_SCORED_TARGETS, "scoring.targets")?;
                Ok(Images(images.into_iter().map(|i| i.0).collect()))
            }
        }
        d.deserialize_seq(V)
    }
}

/// One image's values in `[0, 1]`.
struct Image(Vec<f32>);

impl<'de> Deserialize<'de> for Image {
    fn deserialize<D: de::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = Image;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("an image's values [v, ...]")
            }
            fn visit_seq<A: SeqAccess<'de>>(self, seq: A) -> Result<Image, A::Error> {
                bounded_seq(seq, MAX_TARGET_VALUES, "scoring image").map(Image)
            }
        }
        d.deserialize_seq(V)
    }
}
