//! Recordings: the authors' layouts, our extras, determinism, and a clear error naming the
//! key for every kind of bad file.

use scr_core::data::{
    BAR_PER_ATM, DataError, FrameData, Frames, Layout, NpzWriter, RAL_DT, Recording, StaticSetParams, derive_static_set,
};
use scr_core::twin::TwinConfig;
use scr_core::twin::recorder::{RecordSpec, RecordingKind, SMOOTH_REST_FRAMES, STEPS_REST_FRAMES, film, record};

fn short(kind: RecordingKind, minutes: f64, seed: u64) -> Recording {
    let spec = RecordSpec::minutes(kind, minutes, seed).unwrap();
    record(&TwinConfig::default(), &spec, &mut |_, _| {}).unwrap()
}

#[test]
fn smooth_recording_has_the_authors_layout_and_round_trips() {
    let rec = short(RecordingKind::Smooth, 0.5, 1);
    assert_eq!(rec.len(), 1500);
    assert_eq!((rec.frames.channels, rec.frames.height, rec.frames.width), (1, 32, 32));
    assert!(matches!(rec.frames.data, FrameData::U8(_)));
    // At least 5 s of rest first, then a running clock.
    let t = rec.trajectory_time.as_ref().unwrap();
    assert!(rec.rest_frames() >= 250 && rec.rest_frames() == SMOOTH_REST_FRAMES);
    assert!(
        t[SMOOTH_REST_FRAMES..]
            .windows(2)
            .all(|w| (w[1] - w[0] - 0.02).abs() < 1e-9)
    );
    // Commands in 0..0.86 bar; measured pressure follows them with lag and noise.
    let cmd = rec.commanded.as_ref().unwrap();
    assert!(cmd.iter().all(|v| (0.0..=0.86).contains(v)));
    let rest_p: Vec<f64> = (0..SMOOTH_REST_FRAMES).map(|i| rec.pressure_at(i)[0]).collect();
    let mean_rest = rest_p.iter().sum::<f64>() / rest_p.len() as f64;
    assert!((mean_rest - 0.001).abs() < 0.001, "rest pressure {mean_rest}");
    let bytes = rec.to_npz().unwrap();
    let back = Recording::from_npz(&bytes).unwrap();
    assert_eq!(back, rec);
    assert_eq!(back.layout, Layout::ScrMatch2);
    // Ground truth is there: the tip is the last backbone point.
    let bb = back.backbone.as_ref().unwrap();
    let tip = back.tip.as_ref().unwrap();
    let last = (bb.points - 1) * 2;
    assert!((bb.xy[last] as f64 - tip[0]).abs() < 1e-6 && (bb.xy[last + 1] as f64 - tip[1]).abs() < 1e-6);
}

#[test]
fn step_recording_rests_then_holds_setpoints_for_18_s() {
    let rec = short(RecordingKind::Steps, 1.3, 2);
    assert_eq!(rec.rest_frames(), STEPS_REST_FRAMES);
    let cmd = rec.commanded.as_ref().unwrap();
    let row = |i: usize| &cmd[i * 4..i * 4 + 4];
    assert!(row(0).iter().all(|&v| v == 0.0));
    assert!((STEPS_REST_FRAMES..STEPS_REST_FRAMES + 900).all(|i| row(i) == row(STEPS_REST_FRAMES)));
    assert_ne!(row(STEPS_REST_FRAMES), row(STEPS_REST_FRAMES + 900));
    // By the end of a hold the measured pressure has settled on the command.
    let end = STEPS_REST_FRAMES + 899;
    for c in 0..4 {
        assert!((rec.pressure_at(end)[c] - row(end)[c]).abs() < 0.015);
    }
}

#[test]
fn same_seed_gives_identical_bytes() {
    let a = short(RecordingKind::Smooth, 0.1, 9).to_npz().unwrap();
    let b = short(RecordingKind::Smooth, 0.1, 9).to_npz().unwrap();
    let c = short(RecordingKind::Smooth, 0.1, 10).to_npz().unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
}

