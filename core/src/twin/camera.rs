//! The fixed lab camera: renders the rod as the real camera sees it.
//!
//! What the real camera shows (`real_scr_decoded_by_published_von.png` in the reference
//! material): a white silicone tube with a cylindrical shading hanging from a horizontal
//! mounting bar across the top of the frame, a dark ring at the joint of the two segments, a
//! dark, faintly textured background and a static bright object (a thin diagonal rod) in the
//! lower-right corner; mild sensor noise.
//!
//! Rendering is antialiased by supersampling: every pixel is sampled on an `s x s` grid and
//! the tube is tested analytically (distance to the backbone polyline) at each sample. The
//! static scene is rendered once per camera and cached.
//!
//! Coordinates: world `x` right and `y` down in metres with the clamped base at the origin;
//! image row 0 is the top (the robot's base).

use rand::Rng;

/// Geometry and appearance of the camera and the scene. Lengths in metres, brightness in
/// `[0, 1]`.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
// A twin-config file names only what it changes; anything else keeps today's value.
#[serde(default, deny_unknown_fields)]
pub struct CameraParams {
    /// Image width and height in pixels (the models use 32) (default: 32).
    pub resolution: usize,
    /// Supersampling factor per axis (4 gives 16 samples per pixel) (default: 4).
    pub supersampling: usize,
    /// Side of the square field of view at the robot's plane, in m (default: 0.32).
    pub view_width: f64,
    /// World `y` of the top image edge, in m (negative: above the base) (default: -0.02).
    pub view_top: f64,
    /// Radius of the tube, in m (default: 0.0105).
    pub tube_radius: f64,
    /// Half width (along the backbone) of the dark ring at the segment joint, in m (default: 0.0045).
    pub ring_half_width: f64,
    /// Brightness of the tube's centre line (default: 0.93).
    pub tube_brightness: f32,
    /// Brightness of the dark ring at the segment joint, 0..1 (default: 0.22).
    pub ring_brightness: f32,
    /// Mean background brightness (default: 0.075).
    pub background: f32,
    /// Amplitude of the faint background texture (default: 0.025).
    pub background_texture: f32,
    /// Brightness of the mounting bar (default: 0.80).
    pub bar_brightness: f32,
    /// Brightness of the static object in the lower-right corner (default: 0.70).
    pub object_brightness: f32,
    /// Standard deviation of the per-pixel sensor noise (brightness units) (default: `1.5 / 255.0`).
    pub noise: f32,
}

impl Default for CameraParams {
    fn default() -> Self {
        Self {
            resolution: 32,
            supersampling: 4,
            view_width: 0.32,
            view_top: -0.02,
            tube_radius: 0.0105,
            ring_half_width: 0.0045,
            tube_brightness: 0.93,
            ring_brightness: 0.22,
            background: 0.075,
            background_texture: 0.025,
            bar_brightness: 0.80,
            object_brightness: 0.70,
            noise: 1.5 / 255.0,
        }
    }
}

/// A bad camera parameter.
#[derive(Debug, thiserror::Error, PartialEq)]
#[error("camera parameter `{name}` = {value} is invalid: {why}")]
pub struct CameraError {
    /// Field of [`CameraParams`].
    pub name: &'static str,
    /// The offending value.
    pub value: f64,
    /// Valid range.
    pub why: &'static str,
}

impl CameraParams {
    /// Checks all parameters.
    pub fn validate(&self) -> Result<(), CameraError> {
        let check = |name, value: f64, ok: bool, why| {
            if ok && value.is_finite() {
                Ok(())
            } else {
                Err(CameraError { name, value, why })
            }
        };
        check(
            "resolution",
            self.resolution as f64,
            (4..=2048).contains(&self.resolution),
            "must be in 4..=2048",
        )?;
        check(
            "supersampling",
            self.supersampling as f64,
            (1..=16).contains(&self.supersampling),
            "must be in 1..=16",
        )?;
        check("view_width", self.view_width, self.view_width > 0.0, "must be > 0")?;
        check(
            "view_top",
            self.view_top,
            self.view_top < 0.0,
            "must be < 0 (above the base)",
        )?;
        check("tube_radius", self.tube_radius, self.tube_radius > 0.0, "must be > 0")?;
        check(
            "ring_half_width",
            self.ring_half_width,
            self.ring_half_width >= 0.0,
            "must be >= 0",
        )?;
        check("noise", self.noise as f64, self.noise >= 0.0, "must be >= 0")?;
        for (name, v) in [
            ("tube_brightness", self.tube_brightness),
            ("ring_brightness", self.ring_brightness),
            ("background", self.background),
            ("bar_brightness", self.bar_brightness),
            ("object_brightness", self.object_brightness),
        ] {
            check(name, v as f64, (0.0..=1.0).contains(&v), "must be in [0, 1]")?;
        }
        Ok(())
    }
}

