//! A rig with a separate camera, end to end over real sockets: the replay camera's frames
//! reach the rig status, the telemetry and the recording (`frame_ok`, `frame_time`); when
//! the camera is lost mid-run the run goes on to its end without frames and `completed`
//! says from which step.

mod common;

use common::*;
use scr_bridge::camera::{CaptureRequest, Preprocess};
use scr_bridge::rig::camera::CameraRig;
use scr_bridge::rig::twin::TwinRig;
use serde_json::{Value, json};

/// Frames the replay holds: frame `i` is a flat 64x64 image of gray `8 i`.
const REPLAYED: usize = 25;

fn replay_file(dir: &std::path::Path) -> String {
    let px: Vec<u8> = (0..REPLAYED)
        .flat_map(|i| std::iter::repeat_n((8 * i) as u8, 64 * 64))
        .collect();
    let rec = scr_core::data::Recording::new(
        scr_core::data::Frames::gray_u8(REPLAYED, 64, 64, px),
        4,
        vec![0.0; 4 * REPLAYED],
    )
    .unwrap();
    let path = dir.join("replay.npz");
    std::fs::write(&path, rec.to_npz().unwrap()).unwrap();
    format!("replay:{}", path.display())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn camera_frames_reach_telemetry_and_recording_and_a_lost_camera_leaves_the_run_open_loop() {
    let dir = tempfile::tempdir().unwrap();
    let camera = scr_bridge::camera::open(
        &replay_file(dir.path()),
        Preprocess::default(),
        CaptureRequest::default(),
    )
    .unwrap();
    let rig = CameraRig::new(Box::new(TwinRig::new(0).unwrap()), camera);
    let lab = lab_with(Box::new(rig), 60_000).await;
    let mut c = ws(lab.bridge.addr, TOKEN).await;
    send(&mut c, json!({"v":1,"type":"hello","token":TOKEN,"role":"control"})).await;
    let welcome = expect(&mut c, "welcome", 5).await;
    assert_eq!(welcome["rig"]["camera"], "replay of 25 frames 64x64", "{welcome}");
    let plan = ramp(60, 0.3);
    send(
        &mut c,
        json!({"v":1,"type":"upload_plan","plan_id":"p1","dt":0.02,"pressures":plan}),
    )
    .await;
    assert_eq!(expect(&mut c, "validation", 5).await["ok"], true);
    send(&mut c, json!({"v":1,"type":"execute","plan_id":"p1"})).await;
    let mut frames: Vec<Option<u8>> = Vec::new();
    let done = loop {
        let Some(t) = next_text(&mut c).await else {
            panic!("socket ended")
        };
        let v: Value = serde_json::from_str(t.as_str()).unwrap();
        match v["type"].as_str().unwrap() {
            "telemetry" => {
                assert_eq!(v["measured"].as_array().unwrap().len(), 4, "pressures go on");
                frames.push(v["frame"].as_array().map(|f| {
                    assert_eq!(f.len(), 1024);
                    f[0].as_u64().unwrap() as u8
                }));
            }
            "completed" => break v,
            _ => {}
        }
    };
    // The initial observation took replay frame 0, step k frame k + 1; step 24 found none.
    let want: Vec<Option<u8>> = (0..60)
        .map(|k| (k + 1 < REPLAYED).then(|| (8 * (k + 1)) as u8))
        .collect();
    assert_eq!(frames, want);
    assert_eq!(
        (done["aborted"].clone(), done["steps"].clone()),
        (json!(false), json!(60)),
        "{done}"
    );
    let lost = &done["camera_lost"];
    assert_eq!(
        (lost["step"].clone(), lost["code"].clone()),
        (json!(24), json!("camera_lost")),
        "{done}"
    );
    assert!(lost["message"].as_str().unwrap().contains("after 25 frames"), "{done}");
    // The recording says which frames are the camera's and when each was taken.
    let id = done["recording_id"].as_str().unwrap();
    let (code, npz) = http_get(lab.bridge.addr, &format!("/recordings/{id}.npz?token={TOKEN}")).await;
    assert_eq!(code, 200);
    let rec = scr_core::data::Recording::from_npz(&npz).unwrap();
    assert_eq!(rec.len(), 61);
    let ok = rec.frame_ok.as_ref().expect("frame_ok recorded");
    assert_eq!(ok.iter().filter(|&&o| o == 1).count(), REPLAYED);
    assert!(ok[..REPLAYED].iter().all(|&o| o == 1) && ok[REPLAYED..].iter().all(|&o| o == 0));
    let first_pixel = |k: usize| match &rec.frames.data {
        scr_core::data::FrameData::U8(v) => v[k * 1024],
        _ => panic!("uint8 frames"),
    };
    assert_eq!((first_pixel(0), first_pixel(24), first_pixel(25)), (0, 192, 0));
    let t = rec.frame_time.as_ref().unwrap();
    assert!(t.windows(2).all(|w| w[1] >= w[0]), "capture times never go back: {t:?}");
    // 60 steps at 50 Hz: the last frame comes about 1.2 s after the first.
    assert!((t[60] - t[0] - 1.2).abs() < 0.2, "{} s", t[60] - t[0]);
    lab.bridge.shutdown().await;
}
