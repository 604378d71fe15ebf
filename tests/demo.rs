//! `demo.sh`'s choice of the rig's models: it starts the bridge with the default twin's
//! controller model and the shipped models' speeds, leaves both out for any other rig or twin
//! variant (a real rig must never be planned through the twin's controller), and leaves out
//! ours of a kind where the user names their own. Checked on the command line it prints with
//! `SCR_DEMO_DRY_RUN=1`.

use std::process::Command;

/// The bridge command `demo.sh` would run with `flags`.
fn bridge_command(flags: &[&str]) -> String {
    let out = Command::new("bash")
        .arg(scr_e2e::repo().join("demo.sh"))
        .args(flags)
        .env("SCR_DEMO_DRY_RUN", "1")
        .output()
        .expect("bash runs demo.sh");
    assert!(
        out.status.success(),
        "demo.sh {flags:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

#[test]
fn the_twins_models_go_with_the_twin_only() {
    let plain = bridge_command(&[]);
    assert!(plain.starts_with("scr-bridge --rig twin "), "{plain}");
    assert!(plain.contains("--actuator data/twin_actuator.json"), "{plain}");
    assert!(plain.contains("--model-speeds static/models/speeds.json"), "{plain}");
    // The emulator is the default twin behind the serial driver: the same models.
    let emulator = bridge_command(&["--rig", "emulator"]);
    assert!(
        emulator.contains("--actuator data/twin_actuator.json --model-speeds static/models/speeds.json --rig emulator"),
        "{emulator}"
    );
    for flags in [
        &["--rig", "serial", "--serial-port", "/dev/ttyUSB0"][..],
        &["--rig=serial"],
        &["--twin-config", "static/twin/slow_controller.toml"],
        &["--twin-config=static/twin/payload.toml"],
    ] {
        let cmd = bridge_command(flags);
        assert!(
            !cmd.contains("data/twin_actuator.json") && !cmd.contains("static/models/speeds.json"),
            "{flags:?}: {cmd}"
        );
        assert!(cmd.ends_with(&flags.join(" ")), "the user's flags come last: {cmd}");
    }
    // A rig made from a model has the twin's pressure loop, not its robot.
    let model = bridge_command(&["--rig", "model:static/models/real/ral_koopman_abcd.scrmodel"]);
    assert!(
        model.contains("--actuator data/twin_actuator.json") && !model.contains("static/models/speeds.json"),
        "{model}"
    );
    // The user's own controller model or speeds replace only ours of the same kind.
    let own = bridge_command(&["--actuator", "lab.json"]);
    assert!(
        !own.contains("data/twin_actuator.json")
            && own.contains("--model-speeds static/models/speeds.json --actuator lab.json"),
        "{own}"
    );
    let own = bridge_command(&["--model-speeds=refit.json"]);
    assert!(
        own.contains("--actuator data/twin_actuator.json") && !own.contains("static/models/speeds.json"),
        "{own}"
    );
}
