//! A camera that replays a recording's frames, one per step, through the same
//! preprocessing as a real camera: the whole camera path (rig status, telemetry, closed
//! loop, recording, a camera that disappears mid-run) without a camera. When the frames run
//! out the camera is lost, as a camera unplugged mid-run would be.

use std::time::Instant;

use scr_core::data::{FrameData, Recording};

use super::pixels::{GrayImage, Preprocess};
use super::{Camera, CameraError, CameraFrame};

/// Frames of a recording, served in order.
#[derive(Debug)]
pub struct ReplayCamera {
    frames: Vec<GrayImage>,
    next: usize,
    preprocess: Preprocess,
}

impl ReplayCamera {
    /// The frames of an npz recording (uint8 gray, any size: they are preprocessed like a
    /// camera's). The first frame is preprocessed here, so a crop that does not fit is
    /// refused at start-up rather than mid-run.
    pub fn from_npz(bytes: &[u8], preprocess: Preprocess) -> Result<Self, CameraError> {
        let rec = Recording::from_npz(bytes).map_err(|e| CameraError::Format(e.to_string()))?;
        let f = &rec.frames;
        let FrameData::U8(data) = &f.data else {
            return Err(CameraError::Format(
                "replay needs uint8 `images` (these are float)".into(),
            ));
        };
        if f.channels != 1 {
            return Err(CameraError::Format(format!(
                "replay needs grayscale `images`, these have {} channels",
                f.channels
            )));
        }
        let frames: Vec<GrayImage> = data
            .chunks(f.frame_len())
            .map(|px| GrayImage {
                width: f.width,
                height: f.height,
                pixels: px.to_vec(),
            })
            .collect();
        let first = frames
            .first()
            .ok_or_else(|| CameraError::Format("the recording has no frames".into()))?;
        preprocess.apply(first)?;
        Ok(Self {
            frames,
            next: 0,
            preprocess,
        })
    }

    /// Frames left to serve.
    pub fn remaining(&self) -> usize {
        self.frames.len() - self.next
    }
}

impl Camera for ReplayCamera {
    fn describe(&self) -> String {
        let f = &self.frames[0];
        format!("replay of {} frames {}x{}", self.frames.len(), f.width, f.height)
    }

    fn latest(&mut self) -> Result<CameraFrame, CameraError> {
        let img = self
            .frames
            .get(self.next)
            .ok_or_else(|| CameraError::Lost(format!("the replay ended after {} frames", self.frames.len())))?;
        self.next += 1;
        Ok(CameraFrame {
            pixels: self.preprocess.apply(img)?,
            stamp: Instant::now(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Crop;
    use scr_core::data::Frames;

    fn recording(n: usize, side: usize) -> Vec<u8> {
        let px: Vec<u8> = (0..n * side * side).map(|i| (i / (side * side) * 10) as u8).collect();
        Recording::new(Frames::gray_u8(n, side, side, px), 4, vec![0.0; 4 * n])
            .unwrap()
            .to_npz()
            .unwrap()
    }

    #[test]
    fn serves_each_frame_once_then_is_lost() {
        let mut cam = ReplayCamera::from_npz(&recording(3, 64), Preprocess::default()).unwrap();
        assert_eq!(cam.describe(), "replay of 3 frames 64x64");
        for k in 0..3 {
            let f = cam.latest().unwrap();
            assert_eq!(f.pixels.len(), 32 * 32);
            assert!(f.pixels.iter().all(|&v| v == (k * 10) as u8), "frame {k}");
        }
        let e = cam.latest().unwrap_err();
        assert_eq!(e.code(), "camera_lost");
        assert!(e.to_string().contains("after 3 frames"), "{e}");
    }

    #[test]
    fn a_crop_that_does_not_fit_is_refused_at_start_up() {
        let p = Preprocess {
            crop: Some(Crop {
                x: 10,
                y: 0,
                width: 32,
                height: 32,
            }),
            ..Preprocess::default()
        };
        let e = ReplayCamera::from_npz(&recording(2, 32), p).unwrap_err();
        assert_eq!(e.code(), "camera_size");
        assert!(e.to_string().contains("32x32"), "{e}");
        let e = ReplayCamera::from_npz(b"not an npz", Preprocess::default()).unwrap_err();
        assert_eq!(e.code(), "camera_format");
    }
}
