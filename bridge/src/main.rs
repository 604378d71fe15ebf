//! `scr-bridge`: the lab-PC daemon that will stream plans to the robot's pressure controller.
//!
//! The WebSocket server, rig drivers and safety layer are tracked in the bridge issue; this
//! binary so far only proves the twin rig runs in real time inside it.

use std::time::{Duration, Instant};

use scr_core::twin::{FRAME_DT, Twin, TwinConfig};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "--help" || a == "-h") || args.is_empty() {
        println!(
            "scr-bridge: not yet a server. Run `scr-bridge --twin-smoke` to drive the physics \
             twin at 50 Hz for 2 s and print the tip position."
        );
        return Ok(());
    }
    if args[0] != "--twin-smoke" {
        anyhow::bail!("unknown argument `{}` (try --help)", args[0]);
    }
    let mut twin = Twin::new(TwinConfig::default(), 0)?;
    twin.command([0.0, 0.5, 0.0, 0.0])?;
    let start = Instant::now();
    for k in 1..=100u32 {
        twin.advance();
        let deadline = start + Duration::from_secs_f64(FRAME_DT) * k;
        std::thread::sleep(deadline.saturating_duration_since(Instant::now()));
    }
    let obs = twin.observe();
    println!(
        "t = {:.2} s, tip = ({:.4}, {:.4}) m",
        obs.time, obs.tip[0], obs.tip[1]
    );
    Ok(())
}
