//! `scr design` and `scr evaluate` end to end on a tiny trained model: reproducible target
//! sets, the quick evaluation in-process and through a real `scr-bridge` process on the twin
//! rig, the report's tables and CSVs finite, resume, and every bad input named.

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};

mod common;

use common::{fails, ok, s, scr};
use std::time::{Duration, Instant};

use scr_core::library::Library;

/// The six kinds' specs, small: one trajectory each (two for setpoint normal).
const SPECS: [(&str, &str); 6] = [
    (
        "setpoint_normal",
        "preset = \"setpoint_normal\"\ncount = 2\nseed = 1\ngenerate = { kind = \"static_frames\", targets = 1 }\n",
    ),
    (
        "setpoint_extrapolated",
        "preset = \"setpoint_extrapolated\"\ncount = 1\nseed = 2\n[generate]\nkind = \"setpoints\"\ntargets = 2\nrange = { low = 0.0, high = 0.5 }\nextrapolated = 1\nbeyond = { low = 0.87, high = 0.89 }\nramp_s = 0.5\nsettle_s = 1.0\n",
    ),
    (
        "dynamic_normal",
        "preset = \"dynamic_normal\"\ncount = 1\nseed = 3\n[generate]\nkind = \"keyframes\"\nevery_s = 0.8\nrange = { low = 0.05, high = 0.75 }\n",
    ),
    (
        "dynamic_fast",
        "preset = \"dynamic_fast\"\ncount = 1\nseed = 4\n[generate]\nkind = \"keyframes\"\nevery_s = 0.4\nrange = { low = 0.05, high = 0.75 }\n",
    ),
    (
        "upswing",
        "preset = \"upswing\"\ncount = 1\nseed = 5\n[generate]\nkind = \"swing\"\nfreq_hz = { low = 1.4, high = 1.8 }\namplitude = { low = 0.6, high = 0.86 }\nsegments = 2\n",
    ),
    (
        "long",
        "preset = \"long\"\ncount = 1\nseed = 6\n[generate]\nkind = \"keyframes\"\nevery_s = 1.5\nrange = { low = 0.05, high = 0.75 }\n",
    ),
];

struct Setup {
    _dir: tempfile::TempDir,
    root: PathBuf,
    steps: PathBuf,
    model: PathBuf,
    targets: PathBuf,
}

fn setup() -> Setup {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path().to_path_buf();
    let steps = root.join("steps.npz");
    // 1.5 minutes of steps: static states at 1782, 2682, 3582.
    ok(&scr(&[
        "record",
        "--kind",
        "steps",
        "--minutes",
        "1.5",
        "--seed",
        "2",
        "--out",
        s(&steps),
    ]));
    let run = root.join("run");
    ok(&scr(&[
        "train",
        "--preset",
        "von@tiny",
        "--data",
        s(&steps),
        "--out",
        s(&run),
    ]));
    let model = root.join("models");
    std::fs::create_dir_all(&model).unwrap();
    std::fs::copy(run.join("model.scrmodel"), model.join("von.scrmodel")).unwrap();
    let targets = root.join("targets");
    std::fs::create_dir_all(&targets).unwrap();
    for (name, spec) in SPECS {
        let file = root.join(format!("{name}.toml"));
        std::fs::write(&file, spec).unwrap();
        let out = targets.join(format!("{name}.json"));
        ok(&scr(&[
            "design",
            "--spec",
            s(&file),
            "--model",
            s(&model.join("von.scrmodel")),
            "--recording",
            s(&steps),
            "--out",
            s(&out),
        ]));
    }
    Setup {
        _dir: dir,
        root,
        steps,
        model,
        targets,
    }
}

