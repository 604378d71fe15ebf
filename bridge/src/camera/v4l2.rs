//! V4L2 capture (Linux lab PCs, cargo feature `v4l2`) through `linuxvideo`, a pure-Rust
//! V4L2 binding (no libv4l, no bindgen at build time).
//!
//! A capture thread dequeues every buffer the driver fills, converts it
//! ([`super::pixels`]) and keeps only the newest frame; the streaming thread takes that
//! frame each step without waiting, so a 30 fps camera never slows the 50 Hz stream (a
//! frame then appears in two steps, with its one capture stamp). A device that stops
//! delivering (unplugged, driver error) is reported as lost after [`STALE`]. Dropping the
//! camera (the rig closing, a failed start) stops the thread at its next buffer, which closes
//! the device.

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use linuxvideo::format::{PixFormat, PixelFormat as Fourcc};
use linuxvideo::{BufType, Device};

use super::pixels::{self, PixelFormat, Preprocess};
use super::{Camera, CameraError, CameraFrame, CaptureRequest};

/// A frame older than this means the camera is gone (several frames at any usual rate).
pub const STALE: Duration = Duration::from_millis(500);
/// How long start-up waits for the first frame.
const FIRST_FRAME: Duration = Duration::from_secs(3);
/// The formats tried, best first: gray needs no conversion, YUYV is a byte pick, MJPEG a
/// decode.
const PREFERENCE: [PixelFormat; 4] = [
    PixelFormat::Grey,
    PixelFormat::Yuyv,
    PixelFormat::Mjpeg,
    PixelFormat::Rgb24,
];

/// What the capture thread shares with the streaming thread.
#[derive(Default)]
struct Shared {
    newest: Option<CameraFrame>,
    failed: Option<CameraError>,
    /// Set when the camera is dropped: the thread returns instead of dequeuing again.
    stop: bool,
}

/// A V4L2 capture device.
pub struct V4l2Camera {
    shared: Arc<Mutex<Shared>>,
    description: String,
}

impl V4l2Camera {
    /// Opens `device`, negotiates a format and size, starts capturing and waits for the
    /// first frame (which must survive the preprocessing: a crop that does not fit is
    /// refused here).
    pub fn open(device: &str, preprocess: Preprocess, req: CaptureRequest) -> Result<Self, CameraError> {
        let open_err = |e: std::io::Error| CameraError::Open(format!("{device}: {e}"));
        let dev = Device::open(Path::new(device)).map_err(open_err)?;
        let offered: Vec<[u8; 4]> = dev
            .formats(BufType::VIDEO_CAPTURE)
            .map(|f| f.map(|f| f.pixel_format().as_fourcc()))
            .collect::<std::io::Result<_>>()
            .map_err(open_err)?;
        let format =
            choose_format(&offered, req.format).map_err(|why| CameraError::Open(format!("{device}: {why}")))?;
        let capture = dev
            .video_capture(PixFormat::new(
                req.size.0,
                req.size.1,
                Fourcc::from_fourcc(format.fourcc()),
            ))
            .map_err(open_err)?;
        let got = capture.format();
        let (w, h, stride) = (
            got.width() as usize,
            got.height() as usize,
            got.bytes_per_line() as usize,
        );
        let got_format = PixelFormat::from_fourcc(got.pixel_format().as_fourcc()).ok_or_else(|| {
            CameraError::Open(format!(
                "{device}: the driver switched to an unsupported format {}",
                got.pixel_format()
            ))
        })?;
        let stream = capture.into_stream().map_err(open_err)?;
        // From here the device belongs to the capture thread; `Drop` tells it to let go.
        let description = format!(
            "v4l2 {device} {} {w}x{h}",
            String::from_utf8_lossy(&got_format.fourcc())
        );
        let shared = Arc::new(Mutex::new(Shared::default()));
        let thread_shared = shared.clone();
        std::thread::Builder::new()
            .name("scr-camera".into())
            .spawn(move || dequeue_loop(stream, got_format, (w, h, stride), preprocess, thread_shared))
            .map_err(|e| CameraError::Open(format!("cannot start the capture thread: {e}")))?;
        let cam = Self { shared, description };
        cam.wait_first_frame(device)?;
        tracing::info!("camera: {}", cam.description);
        Ok(cam)
    }

    fn wait_first_frame(&self, device: &str) -> Result<(), CameraError> {
        let start = Instant::now();
        while start.elapsed() < FIRST_FRAME {
            let s = self.shared.lock().unwrap_or_else(|p| p.into_inner());
            if let Some(e) = &s.failed {
                return Err(e.clone());
            }
            if s.newest.is_some() {
                return Ok(());
            }
            drop(s);
            std::thread::sleep(Duration::from_millis(20));
        }
        Err(CameraError::Open(format!(
            "{device} delivered no frame in {FIRST_FRAME:?}"
        )))
    }
}

/// The format to capture in: the requested one if the device offers it, else the first of
/// [`PREFERENCE`] it offers.
fn choose_format(offered: &[[u8; 4]], wanted: Option<PixelFormat>) -> Result<PixelFormat, String> {
    let has = |f: PixelFormat| offered.contains(&f.fourcc()) || (f == PixelFormat::Mjpeg && offered.contains(b"JPEG"));
    let names = || {
        offered
            .iter()
            .map(|c| String::from_utf8_lossy(c).into_owned())
            .collect::<Vec<_>>()
            .join(", ")
    };
    match wanted {
        Some(f) if has(f) => Ok(f),
        Some(f) => Err(format!("{f:?} is not offered (the device has {})", names())),
        None => PREFERENCE
            .into_iter()
            .find(|&f| has(f))
            .ok_or_else(|| format!("none of GREY, YUYV, MJPG, RGB3 is offered (the device has {})", names())),
    }
}

