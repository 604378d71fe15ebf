use scr_core::twin::*;
fn main() {
    let p1 = [0.0, 0.0, 0.0, 0.0]; let p2 = [0.2, 0.6, 0.5, 0.1];
    let mut r0 = Rod::new(RodParams::default()).unwrap(); r0.set_pressures(p2);
    for _ in 0..20000 { r0.step(0.002); }
    let phi0 = r0.angles().to_vec();
    let mut r2 = Rod::new(RodParams::default()).unwrap(); r2.set_pressures(p1);
    for _ in 0..20000 { r2.step(0.002); }
    let emin = r2.energy();
    for h in [0.002, 0.001, 0.0005, 0.00025] {
        let undamped = RodParams { air_damping: 0.0, material_damping: 0.0, ..RodParams::default() };
        let mut rod = Rod::new(undamped).unwrap();
        rod.set_pressures(p1);
        let n = rod.links();
        rod.set_state(&phi0, &vec![0.0; n]).unwrap();
        let e0 = rod.energy();
        let steps = (1.0 / h) as usize;
        let mut maxe = e0;
        for _ in 0..steps { rod.step(h); maxe = maxe.max(rod.energy()); }
        println!("h {h}: retained {:.4} max {:.6}", (rod.energy()-emin)/(e0-emin), (maxe-emin)/(e0-emin));
    }
}
