//! What the robot looks like at rest, for a model: the rest observation every plan starts
//! from and the live simulator shows first.
//!
//! A model file carries its own ([`ModelConfig::rest_frame`]: training stores its recording's
//! first frame, `scr import-torch --rest-from` adds one). A file without one was trained on
//! the twin (every model written before rest frames were stored): it falls back to the twin's
//! rest frame, its training recording's. Any other model without one is refused by name.

use super::{ModelConfig, ModelError};
use crate::data::FrameShape;
use crate::twin::{Twin, TwinConfig};

/// Where a model's rest frame came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum RestSource {
    /// The model file's own.
    Model,
    /// The twin's camera at rest (an older twin-trained file without one).
    Twin,
}

/// The shape of the twin's frames (gray 32x32).
pub fn twin_frame_shape() -> FrameShape {
    FrameShape::square(1, TwinConfig::default().camera.resolution)
}

/// The twin's camera at rest, `[0, 1]` (seed 0: its noise fixed).
pub fn twin_rest_frame() -> Vec<f32> {
    match Twin::new(TwinConfig::default(), 0) {
        Ok(mut twin) => twin.observe().image.iter().map(|&v| v as f32 / 255.0).collect(),
        Err(_) => vec![0.0; twin_frame_shape().len()],
    }
}

/// The model's rest frame (`C * H * W` in `[0, 1]`) and where it came from.
pub fn rest_frame(cfg: &ModelConfig) -> Result<(Vec<f32>, RestSource), ModelError> {
    if let Some(own) = cfg.rest_frame_f32() {
        return Ok((own, RestSource::Model));
    }
    if cfg.frame_shape() == twin_frame_shape() {
        return Ok((twin_rest_frame(), RestSource::Twin));
    }
    Err(ModelError::Config(format!(
        "the model `{}` ({} frames) carries no rest frame, and it is not the twin's format: add one with `scr import-torch --rest-from FRAMES.npz`",
        cfg.name,
        cfg.frame_shape()
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn own_rest_frame_first_then_the_twins_for_gray_models_else_an_error() {
        let gray = ModelConfig::preset("koopman").unwrap();
        let (frame, from) = rest_frame(&gray).unwrap();
        assert_eq!((frame.len(), from), (1024, RestSource::Twin));
        let own = gray.clone().with_rest_frame(&vec![0.5; 1024]).unwrap();
        let (frame, from) = rest_frame(&own).unwrap();
        assert_eq!(from, RestSource::Model);
        assert!(frame.iter().all(|&v| (v - 128.0 / 255.0).abs() < 1e-6));
        let mut rgb = gray.clone();
        rgb.channels = 3;
        let e = rest_frame(&rgb).unwrap_err().to_string();
        assert!(e.contains("RGB 3x32x32") && e.contains("--rest-from"), "{e}");
        // A rest frame of another shape is refused when it is stored.
        assert!(
            gray.with_rest_frame(&[0.0; 3072])
                .unwrap_err()
                .to_string()
                .contains("rest_frame")
        );
    }
}