/// Replaying a recording's commands on the twin with its seed films the same run again,
/// frame for frame (the commands land on the frames they were sent at); with another seed
/// the commands and the time base are the same and the noise is not.
#[test]
fn a_replay_of_the_commands_films_the_same_run() {
    let rec = short(RecordingKind::Steps, 0.1, 4);
    let cmd = rec.commanded.clone().unwrap();
    let commands: Vec<[f64; 4]> = cmd.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect();
    let time = rec.trajectory_time.clone().unwrap();
    let again = film(&TwinConfig::default(), 4, &commands, time.clone(), &mut |_, _| {}).unwrap();
    assert_eq!(again.to_npz().unwrap(), rec.to_npz().unwrap());
    let other = film(&TwinConfig::default(), 5, &commands, time, &mut |_, _| {}).unwrap();
    assert_eq!(other.commanded, rec.commanded);
    assert_eq!(other.trajectory_time, rec.trajectory_time);
    assert_ne!(other.pressure, rec.pressure);
}

#[test]
fn a_replay_of_bad_commands_is_refused_with_the_reason() {
    let cfg = TwinConfig::default();
    let two = [[0.1; 4]; 2];
    let err =
        |commands: &[[f64; 4]], time: Vec<f64>| film(&cfg, 0, commands, time, &mut |_, _| {}).unwrap_err().to_string();
    assert!(
        err(&two[..1], vec![0.0]).contains("1 commands: at least 2 frames"),
        "{}",
        err(&two[..1], vec![0.0])
    );
    assert!(err(&two, vec![0.0]).contains("1 trajectory times for 2 commands"));
    let mut bad = two;
    bad[1][2] = f64::NAN;
    assert!(err(&bad, vec![0.0, 0.02]).contains("the command of frame 1 is not finite"));
}

#[test]
fn bad_durations_are_rejected() {
    for m in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e-6] {
        let err = RecordSpec::minutes(RecordingKind::Smooth, m, 0).unwrap_err();
        assert!(err.to_string().contains("duration"), "{m}: {err}");
    }
}

/// Builds an npz with the given arrays; `None` data means "omit".
fn npz(n: usize, edit: impl FnOnce(&mut NpzWriter, usize)) -> Vec<u8> {
    let mut w = NpzWriter::new();
    edit(&mut w, n);
    w.finish().unwrap()
}

fn good_arrays(w: &mut NpzWriter, n: usize, skip: &str) {
    if skip != "images" {
        w.add("images", &[n, 32, 32], &vec![7u8; n * 1024]).unwrap();
    }
    for k in 1..=4 {
        let key = format!("p{k}");
        if skip != key {
            w.add(&key, &[n], &vec![0.1 * k as f64; n]).unwrap();
        }
    }
    if skip != "trajectory_time" {
        w.add(
            "trajectory_time",
            &[n],
            &(0..n).map(|i| i as f64 * 0.02).collect::<Vec<_>>(),
        )
        .unwrap();
    }
}

fn load_err(bytes: &[u8]) -> String {
    Recording::from_npz(bytes).unwrap_err().to_string()
}