/// One dequeued buffer, converted: a frame, a frame to skip, or the device's failure.
type Dequeued = std::io::Result<Result<CameraFrame, CameraError>>;

/// Dequeues buffers from `stream`, each converted and preprocessed.
fn dequeue_loop(
    mut stream: linuxvideo::stream::ReadStream,
    format: PixelFormat,
    (w, h, stride): (usize, usize, usize),
    preprocess: Preprocess,
    shared: Arc<Mutex<Shared>>,
) {
    let next = move || -> Dequeued {
        stream.dequeue(|buf| {
            let stamp = Instant::now();
            Ok(pixels::to_gray(format, w, h, stride, &buf)
                .and_then(|g| preprocess.apply(&g))
                .map(|pixels| CameraFrame { pixels, stamp }))
        })
    };
    capture_loop(next, &shared);
}

/// Takes frames from `next` until the device fails or the camera is dropped; each becomes
/// the newest frame. Apart from the device so that stopping is tested without one.
fn capture_loop(mut next: impl FnMut() -> Dequeued, shared: &Mutex<Shared>) {
    while !shared.lock().unwrap_or_else(|p| p.into_inner()).stop {
        let frame = next();
        let mut s = shared.lock().unwrap_or_else(|p| p.into_inner());
        match frame {
            Ok(Ok(f)) => s.newest = Some(f),
            // One unreadable frame (a torn MJPEG) is skipped; the stale check catches a run of them.
            Ok(Err(e)) => tracing::warn!("camera frame skipped: {e}"),
            Err(e) => {
                s.failed = Some(CameraError::Lost(format!("the device failed: {e}")));
                return;
            }
        }
    }
}

impl Drop for V4l2Camera {
    /// Stops the capture thread: it finishes the buffer it waits for (one frame time at most
    /// while the camera delivers; a dead device has already ended it) and closes the device.
    /// Not joined, so a driver that hangs cannot hang the bridge's shutdown.
    fn drop(&mut self) {
        self.shared.lock().unwrap_or_else(|p| p.into_inner()).stop = true;
    }
}

impl Camera for V4l2Camera {
    fn describe(&self) -> String {
        self.description.clone()
    }

    fn latest(&mut self) -> Result<CameraFrame, CameraError> {
        let s = self.shared.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(e) = &s.failed {
            return Err(e.clone());
        }
        match &s.newest {
            Some(f) if f.stamp.elapsed() <= STALE => Ok(f.clone()),
            Some(f) => Err(CameraError::Lost(format!("no frame for {:.0?}", f.stamp.elapsed()))),
            None => Err(CameraError::Lost("no frame yet".into())),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The capture thread ends once the camera is dropped (before the fix it dequeued
    /// forever and kept the device open after the rig closed), and a failing device ends it
    /// with the failure recorded.
    #[test]
    fn the_capture_loop_stops_when_the_camera_is_dropped_or_the_device_fails() {
        let shared = Arc::new(Mutex::new(Shared::default()));
        let (thread_shared, frames) = (shared.clone(), Arc::new(std::sync::atomic::AtomicUsize::new(0)));
        let counted = frames.clone();
        let worker = std::thread::spawn(move || {
            capture_loop(
                || {
                    std::thread::sleep(Duration::from_millis(5));
                    counted.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
                    Ok(Ok(CameraFrame {
                        pixels: vec![7; 4],
                        stamp: Instant::now(),
                    }))
                },
                &thread_shared,
            )
        });
        let cam = V4l2Camera {
            shared: shared.clone(),
            description: "fake".into(),
        };
        let start = Instant::now();
        while shared.lock().unwrap().newest.is_none() {
            assert!(start.elapsed() < Duration::from_secs(5), "no frame arrived");
            std::thread::sleep(Duration::from_millis(1));
        }
        drop(cam);
        let start = Instant::now();
        while !worker.is_finished() {
            assert!(
                start.elapsed() < Duration::from_secs(5),
                "the capture thread still runs after the camera was dropped"
            );
            std::thread::sleep(Duration::from_millis(1));
        }
        worker.join().unwrap();
        let at_stop = frames.load(std::sync::atomic::Ordering::SeqCst);
        std::thread::sleep(Duration::from_millis(30));
        assert_eq!(
            frames.load(std::sync::atomic::Ordering::SeqCst),
            at_stop,
            "frames taken after stopping"
        );

        let failing = Mutex::new(Shared::default());
        capture_loop(|| Err(std::io::Error::other("unplugged")), &failing);
        let e = failing.lock().unwrap().failed.clone().expect("failure recorded");
        assert!(e.to_string().contains("unplugged"), "{e}");
    }

    #[test]
    fn the_best_offered_format_is_chosen_and_a_missing_one_named() {
        assert_eq!(choose_format(&[*b"MJPG", *b"YUYV"], None), Ok(PixelFormat::Yuyv));
        assert_eq!(choose_format(&[*b"JPEG"], None), Ok(PixelFormat::Mjpeg));
        assert_eq!(
            choose_format(&[*b"MJPG", *b"YUYV"], Some(PixelFormat::Mjpeg)),
            Ok(PixelFormat::Mjpeg)
        );
        let e = choose_format(&[*b"YUYV"], Some(PixelFormat::Grey)).unwrap_err();
        assert!(e.contains("Grey is not offered") && e.contains("YUYV"), "{e}");
        let e = choose_format(&[*b"H264"], None).unwrap_err();
        assert!(e.contains("H264"), "{e}");
    }
}
