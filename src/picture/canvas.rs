//! A palette-indexed raster with the few drawing operations pictures need.

/// RGB of each palette index (see `picture::colour`): background, grid, eight point heights
/// (dark to light grey, so that no point looks like a box), ground truth (green), prediction
/// (red), twelve candidate score levels (a plasma-like ramp without green: dark purple, low,
/// through magenta and orange to yellow, high).
pub const PALETTE: [[u8; 3]; 24] = [
    [16, 18, 24],
    [40, 44, 54],
    [70, 74, 84],
    [92, 96, 106],
    [116, 120, 130],
    [140, 144, 152],
    [164, 168, 176],
    [188, 192, 198],
    [212, 214, 218],
    [236, 238, 240],
    [64, 224, 96],
    [255, 48, 48],
    [72, 20, 150],
    [104, 12, 166],
    [134, 16, 166],
    [160, 34, 156],
    [182, 54, 140],
    [202, 74, 122],
    [218, 96, 104],
    [232, 118, 86],
    [242, 144, 66],
    [248, 172, 48],
    [248, 204, 40],
    [240, 240, 36],
];

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Canvas {
    pub width: usize,
    pub height: usize,
    /// Row-major palette indices.
    pub pixels: Vec<u8>,
}

impl Canvas {
    pub fn new(width: usize, height: usize, fill: u8) -> Canvas {
        Canvas {
            width,
            height,
            pixels: vec![fill; width * height],
        }
    }

    pub fn get(&self, col: usize, row: usize) -> Option<u8> {
        (col < self.width && row < self.height).then(|| self.pixels[row * self.width + col])
    }

    /// Sets a pixel; one outside the canvas is ignored (drawings are clipped).
    pub fn set(&mut self, col: i64, row: i64, index: u8) {
        if col >= 0 && row >= 0 && (col as usize) < self.width && (row as usize) < self.height {
            self.pixels[row as usize * self.width + col as usize] = index;
        }
    }

    /// How many pixels hold an index of `range`.
    pub fn count(&self, range: std::ops::Range<u8>) -> usize {
        self.pixels.iter().filter(|p| range.contains(p)).count()
    }

    pub fn hline(&mut self, row: i64, index: u8) {
        for col in 0..self.width as i64 {
            self.set(col, row, index);
        }
    }

    pub fn vline(&mut self, col: i64, index: u8) {
        for row in 0..self.height as i64 {
            self.set(col, row, index);
        }
    }

    /// A straight line between two pixel positions, `thickness` pixels wide (DDA over the
    /// longer axis); a line far outside the canvas costs nothing beyond its clipped length.
    pub fn line(&mut self, from: (f64, f64), to: (f64, f64), index: u8, thickness: i64) {
        let (Some(from), Some(to)) = (self.clip(from), self.clip(to)) else {
            return;
        };
        let (dx, dy) = (to.0 - from.0, to.1 - from.1);
        let steps = dx.abs().max(dy.abs()).ceil().max(1.0);
        let lo = -(thickness - 1) / 2;
        let hi = thickness / 2;
        for i in 0..=steps as i64 {
            let t = i as f64 / steps;
            let col = (from.0 + t * dx).floor() as i64;
            let row = (from.1 + t * dy).floor() as i64;
            for a in lo..=hi {
                for b in lo..=hi {
                    self.set(col + a, row + b, index);
                }
            }
        }
    }

    /// Keeps a line's end within a margin of the canvas, so a box far away draws nothing
    /// instead of walking millions of steps.
    fn clip(&self, p: (f64, f64)) -> Option<(f64, f64)> {
        let limit = 4.0 * self.width.max(self.height) as f64;
        (p.0.is_finite() && p.1.is_finite() && p.0.abs() < limit && p.1.abs() < limit).then_some(p)
    }

    /// RGB bytes, row-major (for tests and viewers that want plain colour).
    pub fn to_rgb(&self) -> Vec<u8> {
        self.pixels
            .iter()
            .flat_map(|&i| PALETTE[usize::from(i) % PALETTE.len()])
            .collect()
    }
}