#[test]
fn every_loader_error_names_the_key() {
    let n = 10;
    // Missing keys.
    let e = load_err(&npz(n, |w, n| good_arrays(w, n, "images")));
    assert!(e.contains("missing array `images`") && e.contains("p1"), "{e}");
    let e = load_err(&npz(n, |w, n| good_arrays(w, n, "p1")));
    assert!(e.contains("missing array `p1`"), "{e}");
    // Wrong dtypes.
    let e = load_err(&npz(n, |w, n| {
        good_arrays(w, n, "images");
        w.add("images", &[n, 32, 32], &vec![1i32; n * 1024]).unwrap();
    }));
    assert!(e.contains("`images`") && e.contains("int32"), "{e}");
    let e = load_err(&npz(n, |w, n| {
        good_arrays(w, n, "p2");
        w.add("p2", &[n], &vec![1u8; n]).unwrap();
    }));
    assert!(e.contains("`p2`") && e.contains("uint8") && e.contains("float"), "{e}");
    // Wrong shapes and mismatched lengths.
    let e = load_err(&npz(n, |w, n| {
        good_arrays(w, n, "images");
        w.add("images", &[n, 32], &vec![1u8; n * 32]).unwrap();
    }));
    assert!(e.contains("`images`") && e.contains("shape"), "{e}");
    let e = load_err(&npz(n, |w, n| {
        good_arrays(w, n, "p3");
        w.add("p3", &[n - 1], &vec![0.0f64; n - 1]).unwrap();
    }));
    assert!(e.contains("`p3`") && e.contains("9") && e.contains("10"), "{e}");
    let e = load_err(&npz(n, |w, n| {
        good_arrays(w, n, "trajectory_time");
        w.add("trajectory_time", &[n + 2], &vec![0.0f64; n + 2]).unwrap();
    }));
    assert!(e.contains("`trajectory_time`"), "{e}");
    // NaN pressure.
    let e = load_err(&npz(n, |w, n| {
        good_arrays(w, n, "p4");
        let mut v = vec![0.2f64; n];
        v[6] = f64::NAN;
        w.add("p4", &[n], &v).unwrap();
    }));
    assert!(e.contains("`p4`") && e.contains("index 6"), "{e}");
}

#[test]
fn truncated_and_corrupt_files_are_reported() {
    let rec = short(RecordingKind::Smooth, 0.05, 3);
    let bytes = rec.to_npz().unwrap();
    for cut in [0, 10, bytes.len() / 3, bytes.len() - 30, bytes.len() - 1] {
        let e = load_err(&bytes[..cut]);
        assert!(e.contains("truncated or corrupt"), "cut at {cut}: {e}");
    }
    // Damage inside one member's compressed data: the error names that member.
    let name = b"p2.npy";
    let at = bytes.windows(name.len()).position(|w| w == name).unwrap();
    let mut bad = bytes.clone();
    for b in &mut bad[at + name.len() + 8..at + name.len() + 40] {
        *b ^= 0x5a;
    }
    let e = load_err(&bad);
    assert!(e.contains("`p2`") && e.contains("truncated or corrupt"), "{e}");
}

#[test]
fn reads_the_ral_layout_in_bar() {
    let (n, r) = (5usize, 16usize);
    let img: Vec<f32> = (0..n * 3 * r * r).map(|i| (i % 255) as f32 / 255.0).collect();
    let atm: Vec<f64> = (0..n).map(|i| 0.1 * i as f64).collect();
    let bytes = npz(n, |w, n| {
        w.add("images", &[n, 3, r, r], &img).unwrap();
        for k in 1..=4 {
            w.add(&format!("p{k}"), &[n], &atm).unwrap();
        }
    });
    let rec = Recording::from_npz(&bytes).unwrap();
    assert_eq!(rec.layout, Layout::Ral);
    assert_eq!((rec.frames.channels, rec.frames.height), (3, r));
    assert!((rec.dt - 1.0 / 59.94).abs() < 1e-6 && rec.dt == RAL_DT);
    assert!((rec.pressure_at(3)[2] - 0.3 * BAR_PER_ATM).abs() < 1e-12);
    assert_eq!(rec.frames.frame_f32(0), img[..3 * r * r].to_vec());
    // Channel-last images are the same frames.
    let mut last = vec![0.0f32; img.len()];
    for i in 0..n {
        for c in 0..3 {
            for p in 0..r * r {
                last[(i * r * r + p) * 3 + c] = img[(i * 3 + c) * r * r + p];
            }
        }
    }
    let bytes2 = npz(n, |w, n| {
        w.add("images", &[n, r, r, 3], &last).unwrap();
        for k in 1..=4 {
            w.add(&format!("p{k}"), &[n], &atm).unwrap();
        }
    });
    assert_eq!(Recording::from_npz(&bytes2).unwrap().frames, rec.frames);
}

