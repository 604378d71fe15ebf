use scr_core::twin::*;
use std::time::Instant;
fn main() {
    let cfg = TwinConfig::default();
    // free decay: set uniform small angle
    let mut twin = Twin::new(cfg.clone(), 0).unwrap();
    let n = twin.rod().links();
    let phi: Vec<f64> = (0..n).map(|j| 0.05 * (j as f64 + 1.0) / n as f64).collect();
    twin.rod_mut().set_state(&phi, &vec![0.0; n]).unwrap();
    let mut xs = vec![];
    for _ in 0..500 { twin.advance(); xs.push(twin.rod().tip()[0]); }
    // zero crossings
    let mut zc = vec![];
    for i in 1..xs.len() { if xs[i-1] < 0.0 && xs[i] >= 0.0 { zc.push(i as f64 - xs[i]/(xs[i]-xs[i-1])); } }
    let periods: Vec<f64> = zc.windows(2).map(|w| (w[1]-w[0])*0.02).collect();
    println!("periods {:?}", periods);
    let mut peaks = vec![];
    for i in 1..xs.len()-1 { if xs[i] > xs[i-1] && xs[i] >= xs[i+1] && xs[i] > 0.0 { peaks.push(xs[i]); } }
    println!("peaks {:?}", peaks);
    for w in peaks.windows(2) { let d = (w[0]/w[1]).ln(); print!("zeta {:.4} ", d/(4.0*std::f64::consts::PI.powi(2)+d*d).sqrt()); }
    println!();
    for p in [[0.0,0.86,0.0,0.0],[0.0,0.0,0.0,0.86],[0.0,0.86,0.0,0.86],[0.86,0.0,0.0,0.86],[0.0,2.0,0.0,2.0],[2.0,0.0,2.0,0.0],[0.0,2.0,2.0,0.0],[2.0,2.0,2.0,2.0],[0.86,0.86,0.86,0.86]] {
        let mut twin = Twin::new(cfg.clone(), 0).unwrap();
        twin.command(p).unwrap();
        let mut minx=0.0f64; let mut maxx=0.0f64; let mut maxy=0.0f64;
        for _ in 0..500 { twin.advance(); for q in twin.rod().backbone() { minx=minx.min(q[0]); maxx=maxx.max(q[0]); maxy=maxy.max(q[1]); } }
        let tip = twin.rod().tip();
        let a = twin.rod().angles();
        println!("p {:?} tip ({:.3},{:.3}) angles j={:.2} tip={:.2} range x [{:.3},{:.3}] maxy {:.3}", p, tip[0], tip[1], a[n/2-1], a[n-1], minx, maxx, maxy);
    }
    let mut twin = Twin::new(cfg.clone(), 0).unwrap();
    twin.command([0.3,0.6,0.2,0.5]).unwrap();
    let t = Instant::now();
    for _ in 0..5000 { twin.advance(); }
    let e = t.elapsed().as_secs_f64();
    println!("physics only: {:.1} us/frame RTF {:.0}", e/5000.0*1e6, 100.0/e);
    let t = Instant::now();
    let mut obs = Observation::default();
    for _ in 0..5000 { twin.advance(); twin.observe_into(&mut obs); }
    let e = t.elapsed().as_secs_f64();
    println!("with render: {:.1} us/frame RTF {:.0}", e/5000.0*1e6, 100.0/e);
    // save a grid of images as pgm
    let mut big = Camera::new(CameraParams{resolution:32, ..Default::default()}).unwrap();
    let mut grid = vec![0u8; 32*8*32];
    let ps = [[0.0,0.0,0.0,0.0],[0.0,0.86,0.0,0.0],[0.86,0.0,0.0,0.0],[0.0,0.0,0.0,0.86],[0.0,0.86,0.86,0.0],[0.0,0.86,0.0,0.86],[2.0,0.0,2.0,0.0],[0.0,2.0,2.0,0.0]];
    for (k,p) in ps.iter().enumerate() {
        let mut twin = Twin::new(cfg.clone(), 0).unwrap();
        twin.command(*p).unwrap();
        for _ in 0..300 { twin.advance(); }
        let o = twin.observe();
        for r in 0..32 { for c in 0..32 { grid[r*256 + k*32 + c] = o.image[r*32+c]; } }
        let _ = &mut big;
    }
    let mut f = format!("P5\n256 32\n255\n").into_bytes(); f.extend(grid);
    std::fs::write("/tmp/grid.pgm", f).unwrap();
}
#[allow(dead_code)]
pub fn worst() {
    let cfg = TwinConfig::default();
    for f in [0.8, 1.2, 1.4, 1.6, 1.8, 2.2] {
        let mut twin = Twin::new(cfg.clone(), 0).unwrap();
        let mut maxx = 0.0f64; let mut miny=1.0f64; let mut maxy = 0.0f64;
        for k in 0..1500 {
            let t = k as f64 * 0.02;
            let s = (std::f64::consts::TAU * f * t).sin();
            let (a, b) = if s > 0.0 { (0.0, 2.0) } else { (2.0, 0.0) };
            twin.command([a, b, a, b]).unwrap();
            twin.advance();
            for q in twin.rod().backbone() { maxx = maxx.max(q[0].abs()); miny = miny.min(q[1]); maxy=maxy.max(q[1]); }
        }
        println!("square f {f}: max |x| {:.3} min y {:.3} max y {:.3}", maxx, miny, maxy);
    }
}
#[allow(dead_code)]
pub fn rbench() {
    let cfg = TwinConfig::default();
    let mut twin = Twin::new(cfg.clone(), 0).unwrap();
    twin.command([0.3,0.6,0.2,0.5]).unwrap();
    for _ in 0..100 { twin.advance(); }
    let bb = twin.rod().backbone();
    let mut cam = Camera::new(cfg.camera.clone()).unwrap();
    let mut buf = vec![];
    let t = Instant::now();
    for _ in 0..5000 { cam.render_f32(&bb, 0.12, &mut buf); }
    println!("render_f32 {:.1} us", t.elapsed().as_secs_f64()/5000.0*1e6);
    use rand::SeedableRng;
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(0);
    let mut out = vec![];
    let t = Instant::now();
    for _ in 0..5000 { cam.render(&bb, 0.12, &mut rng, &mut buf, &mut out); }
    println!("render+noise {:.1} us", t.elapsed().as_secs_f64()/5000.0*1e6);
}
