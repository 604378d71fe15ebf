//! What a run is scored against, carried by the run itself: the page sends it with the plan,
//! the bridge writes it into the run's recording, and `scr score RECORDING.npz` gives the
//! page's number again from the file alone (a notebook can, too: the arrays are plain npz).
//!
//! In a recording (all optional, present together):
//!
//! | key | dtype, shape | what |
//! |---|---|---|
//! | `score_info` | uint8 `(n,)` | UTF-8 JSON: `version`, `plan_id`, `model`, `model_digest`, `rule` |
//! | `score_pairs` | float64 `(P, 2)` (whole numbers) | `(state, target)`: frame `state` is scored against target `target` (-1: the rest image) |
//! | `score_targets` | float32 `(K, L)` | the target images in `[0, 1]`, `L` = channels x height x width |
//! | `score_rest` | float32 `(L,)` | the rest image in `[0, 1]` |
//! | `plan_pressures` | float64 `(T, inputs)` | the plan as uploaded, bar (`commanded_p*` is what was sent) |

use serde::{Deserialize, Serialize};

use super::npz::{ArrayData, NpzReader, NpzWriter};
use super::recording::DataError;

/// The scoring rule every current score follows ([`PlanScoring::rule`]): the mean over the
/// pairs whose frame the camera gave of the mean squared difference between the frame
/// (uint8 / 255) and the target, pixels in `[0, 1]` (`scr_core::control::pairs_mse`), the
/// control paper's image MSE.
pub const SCORING_RULE: &str = "image_mse_v1";

/// Version of the `score_info` record.
pub const SCORING_VERSION: u32 = 1;

/// Most targets a scored plan carries (the `long` preset has 20).
pub const MAX_SCORED_TARGETS: usize = 64;

/// Most values in one target image (3 channels of 64 x 64).
pub const MAX_TARGET_VALUES: usize = 3 * 64 * 64;

/// What a plan's run is scored against, as the page sends it with the plan.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlanScoring {
    /// The model the plan was made with (its file stem).
    pub model: String,
    /// Its file's digest (`scr_core::model::file::digest`): which weights made the plan.
    pub model_digest: String,
    /// How the score is computed ([`SCORING_RULE`]).
    pub rule: String,
    /// `(state, target)`: the frame after step `state - 1` (recording frame `state`) is scored
    /// against target `target`, or the rest image for `None` (the plan's evaluation pairs).
    pub pairs: Vec<(usize, Option<usize>)>,
    /// Target images in `[0, 1]`, each channels x height x width values.
    pub targets: Vec<Vec<f32>>,
    /// The rest image in `[0, 1]`.
    pub rest: Vec<f32>,
}

/// A recording's scoring: what the page sent with the plan, the plan's id and the plan itself.
#[derive(Clone, Debug, PartialEq)]
pub struct RunScoring {
    /// The id the plan was uploaded under.
    pub plan_id: String,
    /// The plan's pressures as uploaded, `(T, inputs)` row-major, bar.
    pub planned: Vec<f64>,
    /// What it is scored against.
    pub scoring: PlanScoring,
}

/// The `score_info` record.
#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Info {
    version: u32,
    plan_id: String,
    model: String,
    model_digest: String,
    rule: String,
}

impl PlanScoring {
    /// Refuses a scoring that cannot be applied to frames of `frame_len` values: an unknown
    /// rule, a pair naming a target that is not there, images of another size, too many.
    pub fn check(&self, frame_len: usize) -> Result<(), String> {
        if self.rule != SCORING_RULE {
            return Err(format!(
                "scoring rule `{}` is not known (this build scores `{SCORING_RULE}`)",
                self.rule
            ));
        }
        if self.targets.len() > MAX_SCORED_TARGETS {
            return Err(format!(
                "{} targets, at most {MAX_SCORED_TARGETS} are scored",
                self.targets.len()
            ));
        }
        for (k, t) in self.targets.iter().chain(std::iter::once(&self.rest)).enumerate() {
            if t.len() != frame_len {
                let what = if k == self.targets.len() {
                    "the rest image".to_string()
                } else {
                    format!("target {k}")
                };
                return Err(format!("{what} has {} values, the rig's frames {frame_len}", t.len()));
            }
            if t.iter().any(|v| !(0.0..=1.0).contains(v)) {
                return Err(format!("target {k} has values outside [0, 1]"));
            }
        }
        if let Some((j, t)) = self
            .pairs
            .iter()
            .find(|(_, t)| t.is_some_and(|t| t >= self.targets.len()))
        {
            return Err(format!(
                "pair ({j}, {}) names a target that is not there ({} given)",
                t.unwrap_or(0),
                self.targets.len()
            ));
        }
        Ok(())
    }

