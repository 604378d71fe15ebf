//! Camera sources for rigs without a camera of their own (the serial pressure controller):
//! a V4L2 device (`v4l2:/dev/video0`, cargo feature `v4l2`, Linux) or a replay of an npz
//! recording's frames (`replay:FILE.npz`, to test the whole path without a camera). Each
//! frame is converted to gray, cropped, rotated and resized to the models' 32x32
//! ([`pixels`]), stamped on the bridge's clock, and joined to the rig's measurement by
//! [`crate::rig::camera::CameraRig`], so it reaches the telemetry, the closed loop and the
//! recording like the twin's frames.
//!
//! ```text
//! scr-bridge --rig serial --serial-port /dev/ttyUSB0 --camera v4l2:/dev/video0 --camera-crop 80,0,480,480
//! scr-bridge --rig twin --camera replay:recordings/run.npz
//! ```

pub mod pixels;
pub mod replay;
#[cfg(all(feature = "v4l2", target_os = "linux"))]
pub mod v4l2;

use std::time::Instant;

pub use pixels::{Crop, PixelFormat, Preprocess};

/// Camera side of the frames of the bridge's own cameras and of a rig without one.
pub const FRAME_SIDE: usize = 32;

/// A camera failure. The codes are stable (`camera_lost`, `camera_format`, `camera_size`,
/// `camera_open`): they reach the client in `completed.camera_lost`.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// The camera cannot be opened or configured.
    #[error("cannot open the camera: {0}")]
    Open(String),
    /// The camera stopped delivering frames.
    #[error("camera lost: {0}")]
    Lost(String),
    /// A frame that cannot be read (pixel format, buffer size, codec).
    #[error("unreadable camera frame: {0}")]
    Format(String),
    /// A frame of the wrong size (for the negotiated format or the crop).
    #[error("camera frame of the wrong size: {0}")]
    Size(String),
}

impl CameraError {
    /// The stable code of this failure.
    pub fn code(&self) -> &'static str {
        match self {
            Self::Open(_) => "camera_open",
            Self::Lost(_) => "camera_lost",
            Self::Format(_) => "camera_format",
            Self::Size(_) => "camera_size",
        }
    }
}

/// One preprocessed frame.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraFrame {
    /// `side x side` gray values, row 0 at the top (the robot's base).
    pub pixels: Vec<u8>,
    /// When it was captured, on the bridge's clock.
    pub stamp: Instant,
}

/// A source of frames, polled once per 20 ms step by the streaming thread.
pub trait Camera: Send {
    /// What it is, for the rig status (e.g. `v4l2 /dev/video0 YUYV 640x480`).
    fn describe(&self) -> String;
    /// The newest frame (a camera slower than 50 Hz repeats one, with its own stamp), or
    /// why there is none. Never blocks for longer than a fraction of a step.
    fn latest(&mut self) -> Result<CameraFrame, CameraError>;
}

/// Opens the camera of a `--camera` value: `v4l2:DEVICE` or `replay:FILE.npz`.
pub fn open(spec: &str, preprocess: Preprocess, capture: CaptureRequest) -> Result<Box<dyn Camera>, CameraError> {
    match spec.split_once(':') {
        Some(("replay", path)) => {
            let bytes = std::fs::read(path)
                .map_err(|e| CameraError::Open(format!("cannot read the replay recording {path}: {e}")))?;
            Ok(Box::new(
                replay::ReplayCamera::from_npz(&bytes, preprocess)
                    .map_err(|e| CameraError::Open(format!("replay {path}: {e}")))?,
            ))
        }
        Some(("v4l2", device)) => open_v4l2(device, preprocess, capture),
        _ => Err(CameraError::Open(format!(
            "`{spec}` is not a camera: use v4l2:/dev/videoN or replay:FILE.npz"
        ))),
    }
}

/// What to ask a V4L2 device for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CaptureRequest {
    /// Requested width and height (the driver picks the nearest it has).
    pub size: (u32, u32),
    /// A pixel format, or the first of GREY, YUYV, MJPEG, RGB24 the device offers.
    pub format: Option<PixelFormat>,
}

impl Default for CaptureRequest {
    fn default() -> Self {
        Self {
            size: (640, 480),
            format: None,
        }
    }
}

#[cfg(all(feature = "v4l2", target_os = "linux"))]
fn open_v4l2(device: &str, preprocess: Preprocess, capture: CaptureRequest) -> Result<Box<dyn Camera>, CameraError> {
    Ok(Box::new(v4l2::V4l2Camera::open(device, preprocess, capture)?))
}

#[cfg(not(all(feature = "v4l2", target_os = "linux")))]
fn open_v4l2(device: &str, _: Preprocess, _: CaptureRequest) -> Result<Box<dyn Camera>, CameraError> {
    Err(CameraError::Open(format!(
        "{device}: this scr-bridge was built without V4L2 capture (Linux only, cargo feature `v4l2`)"
    )))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unknown_source_is_refused_with_the_two_forms() {
        let e = open("usb0", Preprocess::default(), CaptureRequest::default())
            .err()
            .unwrap();
        assert_eq!(e.code(), "camera_open");
        assert!(e.to_string().contains("v4l2:/dev/videoN or replay:FILE.npz"), "{e}");
        let e = open(
            "replay:/nonexistent/run.npz",
            Preprocess::default(),
            CaptureRequest::default(),
        )
        .err()
        .unwrap();
        assert!(e.to_string().contains("/nonexistent/run.npz"), "{e}");
    }

    #[cfg(all(feature = "v4l2", target_os = "linux"))]
    #[test]
    fn a_missing_v4l2_device_is_refused_by_name() {
        let e = open(
            "v4l2:/dev/video-nonexistent",
            Preprocess::default(),
            CaptureRequest::default(),
        )
        .err()
        .unwrap();
        assert_eq!(e.code(), "camera_open");
        assert!(e.to_string().contains("/dev/video-nonexistent"), "{e}");
    }
}