/// A camera with its cached static scene and work buffers.
#[derive(Clone, Debug)]
pub struct Camera {
    params: CameraParams,
    /// Antialiased static scene (background, bar, object), one value per pixel.
    scene: Vec<f32>,
    /// Per-subsample squared distance to the tube axis (pixels^2), and arc length there.
    best_d2: Vec<f32>,
    best_s: Vec<f32>,
    /// Projected backbone (work buffer).
    pts: Vec<[f64; 2]>,
}

impl Camera {
    /// Builds the camera and renders the static scene.
    pub fn new(params: CameraParams) -> Result<Self, CameraError> {
        params.validate()?;
        let r = params.resolution;
        let ss = params.supersampling;
        let mut cam = Self {
            scene: vec![0.0; r * r],
            best_d2: vec![f32::INFINITY; r * r * ss * ss],
            best_s: vec![0.0; r * r * ss * ss],
            pts: Vec::new(),
            params,
        };
        cam.render_scene();
        Ok(cam)
    }

    /// The parameters.
    pub fn params(&self) -> &CameraParams {
        &self.params
    }

    /// Image side in pixels.
    pub fn resolution(&self) -> usize {
        self.params.resolution
    }

    /// Projects a world point (m) to continuous pixel coordinates `(column, row)`; pixel
    /// `(c, r)` covers `[c, c+1) x [r, r+1)`.
    pub fn project(&self, p: [f64; 2]) -> [f64; 2] {
        let scale = self.params.resolution as f64 / self.params.view_width;
        [
            (p[0] + self.params.view_width / 2.0) * scale,
            (p[1] - self.params.view_top) * scale,
        ]
    }

    /// Tube radius in pixels.
    pub fn tube_radius_px(&self) -> f64 {
        self.params.tube_radius * self.params.resolution as f64 / self.params.view_width
    }

    /// Whether a world point is at least `margin_px` pixels inside the image.
    pub fn contains(&self, p: [f64; 2], margin_px: f64) -> bool {
        let [c, r] = self.project(p);
        let size = self.params.resolution as f64;
        c >= margin_px && r >= margin_px && c <= size - margin_px && r <= size - margin_px
    }

    fn static_scene_at(&self, u: f64, v: f64) -> f32 {
        // u, v: normalised image coordinates in [0, 1] (v down).
        let p = &self.params;
        // Mounting bar: a horizontal cylinder whose lower edge is the robot's base (world y=0).
        let bar_bottom = (0.0 - p.view_top) / p.view_width;
        let bar_top = bar_bottom - 0.045;
        if v >= bar_top && v <= bar_bottom {
            let w = (v - bar_top) / (bar_bottom - bar_top);
            let profile = (1.0 - (2.0 * w - 1.0).powi(2)).max(0.0).sqrt() as f32;
            return p.bar_brightness * (0.7 + 0.3 * profile);
        }
        // Static object: a thin bright diagonal rod in the lower-right corner.
        let (a, b) = ([0.80, 0.985], [0.985, 0.80]);
        let d = point_segment_distance([u, v], a, b).0;
        if d < 0.011 {
            return p.object_brightness;
        }
        // Dark background with faint diagonal streaks and a slight vertical gradient.
        let streak = (std::f64::consts::TAU * (1.7 * u + 1.1 * v)).sin() * 0.6
            + (std::f64::consts::TAU * (4.3 * u - 2.9 * v)).sin() * 0.4;
        p.background + p.background_texture * (streak as f32) + 0.02 * (1.0 - v as f32)
    }

    fn render_scene(&mut self) {
        let r = self.params.resolution;
        let ss = self.params.supersampling;
        let inv = 1.0 / (r * ss) as f64;
        for row in 0..r {
            for col in 0..r {
                let mut acc = 0.0;
                for sy in 0..ss {
                    for sx in 0..ss {
                        let u = ((col * ss + sx) as f64 + 0.5) * inv;
                        let v = ((row * ss + sy) as f64 + 0.5) * inv;
                        acc += self.static_scene_at(u, v);
                    }
                }
                self.scene[row * r + col] = acc / (ss * ss) as f32;
            }
        }
    }

