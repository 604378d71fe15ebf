//! `scr fit-speed` end to end: a shipped model fitted on a short twin recording it was trained
//! for (smooth excitation) runs at its learned speed within a few percent, the speeds file is
//! versioned JSON with the whole table and a figure beside it; `scr plan --model-speeds` plans
//! with it (and says so), and refuses a file without the model or of another version by name;
//! recordings that cannot be fitted are refused by name.

mod common;

use std::path::Path;

use common::{fails, ok, s, scr};

fn shipped(name: &str) -> String {
    format!("{}/../static/models/{name}.scrmodel", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn a_model_fits_its_own_speed_on_the_motions_it_was_trained_for_and_plans_with_it() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n);
    ok(&scr(&[
        "record",
        "--kind",
        "smooth",
        "--minutes",
        "0.6",
        "--seed",
        "11",
        "--out",
        s(&p("smooth.npz")),
    ]));
    let mlp = shipped("mlp");
    let text = ok(&scr(&[
        "fit-speed",
        "--models",
        &mlp,
        "--recording",
        s(&p("smooth.npz")),
        "--min",
        "0.8",
        "--max",
        "1.2",
        "--step",
        "0.1",
        "--windows",
        "24",
        "--horizon",
        "40",
        "--out",
        s(&p("speeds.json")),
    ]));
    assert!(text.contains("mlp") && text.contains("speed"), "{text}");
    let file: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(p("speeds.json")).unwrap()).unwrap();
    assert_eq!(file["version"], 1);
    let fit = &file["models"]["mlp"];
    let speed = fit["speed"].as_f64().unwrap();
    // The MLP was trained on this kind of excitation (another seed): it runs at its own speed.
    assert!((speed - 1.0).abs() < 0.06, "{fit}");
    assert_eq!(fit["table"].as_array().unwrap().len(), 5, "{fit}");
    // The fit names the model file it was made for (length and CRC-32, as the evaluation pins).
    let bytes = std::fs::read(&mlp).unwrap();
    assert_eq!(
        fit["model"],
        format!("{} bytes, crc32 {:08x}", bytes.len(), crc32fast::hash(&bytes))
    );
    assert!(p("speeds.png").is_file() && p("speeds.svg").is_file());

    // scr plan reads it.
    ok(&scr(&[
        "record",
        "--kind",
        "steps",
        "--minutes",
        "1.3",
        "--seed",
        "3",
        "--out",
        s(&p("steps.npz")),
    ]));
    ok(&scr(&[
        "record",
        "--kind",
        "static",
        "--from",
        s(&p("steps.npz")),
        "--out",
        s(&p("static.npz")),
    ]));
    let plan = |speeds: &Path| {
        scr(&[
            "plan",
            "--model",
            &mlp,
            "--targets",
            s(&p("static.npz")),
            "--limit",
            "1",
            "--preset",
            "setpoint_normal",
            "--out",
            s(&p("plan.json")),
            "--model-speeds",
            s(speeds),
        ])
    };
    let text = ok(&plan(&p("speeds.json")));
    assert!(
        text.contains(&format!("mlp at {speed:.3} of its learned speed")),
        "{text}"
    );
    let wrong = std::fs::read_to_string(p("speeds.json")).unwrap();
    std::fs::write(p("other.json"), wrong.replace("\"mlp\"", "\"von\"")).unwrap();
    fails(&plan(&p("other.json")), "no fit for model `mlp`");
    std::fs::write(p("v2.json"), wrong.replace("\"version\": 1", "\"version\": 2")).unwrap();
    fails(&plan(&p("v2.json")), "version 2");
    // A fit made for another file of the model (retrained since) is refused, with both named.
    let fitted = fit["model"].as_str().unwrap();
    std::fs::write(p("stale.json"), wrong.replace(fitted, "12 bytes, crc32 0badf00d")).unwrap();
    fails(
        &plan(&p("stale.json")),
        "fitted for another model file (12 bytes, crc32 0badf00d",
    );
    // The speeds file is read before the targets: with both wrong, the speeds are named.
    fails(
        &scr(&[
            "plan",
            "--model",
            &mlp,
            "--targets",
            "/no/such/targets.npz",
            "--preset",
            "setpoint_normal",
            "--out",
            s(&p("plan.json")),
            "--model-speeds",
            s(&p("v2.json")),
        ]),
        "version 2",
    );
    fails(
        &scr(&[
            "evaluate",
            "control",
            "--models",
            &mlp,
            "--out",
            s(&p("eval")),
            "--model-speeds",
            s(&p("v2.json")),
        ]),
        "version 2",
    );
}

#[test]
fn recordings_that_cannot_be_fitted_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let p = |n: &str| dir.path().join(n);
    let mlp = shipped("mlp");
    ok(&scr(&[
        "record",
        "--kind",
        "smooth",
        "--minutes",
        "0.01",
        "--seed",
        "1",
        "--out",
        s(&p("short.npz")),
    ]));
    fails(
        &scr(&[
            "fit-speed",
            "--models",
            &mlp,
            "--recording",
            s(&p("short.npz")),
            "--out",
            s(&p("o.json")),
        ]),
        "needs more than 52 frames",
    );
    std::fs::create_dir(p("empty")).unwrap();
    fails(
        &scr(&[
            "fit-speed",
            "--models",
            &mlp,
            "--recording",
            s(&p("empty")),
            "--out",
            s(&p("o.json")),
        ]),
        "holds no .npz recordings",
    );
    fails(
        &scr(&[
            "fit-speed",
            "--models",
            &mlp,
            "--recording",
            s(&p("missing.npz")),
            "--out",
            s(&p("o.json")),
        ]),
        "missing.npz",
    );
    fails(
        &scr(&[
            "fit-speed",
            "--models",
            &mlp,
            "--recording",
            s(&p("short.npz")),
            "--min",
            "1.2",
            "--max",
            "0.9",
            "--out",
            s(&p("o.json")),
        ]),
        "--min 1.2",
    );
    fails(
        &scr(&[
            "fit-speed",
            "--models",
            &mlp,
            "--recording",
            s(&p("short.npz")),
            "--step",
            "-1",
            "--out",
            s(&p("o.json")),
        ]),
        "--step -1 must be a positive speed step",
    );
    assert!(!p("o.json").exists(), "a refused fit writes nothing");
}