#[test]
fn static_set_picks_window_means_and_the_closest_frame() {
    // A synthetic step recording whose answer is known: uniform-gray frames whose gray level
    // varies inside each window, and a pressure ramp.
    let n = 1782 + 2 * 900 + 10;
    let params = StaticSetParams::default();
    let gray = |i: usize| -> u8 { ((i * 37) % 200) as u8 + 20 };
    let mut images = Vec::with_capacity(n * 1024);
    for i in 0..n {
        images.extend(std::iter::repeat_n(gray(i), 1024));
    }
    let pressure: Vec<f64> = (0..n)
        .flat_map(|i| [i as f64 * 1e-4, 0.5, 0.0, 1.0 - i as f64 * 1e-4])
        .collect();
    let rec = Recording::new(Frames::gray_u8(n, 32, 32, images), 4, pressure).unwrap();
    let (set, sel) = derive_static_set(&rec, params).unwrap();
    assert_eq!(sel.setpoints, vec![1782, 2682, 3582]);
    for (k, &idx) in sel.setpoints.iter().enumerate() {
        let window: Vec<usize> = (idx - 50..idx).collect();
        let mean = window.iter().map(|&i| gray(i) as f64).sum::<f64>() / 50.0;
        // The frame whose (uniform) gray level is nearest the mean; first on ties.
        let best = window
            .iter()
            .copied()
            .min_by(|&a, &b| (gray(a) as f64 - mean).abs().total_cmp(&(gray(b) as f64 - mean).abs()))
            .unwrap();
        assert_eq!(sel.frames[k], best);
        let mean_p1 = window.iter().map(|&i| i as f64 * 1e-4).sum::<f64>() / 50.0;
        assert!((set.pressure_at(k)[0] - mean_p1).abs() < 1e-12);
        assert_eq!(set.pressure_at(k)[1], 0.5);
        assert_eq!(set.frames.frame_raw_f64(k)[0], gray(best) as f64);
    }
    assert!(set.trajectory_time.is_none());
    // The authors' static layout (images and p only) loads back.
    let back = Recording::from_npz(&set.to_npz().unwrap()).unwrap();
    assert_eq!(back.len(), 3);
    // Too short: a clear error.
    let short_rec = Recording::new(
        rec.frames.select(&(0..1000).collect::<Vec<_>>()),
        4,
        rec.pressure[..4000].to_vec(),
    )
    .unwrap();
    let err = derive_static_set(&short_rec, params).unwrap_err();
    assert!(matches!(err, DataError::TooShort(_)), "{err}");
}

#[test]
fn camera_frame_flags_and_times_round_trip_and_bad_ones_are_named() {
    let n = 6;
    let bytes = npz(n, |w, n| {
        good_arrays(w, n, "");
        w.add("frame_ok", &[n], &[1u8, 1, 1, 0, 0, 1]).unwrap();
        w.add("frame_time", &[n], &[0.0, 0.021, 0.04, 0.06, 0.08, 0.101])
            .unwrap();
    });
    let rec = Recording::from_npz(&bytes).unwrap();
    assert_eq!(rec.frame_ok.as_deref(), Some(&[1u8, 1, 1, 0, 0, 1][..]));
    assert_eq!(rec.frame_time.as_ref().unwrap()[5], 0.101);
    let back = Recording::from_npz(&rec.to_npz().unwrap()).unwrap();
    assert_eq!(back.frame_ok, rec.frame_ok);
    assert_eq!(back.frame_time, rec.frame_time);
    let e = load_err(&npz(n, |w, n| {
        good_arrays(w, n, "");
        w.add("frame_ok", &[n], &[1u8, 2, 1, 0, 0, 1]).unwrap();
    }));
    assert!(e.contains("frame_ok") && e.contains("frame 1 has 2"), "{e}");
    let e = load_err(&npz(n, |w, n| {
        good_arrays(w, n, "");
        w.add("frame_ok", &[n], &[1.0f64; 6]).unwrap();
    }));
    assert!(e.contains("`frame_ok`") && e.contains("uint8"), "{e}");
    let e = load_err(&npz(n, |w, n| {
        good_arrays(w, n, "");
        w.add("frame_time", &[n - 1], &[0.0f64; 5]).unwrap();
    }));
    assert!(e.contains("`frame_time`") && e.contains("5"), "{e}");
}