    /// Renders the robot over the cached scene as brightness in `[0, 1]` (no sensor noise),
    /// row-major `resolution x resolution`. `backbone` runs from the base to the tip (world
    /// metres); `ring_arc_length` is the arc length of the segment joint from the base.
    pub fn render_f32(&mut self, backbone: &[[f64; 2]], ring_arc_length: f64, out: &mut Vec<f32>) {
        out.clear();
        out.extend_from_slice(&self.scene);
        if backbone.len() < 2 {
            return;
        }
        let mut pts = std::mem::take(&mut self.pts);
        pts.clear();
        pts.extend(backbone.iter().map(|&p| self.project(p)));
        if let Some(area) = self.tube_area(&pts) {
            self.nearest_backbone(&pts, &area);
            self.shade(&area, ring_arc_length, out);
        }
        self.pts = pts;
    }

    /// A pixel coordinate as a subsample index, clamped to the image.
    fn to_sub(&self, v: f64) -> usize {
        let ss = self.params.supersampling;
        ((v * ss as f64).floor().max(0.0) as usize).min(self.params.resolution * ss)
    }

    /// The subsamples the tube can cover: the backbone's bounding box grown by its radius
    /// (`None` when that is outside the image).
    fn tube_area(&self, pts: &[[f64; 2]]) -> Option<SubArea> {
        let rad = self.tube_radius_px();
        let inv_ss = 1.0 / self.params.supersampling as f64;
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for p in pts {
            x0 = x0.min(p[0]);
            y0 = y0.min(p[1]);
            x1 = x1.max(p[0]);
            y1 = y1.max(p[1]);
        }
        let area = SubArea {
            x0: self.to_sub(x0 - rad - 1.0),
            y0: self.to_sub(y0 - rad - 1.0),
            x1: self.to_sub(x1 + rad + 1.0 + inv_ss),
            y1: self.to_sub(y1 + rad + 1.0 + inv_ss),
        };
        (area.x0 < area.x1 && area.y0 < area.y1).then_some(area)
    }

    /// For every subsample of `area` within the tube's radius of the backbone polyline `pts`
    /// (pixels): the squared distance to the nearest segment and the arc length there (m),
    /// in `best_d2` / `best_s`.
    fn nearest_backbone(&mut self, pts: &[[f64; 2]], area: &SubArea) {
        let side = self.params.resolution * self.params.supersampling;
        let px_per_m = self.params.resolution as f64 / self.params.view_width;
        let rad = self.tube_radius_px();
        let rad2 = (rad * rad) as f32;
        let inv_ss = 1.0 / self.params.supersampling as f64;
        for y in area.y0..area.y1 {
            self.best_d2[y * side + area.x0..y * side + area.x1].fill(f32::INFINITY);
        }
        let mut arc = 0.0;
        for w in pts.windows(2) {
            let (a, b) = (w[0], w[1]);
            let seg_len_px = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
            let sx0 = self.to_sub(a[0].min(b[0]) - rad).max(area.x0);
            let sy0 = self.to_sub(a[1].min(b[1]) - rad).max(area.y0);
            let sx1 = self.to_sub(a[0].max(b[0]) + rad + inv_ss).min(area.x1);
            let sy1 = self.to_sub(a[1].max(b[1]) + rad + inv_ss).min(area.y1);
            let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
            let len2 = ex * ex + ey * ey;
            let inv_len2 = if len2 > 0.0 { 1.0 / len2 } else { 0.0 };
            for sy in sy0..sy1 {
                let wy = (sy as f64 + 0.5) * inv_ss - a[1];
                let row = sy * side;
                for sx in sx0..sx1 {
                    let wx = (sx as f64 + 0.5) * inv_ss - a[0];
                    let t = ((wx * ex + wy * ey) * inv_len2).clamp(0.0, 1.0);
                    let (dx, dy) = (wx - t * ex, wy - t * ey);
                    let d2 = (dx * dx + dy * dy) as f32;
                    let idx = row + sx;
                    if d2 < rad2 && d2 < self.best_d2[idx] {
                        self.best_d2[idx] = d2;
                        self.best_s[idx] = ((arc + t * seg_len_px) / px_per_m) as f32;
                    }
                }
            }
            arc += seg_len_px;
        }
    }

