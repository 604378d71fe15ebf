//! A rig with a separate camera: the serial pressure controller (which has none) joined to
//! a [`Camera`], or any rig whose own frames a replay replaces. Each measurement gets the
//! camera's newest frame; when the camera fails the run goes on, open loop, with no frame
//! from that step (`Sample::camera_error` says why, and the stream reports the step).

use crate::camera::Camera;

use super::{Rig, RigError, RigInfo, Sample};

/// A rig and a camera, driven as one.
pub struct CameraRig {
    rig: Box<dyn Rig>,
    camera: Box<dyn Camera>,
    /// Whether the last poll failed (so a failure is logged once, not every step).
    failing: bool,
}

impl CameraRig {
    /// Joins `camera` to `rig`.
    pub fn new(rig: Box<dyn Rig>, camera: Box<dyn Camera>) -> Self {
        Self {
            rig,
            camera,
            failing: false,
        }
    }

    /// Puts the camera's newest frame into `s`, or why there is none.
    fn add_frame(&mut self, s: &mut Sample) {
        match self.camera.latest() {
            Ok(f) => {
                if self.failing {
                    tracing::info!("camera frames are back");
                }
                self.failing = false;
                s.frame = Some(f.pixels);
                s.frame_stamp = Some(f.stamp);
                s.camera_error = None;
            }
            Err(e) => {
                if !self.failing {
                    tracing::warn!("{e}: streaming goes on without frames");
                }
                self.failing = true;
                s.frame = None;
                s.frame_stamp = None;
                s.camera_error = Some(e);
            }
        }
    }
}

impl Rig for CameraRig {
    fn info(&self) -> RigInfo {
        // The camera's frames are the models' gray 32x32 (`crate::camera`).
        RigInfo {
            camera: Some(self.camera.describe()),
            frame: Some(scr_core::data::FrameShape::square(1, crate::camera::FRAME_SIDE)),
            ..self.rig.info()
        }
    }

    fn tick(&mut self, setpoint: &[f64]) -> Result<Sample, RigError> {
        let mut s = self.rig.tick(setpoint)?;
        self.add_frame(&mut s);
        Ok(s)
    }

    fn vent(&mut self) -> Result<(), RigError> {
        self.rig.vent()
    }

    fn observe(&mut self) -> Result<Sample, RigError> {
        let mut s = self.rig.observe()?;
        self.add_frame(&mut s);
        Ok(s)
    }

    fn settle(&mut self) -> Result<(), RigError> {
        self.rig.settle()
    }

    fn check(&mut self) -> Result<(), RigError> {
        self.rig.check()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{CameraError, CameraFrame};
    use crate::rig::twin::TwinRig;
    use std::time::Instant;

    /// Frames 0, 1, 2, ... then lost after `frames`.
    struct Counting {
        served: u8,
        frames: u8,
    }

    impl Camera for Counting {
        fn describe(&self) -> String {
            "counting".into()
        }
        fn latest(&mut self) -> Result<CameraFrame, CameraError> {
            if self.served == self.frames {
                return Err(CameraError::Lost("unplugged".into()));
            }
            self.served += 1;
            Ok(CameraFrame {
                pixels: vec![self.served; 32 * 32],
                stamp: Instant::now(),
            })
        }
    }

    #[test]
    fn the_cameras_frames_replace_the_rigs_until_it_is_lost_and_the_pressures_go_on() {
        let twin = TwinRig::new(0).unwrap();
        let mut rig = CameraRig::new(Box::new(twin), Box::new(Counting { served: 0, frames: 2 }));
        assert_eq!(rig.info().camera.as_deref(), Some("counting"));
        assert_eq!(rig.info().kind, "twin");
        let s0 = rig.observe().unwrap();
        assert_eq!(s0.frame.as_deref(), Some(&[1u8; 1024][..]));
        let s1 = rig.tick(&[0.1; 4]).unwrap();
        assert_eq!(s1.frame.as_deref(), Some(&[2u8; 1024][..]));
        assert!(s1.frame_stamp.is_some() && s1.camera_error.is_none());
        let s2 = rig.tick(&[0.1; 4]).unwrap();
        assert_eq!(s2.frame, None);
        assert_eq!(s2.camera_error.as_ref().map(|e| e.code()), Some("camera_lost"));
        assert_eq!(s2.measured.len(), 4, "the rig's measurement still comes");
    }
}
