//! Contact sheets: several rgb8 images tiled into one picture.

/// An rgb8 image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Rgb8 {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// Packed pixels.
    pub data: Vec<u8>,
}

impl Rgb8 {
    /// A black image.
    #[must_use]
    pub fn new(width: u32, height: u32) -> Self {
        Self { width, height, data: vec![0; width as usize * height as usize * 3] }
    }

    /// Area-averaged resize to `w`×`h` (box filter over the source footprint
    /// of each target pixel: no aliasing when shrinking).
    #[must_use]
    pub fn resize(&self, w: u32, h: u32) -> Self {
        let mut out = Self::new(w, h);
        let sx = f64::from(self.width) / f64::from(w);
        let sy = f64::from(self.height) / f64::from(h);
        for y in 0..h {
            let y0 = (f64::from(y) * sy) as u32;
            let y1 = ((f64::from(y + 1) * sy).ceil() as u32).clamp(y0 + 1, self.height);
            for x in 0..w {
                let x0 = (f64::from(x) * sx) as u32;
                let x1 = ((f64::from(x + 1) * sx).ceil() as u32).clamp(x0 + 1, self.width);
                let mut acc = [0u32; 3];
                for yy in y0..y1 {
                    for xx in x0..x1 {
                        let i = (yy as usize * self.width as usize + xx as usize) * 3;
                        for (a, &p) in acc.iter_mut().zip(&self.data[i..i + 3]) {
                            *a += u32::from(p);
                        }
                    }
                }
                let n = (y1 - y0) * (x1 - x0);
                let o = (y as usize * w as usize + x as usize) * 3;
                for (t, a) in out.data[o..o + 3].iter_mut().zip(acc) {
                    *t = ((a + n / 2) / n) as u8;
                }
            }
        }
        out
    }

    /// Copy `src` with its top-left corner at (x, y), clipped.
    pub fn blit(&mut self, src: &Self, x: u32, y: u32) {
        for sy in 0..src.height {
            let ty = y + sy;
            if ty >= self.height {
                break;
            }
            let n = src.width.min(self.width.saturating_sub(x)) as usize * 3;
            let s = sy as usize * src.width as usize * 3;
            let t = (ty as usize * self.width as usize + x as usize) * 3;
            self.data[t..t + n].copy_from_slice(&src.data[s..s + n]);
        }
    }

    /// Set one pixel if inside.
    pub fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.width && (y as u32) < self.height {
            let i = (y as usize * self.width as usize + x as usize) * 3;
            self.data[i..i + 3].copy_from_slice(&c);
        }
    }
}

/// Tile `images` in rows of `cols`, each scaled to `tile_w` wide (keeping
/// its aspect), with a `gap`-pixel dark border.
#[must_use]
pub fn contact_sheet(images: &[Rgb8], cols: u32, tile_w: u32, gap: u32) -> Rgb8 {
    let cols = cols.max(1);
    let tiles: Vec<Rgb8> = images
        .iter()
        .map(|im| {
            let th = (u64::from(im.height) * u64::from(tile_w) / u64::from(im.width.max(1))).max(1) as u32;
            im.resize(tile_w, th)
        })
        .collect();
    let rows = (tiles.len() as u32).div_ceil(cols);
    let row_h: Vec<u32> = (0..rows)
        .map(|r| tiles.iter().skip((r * cols) as usize).take(cols as usize).map(|t| t.height).max().unwrap_or(0))
        .collect();
    let w = cols * tile_w + (cols + 1) * gap;
    let h = row_h.iter().sum::<u32>() + (rows + 1) * gap;
    let mut sheet = Rgb8::new(w, h);
    sheet.data.iter_mut().for_each(|p| *p = 24);
    let mut y = gap;
    for r in 0..rows {
        for c in 0..cols {
            if let Some(t) = tiles.get((r * cols + c) as usize) {
                sheet.blit(t, gap + c * (tile_w + gap), y);
            }
        }
        y += row_h[r as usize] + gap;
    }
    sheet
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resize_averages() {
        let mut im = Rgb8::new(2, 2);
        im.data = vec![0, 0, 0, 100, 100, 100, 200, 200, 200, 100, 100, 100];
        assert_eq!(im.resize(1, 1).data, vec![100, 100, 100]);
    }

    #[test]
    fn sheet_layout() {
        let ims = vec![Rgb8::new(40, 30); 5];
        let s = contact_sheet(&ims, 3, 20, 2);
        assert_eq!((s.width, s.height), (3 * 20 + 4 * 2, 2 * 15 + 3 * 2));
    }
}