fn rows(path: &Path) -> Vec<csv::StringRecord> {
    let mut r = csv::Reader::from_path(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    r.records().map(Result::unwrap).collect()
}

fn finite(v: &str) -> f64 {
    let x: f64 = v.parse().unwrap_or_else(|_| panic!("`{v}` is not a number"));
    assert!(x.is_finite(), "{v}");
    x
}

#[test]
fn designed_sets_are_reproducible_and_load_as_libraries() {
    let t = setup();
    // Same spec, model and seed: the same bytes.
    let spec = t.root.join("dynamic_fast.toml");
    let again = t.root.join("again.json");
    ok(&scr(&[
        "design",
        "--spec",
        s(&spec),
        "--model",
        s(&t.model.join("von.scrmodel")),
        "--out",
        s(&again),
    ]));
    assert_eq!(
        std::fs::read(&again).unwrap(),
        std::fs::read(t.targets.join("dynamic_fast.json")).unwrap()
    );
    // Another seed: other targets.
    std::fs::write(&spec, SPECS[3].1.replace("seed = 4", "seed = 40")).unwrap();
    ok(&scr(&[
        "design",
        "--spec",
        s(&spec),
        "--model",
        s(&t.model.join("von.scrmodel")),
        "--out",
        s(&again),
    ]));
    assert_ne!(
        std::fs::read(&again).unwrap(),
        std::fs::read(t.targets.join("dynamic_fast.json")).unwrap()
    );
    // Every set reads as a library with its provenance; recorded frames carry pressures and tips.
    for (name, _) in SPECS {
        let lib =
            Library::from_json(&std::fs::read_to_string(t.targets.join(format!("{name}.json"))).unwrap()).unwrap();
        assert!(!lib.trajectories.is_empty());
        for tr in &lib.trajectories {
            assert_eq!(tr.design.preset, name);
            tr.design.settings().unwrap();
            assert!(!tr.designed.how.is_empty());
        }
        if name == "setpoint_normal" {
            assert!(
                lib.trajectories[0].designed.model.is_empty(),
                "recorded, not designed by a model"
            );
            let e = lib.get(lib.trajectories[0].design.items[0].entry).unwrap();
            assert!(matches!(
                &e.kind,
                scr_core::library::EntryKind::Observation { tip_xy: Some(_), .. }
            ));
        } else {
            assert_eq!(lib.trajectories[0].designed.model, "von");
        }
    }
    // Bad specs name what is wrong.
    std::fs::write(
        &spec,
        "preset = \"wobble\"\ncount = 1\ngenerate = { kind = \"static_frames\", targets = 1 }\n",
    )
    .unwrap();
    fails(
        &scr(&[
            "design",
            "--spec",
            s(&spec),
            "--recording",
            s(&t.steps),
            "--out",
            s(&again),
        ]),
        "unknown preset `wobble`",
    );
    std::fs::write(
        &spec,
        "preset = \"long\"\ncount = 1\ncolour = 3\ngenerate = { kind = \"static_frames\", targets = 1 }\n",
    )
    .unwrap();
    fails(&scr(&["design", "--spec", s(&spec), "--out", s(&again)]), "colour");
    std::fs::write(&spec, SPECS[2].1).unwrap();
    fails(
        &scr(&["design", "--spec", s(&spec), "--out", s(&again)]),
        "give --model",
    );
    std::fs::write(&spec, SPECS[0].1).unwrap();
    fails(
        &scr(&["design", "--spec", s(&spec), "--out", s(&again)]),
        "needs --recording",
    );
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// A real scr-bridge process (built next to `scr` by `cargo test --workspace`).
struct Bridge(Child);

impl Drop for Bridge {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn bridge(root: &Path, port: u16, token: &str) -> Bridge {
    bridge_with(root, port, token, &[])
}

/// A real scr-bridge process with `extra` flags.
fn bridge_with(root: &Path, port: u16, token: &str, extra: &[&str]) -> Bridge {
    let exe = Path::new(env!("CARGO_BIN_EXE_scr")).with_file_name("scr-bridge");
    assert!(
        exe.exists(),
        "{} is missing: build it with cargo build --release -p scr-bridge (cargo test --workspace does)",
        exe.display()
    );
    let child = Command::new(exe)
        .args([
            "--rig",
            "twin",
            "--listen",
            &format!("127.0.0.1:{port}"),
            "--token",
            token,
        ])
        .args(["--static-dir", s(root), "--recordings-dir", s(&root.join("recordings"))])
        .args(extra)
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(start.elapsed() < Duration::from_secs(20), "the bridge did not start");
        std::thread::sleep(Duration::from_millis(50));
    }
    Bridge(child)
}

#[test]
fn the_quick_evaluation_runs_end_to_end_in_process_and_through_the_bridge() {
    let t = setup();
    let out = t.root.join("report");
    let common = |extra: &[&str]| {
        let mut a = vec!["evaluate"];
        a.extend_from_slice(extra);
        a.extend([
            "--models",
            s(&t.model),
            "--targets",
            s(&t.targets),
            "--recording",
            s(&t.steps),
            "--out",
            s(&out),
            "--quick",
        ]);
        a.into_iter().map(str::to_owned).collect::<Vec<_>>()
    };
    let run = |extra: &[&str]| {
        let a = common(extra);
        scr(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let text = ok(&run(&["all"]));
    assert!(text.contains("6 cells done, 0 failed"), "{text}");
    // The control table: one row per trajectory, every kind, finite scores.
    let control = rows(&out.join("control.csv"));
    assert_eq!(control.len(), 6, "one trajectory per type in --quick");
    let kinds: Vec<&str> = control.iter().map(|r| &r[1]).collect();
    for (k, _) in SPECS {
        assert!(kinds.contains(&k), "{k} missing");
    }
    for r in &control {
        assert_eq!(&r[3], "ok", "{r:?}");
        assert!(finite(&r[4]) > 0.0 && finite(&r[5]) > 0.0);
    }
    let sp = control.iter().find(|r| &r[1] == "setpoint_normal").unwrap();
    assert!(finite(&sp[7]) >= 0.0, "recorded targets carry the tip: {sp:?}");
    // Ablation and stress: finite numbers.
    let ablation = rows(&out.join("ablation.csv"));
    assert_eq!(ablation.len(), 1);
    assert!(finite(&ablation[0][3]) >= 0.0 && finite(&ablation[0][5]) > 0.0);
    let stress = rows(&out.join("stress.csv"));
    for test in ["hold", "ramp", "release"] {
        assert!(stress.iter().any(|r| &r[0] == test), "{test} missing");
    }
    assert!(stress.iter().all(|r| finite(&r[4]) >= 0.0));
    // The report's tables parse and hold finite numbers.
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    let table: Vec<&str> = md
        .lines()
        .skip_while(|l| !l.starts_with("| model | setpoint_normal"))
        .take_while(|l| l.starts_with('|'))
        .collect();
    assert!(table.len() >= 3, "{md}");
    let von: Vec<&str> = table[2].split('|').map(str::trim).collect();
    assert_eq!(von[1], "von");
    for v in &von[2..von.len() - 1] {
        finite(v);
    }
    for f in [
        "control_upswing_frames.png",
        "control_long_signals.svg",
        "ablation.png",
        "stress_hold.svg",
        "stress_ramp_frames.png",
    ] {
        assert!(out.join(f).exists(), "{f} missing");
    }
    // A twin variant (`--twin-config`, partial TOML) runs the same; a bad key is named.
    let slow = t.root.join("slow.toml");
    std::fs::write(&slow, "[pressure]\ntime_constant = 0.16\nrate_limit = 0.75\n").unwrap();
    let variant = t.root.join("variant");
    let text = ok(&scr(&[
        "evaluate",
        "control",
        "--models",
        s(&t.model),
        "--targets",
        s(&t.targets),
        "--recording",
        s(&t.steps),
        "--out",
        s(&variant),
        "--quick",
        "--twin-config",
        s(&slow),
    ]));
    assert!(
        text.contains("a twin variant in-process") && text.contains("6 cells done, 0 failed"),
        "{text}"
    );
    assert_ne!(
        std::fs::read(variant.join("control.csv")).unwrap(),
        std::fs::read(out.join("control.csv")).unwrap()
    );
    std::fs::write(&slow, "[pressure]\ntime_constnt = 0.16\n").unwrap();
    fails(
        &scr(&[
            "evaluate",
            "control",
            "--models",
            s(&t.model),
            "--targets",
            s(&t.targets),
            "--out",
            s(&variant),
            "--twin-config",
            s(&slow),
        ]),
        "unknown field `time_constnt`",
    );
    fails(
        &scr(&[
            "record",
            "--kind",
            "steps",
            "--minutes",
            "0.1",
            "--out",
            s(&t.root.join("x.npz")),
            "--twin-config",
            s(&slow),
        ]),
        "time_constnt",
    );

    // A rerun resumes: nothing recomputed, the same table.
    let before = std::fs::read(out.join("control.csv")).unwrap();
    ok(&run(&["control"]));
    assert_eq!(std::fs::read(out.join("control.csv")).unwrap(), before);

    // A model that does not load and a target set of another image size fail their cells with
    // the reason; the others go on.
    std::fs::write(t.model.join("broken.scrmodel"), b"not a model").unwrap();
    let mut odd = Library::new();
    let id = odd
        .add(
            "x",
            0.0,
            scr_core::library::EntryKind::Drawing {
                shape: [1, 16, 16],
                image: vec![0.5; 256],
            },
        )
        .unwrap();
    odd.trajectories.push(scr_core::library::Trajectory {
        name: "odd_1".into(),
        design: scr_core::library::Design {
            preset: "dynamic_fast".into(),
            items: vec![scr_core::library::DesignItem {
                entry: id,
                time_s: None,
            }],
            duration_s: None,
        },
        designed: Default::default(),
    });
    std::fs::write(t.targets.join("zz_odd.json"), odd.to_json()).unwrap();
    let text = ok(&run(&["control"]));
    assert!(text.contains("8 failed"), "{text}");
    let control = rows(&out.join("control.csv"));
    let broken: Vec<_> = control.iter().filter(|r| &r[0] == "broken").collect();
    assert_eq!(broken.len(), 7);
    assert!(
        broken
            .iter()
            .all(|r| &r[3] == "failed" && r[13].contains("does not load")),
        "{broken:?}"
    );
    let odd_row = control.iter().find(|r| &r[0] == "von" && &r[2] == "odd_1").unwrap();
    assert!(
        odd_row[13].contains("is gray 1x16x16") && odd_row[13].contains("takes gray 1x32x32"),
        "{odd_row:?}"
    );
    assert!(
        std::fs::read_to_string(out.join("report.md"))
            .unwrap()
            .contains("Failed cells")
    );
    std::fs::remove_file(t.model.join("broken.scrmodel")).unwrap();
    std::fs::remove_file(t.targets.join("zz_odd.json")).unwrap();

    // Through a real bridge process on the twin rig, exactly as the page sends plans.
    let port = free_port();
    let _b = bridge(&t.root, port, "evaltoken-0123456789");
    let url = format!("http://127.0.0.1:{port}/?token=evaltoken-0123456789");
    let text = ok(&run(&["control", "--bridge", &url]));
    assert!(text.contains("6 cells done, 0 failed"), "{text}");
    let via = rows(&out.join("control_bridge.csv"));
    assert_eq!(via.len(), 6);
    for r in &via {
        assert_eq!(&r[3], "ok", "{r:?}");
        finite(&r[4]);
    }
    assert!(
        finite(&via.iter().find(|r| &r[1] == "setpoint_normal").unwrap()[7]) >= 0.0,
        "the bridge's recording carries the twin's tip"
    );
    assert!(
        std::fs::read_dir(t.root.join("recordings")).unwrap().count() >= 6,
        "the bridge recorded every run"
    );
    // Closed loop, in-process and through the bridge (re-plans sent as amendments of the
    // running plan); the report puts each next to its open loop.
    let text = ok(&run(&["control", "--closed-loop"]));
    assert!(text.contains("6 cells done, 0 failed"), "{text}");
    let text = ok(&run(&["control", "--bridge", &url, "--closed-loop"]));
    assert!(text.contains("6 cells done, 0 failed"), "{text}");
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    for study in [
        "`control_closed` against `control`",
        "`control_bridge_closed` against `control_bridge`",
    ] {
        assert!(
            md.contains(&format!("Closed against open loop ({study})")),
            "{study} missing"
        );
    }
    let amended: usize = std::fs::read_dir(out.join("cells/control_bridge_closed"))
        .unwrap()
        .flatten()
        .filter(|e| e.path().extension().is_some_and(|x| x == "json"))
        .map(|e| {
            let v: serde_json::Value = serde_json::from_slice(&std::fs::read(e.path()).unwrap()).unwrap();
            v["value"]["closed_loop"]["amends"]["applied"].as_u64().unwrap_or(0) as usize
        })
        .sum();
    assert!(amended > 0, "the bridge took the tracker's amendments");
    let bad = t.root.join("tracker.toml");
    std::fs::write(&bad, "every = 0\n").unwrap();
    fails(
        &run(&["control", "--closed-loop", "--tracker", s(&bad)]),
        "tracker.every",
    );
    std::fs::write(&bad, "evrey = 5\n").unwrap();
    fails(&run(&["control", "--closed-loop", "--tracker", s(&bad)]), "evrey");
    // `scr track`, the one-run form: through the bridge in closed loop, and in-process open
    // loop with another preset; a score per trajectory and its figures.
    let track = t.root.join("track");
    let von = t.model.join("von.scrmodel");
    let dn = t.targets.join("dynamic_normal.json");
    let text = ok(&scr(&[
        "track",
        "--bridge",
        &url,
        "--model",
        s(&von),
        "--targets",
        s(&dn),
        "--out",
        s(&track),
    ]));
    assert!(
        text.contains("closed loop") && text.contains("re-plans") && text.contains("amendments"),
        "{text}"
    );
    let cells: serde_json::Value = serde_json::from_slice(&std::fs::read(track.join("track.json")).unwrap()).unwrap();
    let c = &cells[0];
    assert!(
        c["image_mse"].as_f64().unwrap().is_finite() && c["baseline_mse"].as_f64().unwrap() > 0.0,
        "{c}"
    );
    assert!(
        c["closed_loop"]["amends"]["applied"].as_u64().unwrap() > 0,
        "the bridge took the amendments: {c}"
    );
    let traj = c["trajectory"].as_str().unwrap();
    assert!(track.join(format!("{traj}_signals.png")).is_file() && track.join(format!("{traj}_frames.png")).is_file());
    // A bridge that offers model speeds (the page plans with them): `scr track` plans with what
    // its flags name only, so that its run is reproducible from its command line, and says so.
    let speeds = t.root.join("offered_speeds.json");
    std::fs::write(&speeds, r#"{"version":1,"recording":"by hand","models":{"von":{"speed":0.9,"table":[[0.9,0.001]],"windows":1,"horizon":50}}}"#).unwrap();
    let offering = free_port();
    let _offers = bridge_with(
        &t.root,
        offering,
        "offers-0123456789ab",
        &["--model-speeds", s(&speeds)],
    );
    let first = cells[0]["trajectory"].as_str().unwrap().to_owned();
    let offered = format!("http://127.0.0.1:{offering}/?token=offers-0123456789ab");
    let text = ok(&scr(&[
        "track",
        "--bridge",
        &offered,
        "--open-loop",
        "--model",
        s(&von),
        "--targets",
        s(&dn),
        "--trajectory",
        &first,
        "--out",
        s(&t.root.join("track_offered")),
    ]));
    assert!(
        text.contains("offers model speeds; this run plans through what --actuator and --model-speeds name"),
        "{text}"
    );
    let sn = t.targets.join("setpoint_normal.json");
    let text = ok(&scr(&[
        "track",
        "--open-loop",
        "--preset",
        "setpoint_extrapolated",
        "--model",
        s(&von),
        "--targets",
        s(&sn),
        "--out",
        s(&track),
    ]));
    assert!(text.contains("open loop") && !text.contains("re-plans"), "{text}");
    let cells: serde_json::Value = serde_json::from_slice(&std::fs::read(track.join("track.json")).unwrap()).unwrap();
    assert_eq!(
        cells.as_array().unwrap().len(),
        2,
        "both setpoint trajectories: {cells}"
    );
    assert_eq!(
        cells[0]["kind"], "setpoint_extrapolated",
        "--preset replaces the trajectory's own"
    );
    // A preset whose horizon the designed waypoint times do not fit is refused by trajectory.
    fails(
        &scr(&[
            "track",
            "--preset",
            "dynamic_fast",
            "--model",
            s(&von),
            "--targets",
            s(&dn),
            "--out",
            s(&track),
        ]),
        "trajectory dynamic_normal_1: target",
    );
    // A set whose second trajectory fails keeps the first one's score (written per trajectory):
    // its first target is a 16x16 image, which the library takes and the 32x32 model refuses.
    let mut broken: serde_json::Value = serde_json::from_slice(&std::fs::read(&sn).unwrap()).unwrap();
    let second = broken["trajectories"][1]["name"].as_str().unwrap().to_owned();
    let id = broken["trajectories"][1]["items"][0]["entry"].clone();
    let entry = broken["entries"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .find(|e| e["id"] == id)
        .unwrap();
    entry["shape"] = serde_json::json!([1, 16, 16]);
    let small: Vec<serde_json::Value> = entry["image"].as_array().unwrap()[..256].to_vec();
    entry["image"] = small.into();
    let broken_path = t.root.join("broken_setpoints.json");
    std::fs::write(&broken_path, serde_json::to_vec(&broken).unwrap()).unwrap();
    let partial = t.root.join("track_partial");
    let out = scr(&[
        "track",
        "--open-loop",
        "--model",
        s(&von),
        "--targets",
        s(&broken_path),
        "--out",
        s(&partial),
    ]);
    fails(&out, &format!("trajectory {second}"));
    fails(&out, "the scores of the trajectories before it (1) are in");
    let cells: serde_json::Value = serde_json::from_slice(&std::fs::read(partial.join("track.json")).unwrap()).unwrap();
    assert_eq!(
        cells.as_array().unwrap().len(),
        1,
        "the first trajectory's score: {cells}"
    );
    fails(
        &scr(&[
            "track",
            "--model",
            s(&von),
            "--targets",
            s(&dn),
            "--trajectory",
            "nope",
            "--out",
            s(&track),
        ]),
        "has no trajectory `nope`",
    );
    fails(
        &scr(&[
            "track",
            "--model",
            s(&von),
            "--targets",
            s(&dn),
            "--preset",
            "bogus",
            "--out",
            s(&track),
        ]),
        "--preset bogus",
    );
    // An unreadable actuator model is refused once, before any cell runs (it used to fail
    // every cell).
    fails(
        &run(&["control", "--actuator", "/does/not/exist.json"]),
        "/does/not/exist.json",
    );
    // A wrong token and an absent bridge say so.
    fails(
        &run(&["control", "--bridge", &format!("http://127.0.0.1:{port}/?token=wrong")]),
        "refused",
    );
    fails(
        &run(&[
            "control",
            "--bridge",
            &format!("http://127.0.0.1:{}/?token=x", free_port()),
        ]),
        "no bridge at",
    );
    fails(
        &run(&["control", "--bridge", "127.0.0.1:1"]),
        "give the URL the bridge printed",
    );
}

/// Closed loop on a twin variant the model never saw (a 26 g tip payload): the shipped VON on
/// the report's nine setpoint targets, open loop and closed loop with the tracker's defaults;
/// closing the loop must lower the mean image MSE (on this set the twin study measured 0.65x).
#[test]
fn closed_loop_beats_open_loop_on_a_payload_twin() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf();
    let out = tempfile::tempdir().unwrap();
    let args = |closed: bool| {
        let mut a = vec![
            "evaluate".to_owned(),
            "control".into(),
            "--models".into(),
            repo.join("static/models/von.scrmodel").display().to_string(),
            "--targets".into(),
            repo.join("static/targets/setpoint_normal.json").display().to_string(),
            "--twin-config".into(),
            repo.join("static/twin/payload.toml").display().to_string(),
            "--out".into(),
            out.path().display().to_string(),
        ];
        if closed {
            a.push("--closed-loop".into());
        }
        a
    };
    for closed in [false, true] {
        let a = args(closed);
        let text = ok(&scr(&a.iter().map(String::as_str).collect::<Vec<_>>()));
        assert!(text.contains("9 cells done, 0 failed"), "{text}");
    }
    let mean = |name: &str| {
        let r = rows(&out.path().join(name));
        assert_eq!(r.len(), 9);
        r.iter().map(|r| finite(&r[4])).sum::<f64>() / 9.0
    };
    let (open, closed) = (mean("control.csv"), mean("control_closed.csv"));
    assert!(closed < open, "closed loop {closed:.3e} against open loop {open:.3e}");
}

/// Closed loop on a twin whose pressure controller is twice as slow as the one the model was
/// recorded through, no controller model given: the loop learns it, first from a 10 s
/// excitation, then from every run. The first plan (a setpoint trajectory) goes through a
/// time constant within 10 % of the twin's (0.16 s), the next (an extrapolated setpoint
/// trajectory) through the fit of both runs before it, and each scores better than the
/// camera-only loop's on the same targets (the study measured 0.61-0.72x on these sets). The
/// state is kept in --out.
#[test]
fn the_closed_loop_learns_a_slow_controller_from_its_runs() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap().to_path_buf();
    let (learned, camera) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let at = |p: &str| repo.join(p).display().to_string();
    let run = |out: &Path, extra: &[&str]| {
        let mut a = vec![
            "evaluate".to_owned(),
            "control".into(),
            "--quick".into(),
            "--closed-loop".into(),
            "--models".into(),
            at("static/models/von.scrmodel"),
            "--targets".into(),
            at("static/targets/setpoint_normal.json"),
            at("static/targets/setpoint_extrapolated.json"),
            "--twin-config".into(),
            at("static/twin/slow_controller.toml"),
            "--out".into(),
            out.display().to_string(),
        ];
        a.extend(extra.iter().map(|s| s.to_string()));
        let text = ok(&scr(&a.iter().map(String::as_str).collect::<Vec<_>>()));
        assert!(text.contains("2 cells done, 0 failed"), "{text}");
    };
    run(learned.path(), &[]);
    run(camera.path(), &["--camera-only"]);
    let cell = |out: &Path, name: &str| -> serde_json::Value {
        let text = std::fs::read(out.join("cells/control_closed").join(format!("von__{name}.json"))).unwrap();
        serde_json::from_slice::<serde_json::Value>(&text).unwrap()["value"].clone()
    };
    for (name, runs_before) in [("setpoint_normal_1", 1), ("setpoint_extrapolated_1", 2)] {
        let c = cell(learned.path(), name);
        let through = &c["closed_loop"]["learned_controller"];
        assert_eq!(through["runs"], runs_before, "{name}: {c}");
        let tau = through["time_constant"].as_f64().unwrap();
        assert!(
            (tau / 0.16 - 1.0).abs() < 0.1,
            "{name}: learned time constant {tau} s, the twin's 0.16 s"
        );
        assert!(
            cell(camera.path(), name)["closed_loop"]
                .get("learned_controller")
                .is_none()
        );
        let mse = |out: &Path| cell(out, name)["image_mse"].as_f64().unwrap();
        let (with, without) = (mse(learned.path()), mse(camera.path()));
        assert!(
            with < without,
            "{name}: through the learned controller {with:.3e}, camera only {without:.3e}"
        );
    }
    let state: serde_json::Value =
        serde_json::from_slice(&std::fs::read(learned.path().join("control_closed_controller.json")).unwrap()).unwrap();
    assert_eq!(state["taken"], 3, "the excitation and both runs learned from");
    assert!(!camera.path().join("control_closed_controller.json").exists());
    // A given controller model and --camera-only say opposite things.
    fails(
        &scr(&[
            "evaluate",
            "control",
            "--closed-loop",
            "--camera-only",
            "--actuator",
            "x.json",
            "--out",
            &learned.path().display().to_string(),
        ]),
        "--camera-only",
    );
}

/// The bridge releases an idle controller silent for 10 s; a client that plans longer than
/// that between two runs (a sync client does not heartbeat meanwhile) reconnects and runs on.
#[test]
fn a_bridge_client_idle_past_the_release_runs_on() {
    use scr_cli::evaluate::runner::{BridgeRunner, PlanRunner};
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("index.html"), "app").unwrap();
    let port = free_port();
    let _b = bridge(dir.path(), port, "idle-0123456789ab");
    let mut rig = BridgeRunner::connect(&format!("http://127.0.0.1:{port}/?token=idle-0123456789ab")).unwrap();
    let plan = vec![vec![0.001f32; 4]; 10];
    assert!(!rig.run("first", &plan).unwrap().commanded.is_empty());
    std::thread::sleep(Duration::from_secs(11));
    let again = rig.run("after-idle", &plan);
    assert!(again.is_ok(), "{:?}", again.err());
}
