//! The data format a model, a recording, a rig and a target set each carry: frame shape
//! (channels, height, width), time step and pressure inputs. Everything downstream takes it
//! from the data, never from a constant, and a mismatch is an error that names both sides.
//!
//! ```
//! use scr_core::data::format::{DataFormat, FrameShape};
//! let twin = DataFormat { frame: FrameShape::square(1, 32), dt: 0.02, inputs: 4 };
//! let ral = DataFormat { frame: FrameShape::square(3, 32), dt: 0.01667, inputs: 4 };
//! let e = ral.check_against(&twin, "the model `koopman_attn`", "the rig").unwrap_err().to_string();
//! assert!(e.contains("RGB 3x32x32") && e.contains("gray 1x32x32") && e.contains("60.0 Hz"), "{e}");
//! assert!(twin.check_against(&twin, "a", "b").is_ok());
//! ```

use serde::{Deserialize, Serialize};

/// Two time steps are the same rate when they agree to this fraction (0.5 %): 59.94 fps
/// and a model's rounded 1/60 s are one camera, 50 Hz and 60 Hz are not.
pub const DT_TOLERANCE: f64 = 0.005;

/// The shape of one camera frame, `(C, H, W)`, row 0 at the top.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameShape {
    /// Channels (1 gray, 3 RGB).
    pub channels: usize,
    /// Rows.
    pub height: usize,
    /// Columns.
    pub width: usize,
}

impl FrameShape {
    /// A square frame of `side` pixels.
    pub fn square(channels: usize, side: usize) -> Self {
        Self {
            channels,
            height: side,
            width: side,
        }
    }

    /// The square gray or RGB frame of `len` values (`side^2` or `3 side^2`); never both, as
    /// `3` is not a square. For a view that holds only the pixels.
    pub fn square_of_len(len: usize) -> Option<Self> {
        let side = |n: usize| {
            let s = (n as f64).sqrt().round() as usize;
            (s > 0 && s * s == n).then_some(s)
        };
        match (side(len), len.is_multiple_of(3)) {
            (Some(s), _) => Some(Self::square(1, s)),
            (None, true) => side(len / 3).map(|s| Self::square(3, s)),
            _ => None,
        }
    }

    /// Values per frame (`C * H * W`).
    pub fn len(&self) -> usize {
        self.channels * self.height * self.width
    }

    /// Whether a frame has no values.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// `gray`, `RGB` or `N-channel`.
    pub fn colour(&self) -> String {
        match self.channels {
            1 => "gray".into(),
            3 => "RGB".into(),
            c => format!("{c}-channel"),
        }
    }
}

impl std::fmt::Display for FrameShape {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{} {}x{}x{}", self.colour(), self.channels, self.height, self.width)
    }
}

/// Frame shape, time step and inputs: what must agree between a model and the data or rig it
/// runs on.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct DataFormat {
    /// One frame.
    pub frame: FrameShape,
    /// Time step, s.
    pub dt: f64,
    /// Pressure channels.
    pub inputs: usize,
}

/// Two data formats that do not agree, said with both sides.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{what} takes {mine}, {other} gives {theirs}: {advice}")]
pub struct FormatMismatch {
    /// The first side and its format.
    pub what: String,
    /// The first side's format, in words.
    pub mine: String,
    /// The second side.
    pub other: String,
    /// The second side's format, in words.
    pub theirs: String,
    /// What to do.
    pub advice: String,
}

impl DataFormat {
    /// Whether `dt` is this format's step (to [`DT_TOLERANCE`]).
    pub fn same_dt(&self, dt: f64) -> bool {
        (dt - self.dt).abs() <= DT_TOLERANCE * self.dt.abs().max(dt.abs())
    }

    /// `RGB 3x32x32 frames at 60.0 Hz (dt 0.01667 s), 4 inputs`.
    pub fn describe(&self) -> String {
        format!(
            "{} frames at {:.1} Hz (dt {} s), {} inputs",
            self.frame,
            1.0 / self.dt,
            self.dt,
            self.inputs
        )
    }

    /// Checks that `other` (named `other_name`) fits this format (named `name`); the error
    /// names both, what differs, and what to do about it. Never a silent resample.
    pub fn check_against(&self, other: &DataFormat, name: &str, other_name: &str) -> Result<(), FormatMismatch> {
        let advice = if self.frame != other.frame {
            "the frames differ in channels or size; use a model trained on data of this camera (scr train on its recordings) or the camera the model was trained for"
        } else if !self.same_dt(other.dt) {
            "the frame rates differ; record at the model's rate or train a model at the data's rate (nothing is resampled)"
        } else if self.inputs != other.inputs {
            "the number of pressure channels differs; use a model with one input per chamber of this rig"
        } else {
            return Ok(());
        };
        Err(FormatMismatch {
            what: name.into(),
            mine: self.describe(),
            other: other_name.into(),
            theirs: other.describe(),
            advice: advice.into(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fmt(c: usize, dt: f64, inputs: usize) -> DataFormat {
        DataFormat {
            frame: FrameShape::square(c, 32),
            dt,
            inputs,
        }
    }

    #[test]
    fn each_difference_is_named_with_both_sides() {
        let twin = fmt(1, 0.02, 4);
        let e = fmt(3, 0.02, 4)
            .check_against(&twin, "the model", "the rig")
            .unwrap_err();
        assert!(e.to_string().contains("channels or size"), "{e}");
        let e = fmt(1, 1.0 / 60.0, 4)
            .check_against(&twin, "the model", "the rig")
            .unwrap_err();
        assert!(
            e.to_string().contains("frame rates") && e.to_string().contains("50.0 Hz"),
            "{e}"
        );
        let e = fmt(1, 0.02, 3)
            .check_against(&twin, "the model", "the rig")
            .unwrap_err();
        assert!(
            e.to_string().contains("3 inputs") && e.to_string().contains("4 inputs"),
            "{e}"
        );
    }

    #[test]
    fn square_frames_are_known_by_their_length() {
        assert_eq!(FrameShape::square_of_len(1024), Some(FrameShape::square(1, 32)));
        assert_eq!(FrameShape::square_of_len(3072), Some(FrameShape::square(3, 32)));
        assert_eq!(FrameShape::square_of_len(12288), Some(FrameShape::square(3, 64)));
        assert_eq!(FrameShape::square_of_len(1000), None);
        assert_eq!(FrameShape::square_of_len(0), None);
    }

    #[test]
    fn a_camera_at_59_94_fps_is_the_60_hz_of_a_model() {
        let model = fmt(3, 0.01667, 4);
        assert!(model.check_against(&fmt(3, 1001.0 / 60000.0, 4), "m", "r").is_ok());
        assert!(model.check_against(&fmt(3, 1.0 / 55.0, 4), "m", "r").is_err());
    }
}