    /// The score of frames `frame(state)` (`None`: the camera gave none), by [`SCORING_RULE`].
    pub fn score<'a>(&self, frame: impl Fn(usize) -> Option<&'a [u8]>) -> Option<f64> {
        crate::control::pairs_mse(&self.pairs, &self.targets, &self.rest, frame)
            .ok()
            .flatten()
    }

    /// What holding the rest image scores at the pairs `frame` gave: the run's baseline.
    pub fn rest_score<'a>(&self, frame: impl Fn(usize) -> Option<&'a [u8]>) -> Option<f64> {
        let still: Vec<u8> = self
            .rest
            .iter()
            .map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
            .collect();
        crate::control::pairs_mse(&self.pairs, &self.targets, &self.rest, |j| {
            frame(j).map(|_| still.as_slice())
        })
        .ok()
        .flatten()
    }
}

impl RunScoring {
    /// Writes the arrays of the table above.
    pub(crate) fn write(&self, w: &mut NpzWriter, inputs: usize) -> Result<(), DataError> {
        let s = &self.scoring;
        let info = Info {
            version: SCORING_VERSION,
            plan_id: self.plan_id.clone(),
            model: s.model.clone(),
            model_digest: s.model_digest.clone(),
            rule: s.rule.clone(),
        };
        let json = serde_json::to_vec(&info).map_err(|e| DataError::Invalid {
            key: "score_info".into(),
            why: e.to_string(),
        })?;
        w.add("score_info", &[json.len()], &json)?;
        // float64 like every index array the npz reader takes (exact for any step count).
        let pairs: Vec<f64> = s
            .pairs
            .iter()
            .flat_map(|&(j, t)| [j as f64, t.map_or(-1.0, |t| t as f64)])
            .collect();
        w.add("score_pairs", &[s.pairs.len(), 2], &pairs)?;
        let l = s.rest.len();
        let targets: Vec<f32> = s.targets.iter().flatten().copied().collect();
        w.add("score_targets", &[s.targets.len(), l], &targets)?;
        w.add("score_rest", &[l], &s.rest)?;
        if let Some(steps) = self.planned.len().checked_div(inputs) {
            w.add("plan_pressures", &[steps, inputs], &self.planned)?;
        }
        Ok(())
    }

    /// Reads them, `None` when the recording has no `score_info` (a run the page did not
    /// describe, `scr record`'s, an older bridge's).
    pub(crate) fn read(r: &mut NpzReader, frame_len: usize) -> Result<Option<Self>, DataError> {
        let Some(info) = r.read_optional("score_info")? else {
            return Ok(None);
        };
        let bad = |key: &str, why: String| DataError::Invalid { key: key.into(), why };
        let ArrayData::U8(bytes) = &info.data else {
            return Err(bad(
                "score_info",
                format!("dtype {}, expected uint8 JSON", info.data.dtype_name()),
            ));
        };
        let info: Info =
            serde_json::from_slice(bytes).map_err(|e| bad("score_info", format!("not a scoring record: {e}")))?;
        if info.version != SCORING_VERSION {
            return Err(bad(
                "score_info",
                format!("version {} (this build reads {SCORING_VERSION})", info.version),
            ));
        }
        let pairs = floats(r, "score_pairs")?;
        if pairs.len() % 2 != 0 {
            return Err(bad("score_pairs", "not (P, 2)".into()));
        }
        let index = |v: f64| (v >= 0.0 && v.fract() == 0.0 && v < 1e9).then_some(v as usize);
        let pairs = pairs
            .chunks(2)
            .map(|p| {
                let j = index(p[0]).ok_or_else(|| bad("score_pairs", format!("state {}", p[0])))?;
                let t = match p[1] {
                    -1.0 => None,
                    t => Some(index(t).ok_or_else(|| bad("score_pairs", format!("target {t}")))?),
                };
                Ok((j, t))
            })
            .collect::<Result<Vec<_>, DataError>>()?;
        let to_f32 = |v: Vec<f64>| v.into_iter().map(|x| x as f32).collect::<Vec<f32>>();
        let rest = to_f32(floats(r, "score_rest")?);
        let flat = to_f32(floats(r, "score_targets")?);
        if rest.is_empty() || flat.len() % rest.len() != 0 {
            return Err(bad("score_targets", "not (K, L) with L the rest image's length".into()));
        }
        let targets = flat.chunks(rest.len()).map(<[f32]>::to_vec).collect();
        let planned = if r.contains("plan_pressures") {
            floats(r, "plan_pressures")?
        } else {
            Vec::new()
        };
        let scoring = PlanScoring {
            model: info.model,
            model_digest: info.model_digest,
            rule: info.rule,
            pairs,
            targets,
            rest,
        };
        scoring.check(frame_len).map_err(|why| bad("score_targets", why))?;
        Ok(Some(Self {
            plan_id: info.plan_id,
            planned,
            scoring,
        }))
    }
}

/// A float array's values (float32 values are exact in f64).
fn floats(r: &mut NpzReader, key: &str) -> Result<Vec<f64>, DataError> {
    let a = r.read(key)?;
    a.data.to_f64().ok_or_else(|| DataError::WrongDtype {
        key: key.into(),
        found: a.data.dtype_name().into(),
        expected: "float32 or float64".into(),
    })
}
