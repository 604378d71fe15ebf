//! The drawing canvas: the user paints the robot's shape on a camera-sized grid that becomes
//! a target image. The brush paints a soft disc (the camera blurs the robot's edge), the
//! eraser paints the background back, strokes are interpolated between pointer events so a
//! fast drag leaves no gaps.

/// Brush or eraser.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tool {
    /// Paints `intensity`.
    Brush,
    /// Paints the background level.
    Eraser,
}

/// A drawing of `side x side` pixels in `[0, 1]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Drawing {
    /// Pixels, row-major, row 0 at the robot's base.
    pub pixels: Vec<f32>,
    /// Side in pixels.
    pub side: usize,
    /// The background level (the camera's empty scene).
    pub background: f32,
    last: Option<(f32, f32)>,
}

impl Drawing {
    /// A blank drawing with this background level.
    pub fn new(side: usize, background: f32) -> Self {
        Self {
            pixels: vec![background; side * side],
            side,
            background,
            last: None,
        }
    }

    /// Starts from an image (e.g. a saved state's decoded image).
    pub fn from_image(image: &[f32], side: usize, background: f32) -> Result<Self, String> {
        if image.len() != side * side {
            return Err(format!(
                "the image has {} pixels, the drawing {side}x{side}",
                image.len()
            ));
        }
        Ok(Self {
            pixels: image.iter().map(|v| v.clamp(0.0, 1.0)).collect(),
            side,
            background,
            last: None,
        })
    }

    /// The background level of an observation: its median (most of the frame is empty).
    pub fn background_of(image: &[f32]) -> f32 {
        let mut v: Vec<f32> = image.iter().copied().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return 0.0;
        }
        v.sort_by(f32::total_cmp);
        v[v.len() / 2]
    }

    /// Clears to the background.
    pub fn clear(&mut self) {
        self.pixels.fill(self.background);
        self.last = None;
    }

    /// Canvas coordinates (`x`, `y` in CSS pixels on a canvas `width` x `height`) to grid
    /// coordinates (pixel centres at `i + 0.5`).
    pub fn to_grid(&self, x: f64, y: f64, width: f64, height: f64) -> (f32, f32) {
        let s = self.side as f64;
        ((x / width * s) as f32, (y / height * s) as f32)
    }

    fn stamp(&mut self, cx: f32, cy: f32, radius: f32, tool: Tool, intensity: f32) {
        let target = match tool {
            Tool::Brush => intensity.clamp(0.0, 1.0),
            Tool::Eraser => self.background,
        };
        let r = radius.max(0.5);
        let reach = r + 1.0;
        let side = self.side as i64;
        let (x0, x1) = ((cx - reach).floor() as i64, (cx + reach).ceil() as i64);
        let (y0, y1) = ((cy - reach).floor() as i64, (cy + reach).ceil() as i64);
        for py in y0.max(0)..y1.min(side) {
            for px in x0.max(0)..x1.min(side) {
                let d = ((px as f32 + 0.5 - cx).powi(2) + (py as f32 + 0.5 - cy).powi(2)).sqrt();
                // Full cover inside the radius, a one-pixel linear edge outside it.
                let cover = (r + 0.5 - d).clamp(0.0, 1.0);
                if cover <= 0.0 {
                    continue;
                }
                let p = &mut self.pixels[(py * side + px) as usize];
                let blended = *p + (target - *p) * cover;
                *p = match tool {
                    // The brush never darkens what is painted brighter already, the eraser
                    // only takes paint away.
                    Tool::Brush if target >= self.background => p.max(blended),
                    _ => blended,
                };
            }
        }
    }

    /// Paints at grid point `(x, y)`, joined to the previous point of the same stroke.
    pub fn paint(&mut self, x: f32, y: f32, radius: f32, tool: Tool, intensity: f32) {
        match self.last {
            Some((lx, ly)) => {
                let d = ((x - lx).powi(2) + (y - ly).powi(2)).sqrt();
                let n = (d / 0.5).ceil().max(1.0) as usize;
                for i in 1..=n {
                    let a = i as f32 / n as f32;
                    self.stamp(lx + (x - lx) * a, ly + (y - ly) * a, radius, tool, intensity);
                }
            }
            None => self.stamp(x, y, radius, tool, intensity),
        }
        self.last = Some((x, y));
    }

    /// Ends a stroke (pointer up or leave).
    pub fn end_stroke(&mut self) {
        self.last = None;
    }

    /// True when nothing differs from a uniform image (nothing to plan for).
    pub fn is_empty(&self) -> bool {
        let (lo, hi) = self
            .pixels
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), v| (a.min(*v), b.max(*v)));
        hi - lo < 1e-3
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dab_covers_the_disc_and_leaves_the_rest() {
        let mut d = Drawing::new(32, 0.1);
        assert!(d.is_empty());
        d.paint(16.0, 16.0, 2.0, Tool::Brush, 0.9);
        d.end_stroke();
        assert!(!d.is_empty());
        // Pixel centres within the radius are fully painted, far ones untouched.
        assert_eq!(d.pixels[16 * 32 + 16], 0.9);
        assert_eq!(d.pixels[15 * 32 + 15], 0.9);
        assert_eq!(d.pixels[16 * 32 + 25], 0.1);
        assert_eq!(d.pixels[0], 0.1);
        // The painted area: the integral of the one-pixel linear edge, pi (r^2 + 1/4).
        let painted: f32 = d.pixels.iter().map(|v| (v - 0.1) / 0.8).sum();
        let disc = std::f32::consts::PI * (2.0f32.powi(2) + 0.25);
        assert!((painted - disc).abs() < 1.0, "{painted} vs {disc}");
        // The eraser restores the background.
        d.paint(16.0, 16.0, 4.0, Tool::Eraser, 0.9);
        assert!(d.is_empty());
        assert!(d.pixels.iter().all(|v| (v - 0.1).abs() < 1e-6));
    }

    #[test]
    fn a_fast_stroke_is_continuous_and_off_canvas_points_are_clipped() {
        let mut d = Drawing::new(32, 0.0);
        d.paint(2.0, 5.5, 0.5, Tool::Brush, 1.0);
        d.paint(30.0, 5.5, 0.5, Tool::Brush, 1.0);
        for x in 2..30 {
            assert!(d.pixels[5 * 32 + x] > 0.9, "gap at x = {x}");
        }
        d.end_stroke();
        d.paint(-10.0, 40.0, 3.0, Tool::Brush, 1.0); // nothing to paint, no panic
        let (gx, gy) = d.to_grid(128.0, 64.0, 256.0, 256.0);
        assert_eq!((gx, gy), (16.0, 8.0));
        d.clear();
        assert!(d.is_empty());
    }

    #[test]
    fn starts_from_an_image_and_finds_its_background() {
        let mut img = vec![0.1f32; 1024];
        img[100] = 0.9;
        img[101] = 0.8;
        assert_eq!(Drawing::background_of(&img), 0.1);
        let d = Drawing::from_image(&img, 32, 0.1).unwrap();
        assert!(!d.is_empty());
        assert!(
            Drawing::from_image(&img[..10], 32, 0.1)
                .unwrap_err()
                .contains("10 pixels")
        );
    }
}
