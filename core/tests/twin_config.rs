//! Twin variants from files (`--twin-config`): the documented default file is the built-in
//! twin, a partial file overrides only what it names, bad keys and values are named.

use scr_core::twin::{Twin, TwinConfig};

fn file(name: &str) -> String {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../static/twin")
        .join(name);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

#[test]
fn the_documented_default_file_is_the_built_in_twin() {
    let parsed = TwinConfig::from_toml(&file("default.toml")).unwrap();
    assert_eq!(
        parsed,
        TwinConfig::default(),
        "static/twin/default.toml drifted from the code"
    );
}

#[test]
fn every_variant_in_static_twin_is_a_valid_twin() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../static/twin");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        if name.ends_with(".toml") {
            let cfg = TwinConfig::from_toml(&file(&name)).unwrap_or_else(|e| panic!("{name}: {e}"));
            Twin::new(cfg, 1).unwrap_or_else(|e| panic!("{name}: {e}"));
            n += 1;
        }
    }
    assert!(n >= 6, "{n} variants in {}", dir.display());
}

#[test]
fn variants_override_only_what_they_name() {
    let slow = TwinConfig::from_toml(&file("slow_controller.toml")).unwrap();
    let d = TwinConfig::default();
    assert_eq!((slow.pressure.time_constant, slow.pressure.rate_limit), (0.16, 0.75));
    assert_eq!(
        (slow.rod.clone(), slow.camera.clone(), slow.pressure.max_pressure),
        (d.rod.clone(), d.camera.clone(), d.pressure.max_pressure)
    );
    let soft = TwinConfig::from_toml(&file("softer.toml")).unwrap();
    assert_eq!(soft.rod.bending_stiffness, 0.8 * d.rod.bending_stiffness);
    let payload = TwinConfig::from_toml(&file("payload.toml")).unwrap();
    assert!(payload.rod.tip_mass > d.rod.tip_mass);
    // The variant behaves differently: the slower loop lags more after a step.
    let mut a = Twin::new(d, 1).unwrap();
    let mut b = Twin::new(slow, 1).unwrap();
    for t in [&mut a, &mut b] {
        t.command([0.0, 0.6, 0.0, 0.0]).unwrap();
        for _ in 0..5 {
            t.advance();
        }
    }
    assert!(b.valves().chamber()[1] < 0.8 * a.valves().chamber()[1]);
    assert_eq!(
        TwinConfig::from_toml("").unwrap(),
        TwinConfig::default(),
        "an empty file is today's twin"
    );
}

#[test]
fn bad_files_name_the_key() {
    let e = TwinConfig::from_toml("[pressure]\ntime_constnt = 0.1\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("time_constnt") && e.contains("line 2"), "{e}");
    let e = TwinConfig::from_toml("[valves]\nx = 1\n").unwrap_err().to_string();
    assert!(e.contains("valves"), "{e}");
    let e = TwinConfig::from_toml("[pressure]\nrate_limit = -2.0\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("rate_limit"), "{e}");
    let e = TwinConfig::from_toml("[rod]\nbending_stiffness = \"soft\"\n")
        .unwrap_err()
        .to_string();
    assert!(e.contains("bending_stiffness") || e.contains("invalid type"), "{e}");
    let e = TwinConfig::from_toml("substep = 0.003\n").unwrap_err().to_string();
    assert!(e.contains("substep"), "{e}");
}