    /// Averages the covered subsamples of each pixel of `area` over the scene: cylindrical
    /// shading across the tube, the dark ring around `ring_arc_length`.
    fn shade(&self, area: &SubArea, ring_arc_length: f64, out: &mut [f32]) {
        let p = &self.params;
        let (r, ss) = (p.resolution, p.supersampling);
        let side = r * ss;
        let rad = self.tube_radius_px();
        let rad2 = (rad * rad) as f32;
        let ring = ring_arc_length as f32;
        let ring_hw = p.ring_half_width as f32;
        let inv_rad2 = 1.0 / rad2;
        let inv_n = 1.0 / (ss * ss) as f32;
        let (cx0, cx1) = (area.x0 / ss, area.x1.div_ceil(ss).min(r));
        let (cy0, cy1) = (area.y0 / ss, area.y1.div_ceil(ss).min(r));
        for row in cy0..cy1 {
            let sy_lo = (row * ss).max(area.y0);
            let sy_hi = ((row + 1) * ss).min(area.y1);
            for col in cx0..cx1 {
                let sx_lo = (col * ss).max(area.x0);
                let sx_hi = ((col + 1) * ss).min(area.x1);
                let mut hits = 0u32;
                let mut shade = 0.0f32;
                for sy in sy_lo..sy_hi {
                    let base = sy * side;
                    for (d2, s) in self.best_d2[base + sx_lo..base + sx_hi]
                        .iter()
                        .zip(&self.best_s[base + sx_lo..base + sx_hi])
                    {
                        if *d2 < rad2 {
                            hits += 1;
                            let profile = (1.0 - d2 * inv_rad2).max(0.0).sqrt();
                            shade += if (s - ring).abs() < ring_hw {
                                p.ring_brightness * (0.8 + 0.2 * profile)
                            } else {
                                p.tube_brightness * (0.72 + 0.28 * profile)
                            };
                        }
                    }
                }
                if hits > 0 {
                    let i = row * r + col;
                    let covered = hits as f32 * inv_n;
                    out[i] = out[i] * (1.0 - covered) + shade * inv_n;
                }
            }
        }
    }

    /// Renders a camera frame as `uint8`, with sensor noise from `rng` (if the noise is > 0).
    pub fn render(
        &mut self,
        backbone: &[[f64; 2]],
        ring_arc_length: f64,
        rng: &mut impl Rng,
        buf: &mut Vec<f32>,
        out: &mut Vec<u8>,
    ) {
        self.render_f32(backbone, ring_arc_length, buf);
        out.clear();
        let sigma = self.params.noise;
        out.extend(buf.iter().map(|&v| {
            let v = if sigma > 0.0 {
                v + sigma * approx_standard_normal(rng)
            } else {
                v
            };
            // Round half up; `as u8` truncates the clamped, non-negative value.
            ((v * 255.0).clamp(0.0, 255.0) + 0.5) as u8
        }));
    }
}

/// A cheap, approximately standard-normal sample: the standardised sum of four 16-bit
/// uniforms from one `u64` (Irwin-Hall, n = 4). Camera noise needs a thousand samples per
/// frame, and this is several times faster than an exact sampler while indistinguishable at
/// 8-bit quantisation.
fn approx_standard_normal(rng: &mut impl Rng) -> f32 {
    let bits = rng.next_u64();
    let sum = (bits & 0xffff) + ((bits >> 16) & 0xffff) + ((bits >> 32) & 0xffff) + (bits >> 48);
    // Mean 2, variance 4/12 in units of 65536.
    ((sum as f32 + 2.0) / 65536.0 - 2.0) * 3.0f32.sqrt()
}

/// Distance from `q` to segment `ab` and the segment parameter `t` in `[0, 1]` of the closest
/// point.
fn point_segment_distance(q: [f64; 2], a: [f64; 2], b: [f64; 2]) -> (f64, f64) {
    let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
    let (wx, wy) = (q[0] - a[0], q[1] - a[1]);
    let len2 = ex * ex + ey * ey;
    let t = if len2 > 0.0 {
        ((wx * ex + wy * ey) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (dx, dy) = (wx - t * ex, wy - t * ey);
    ((dx * dx + dy * dy).sqrt(), t)
}

/// A rectangle of subsamples, `[x0, x1) x [y0, y1)`.
struct SubArea {
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vertical_tube_covers_the_expected_columns() {
        let mut cam = Camera::new(CameraParams {
            noise: 0.0,
            ..CameraParams::default()
        })
        .unwrap();
        let backbone: Vec<[f64; 2]> = (0..=20).map(|i| [0.0, 0.012 * i as f64]).collect();
        let mut img = Vec::new();
        cam.render_f32(&backbone, 0.12, &mut img);
        // The tube (radius ~1.05 px) is centred on column boundary 16: columns 15 and 16 are
        // mostly covered; coverage analytically ~ (1.05 px of 1 px) each side.
        let row = 10;
        let r = cam.resolution();
        assert!(img[row * r + 15] > 0.6 && img[row * r + 16] > 0.6);
        assert!(img[row * r + 12] < 0.2 && img[row * r + 19] < 0.2);
    }

    #[test]
    fn rejects_bad_resolution() {
        let err = Camera::new(CameraParams {
            resolution: 0,
            ..CameraParams::default()
        })
        .unwrap_err();
        assert!(err.to_string().contains("resolution"));
    }
}
