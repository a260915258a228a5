//! Pictures of the contact sheet: pictures scaled to a common height side
//! by side, filled dots with a dark ring at the correspondences, 1-px lines
//! between linked pictures, rows stacked with gaps. No text (no fonts).

pub use donkit_views::sheet::Rgb8;

/// A picture being drawn on.
pub type Canvas = Rgb8;

/// Background grey level of the sheet.
pub const BACKGROUND: u8 = 24;

/// PNG bytes of `img` (`best`: smallest file, for reports; else fast).
#[must_use]
pub fn png(img: &Rgb8, best: bool) -> Vec<u8> {
    use image::codecs::png::{CompressionType, FilterType, PngEncoder};
    use image::ImageEncoder;
    let mut out = Vec::new();
    let (c, f) =
        if best { (CompressionType::Best, FilterType::Adaptive) } else { (CompressionType::Fast, FilterType::Sub) };
    PngEncoder::new_with_quality(&mut out, c, f)
        .write_image(&img.data, img.width, img.height, image::ExtendedColorType::Rgb8)
        .expect("PNG encoding into memory of a consistent buffer");
    out
}

/// Width of a `w`×`h` picture scaled to height `th` (aspect kept, ≥ 1).
#[must_use]
pub fn scaled_width(w: u32, h: u32, th: u32) -> u32 {
    ((u64::from(w) * u64::from(th) + u64::from(h.max(1)) / 2) / u64::from(h.max(1))).max(1) as u32
}

/// Fill the pixels whose centres lie within `r` of (x, y) (pixel-corner coordinates).
pub fn disk(c: &mut Canvas, x: f64, y: f64, r: f64, color: [u8; 3]) {
    let (x0, x1) = ((x - r).floor() as i64, (x + r).ceil() as i64);
    let (y0, y1) = ((y - r).floor() as i64, (y + r).ceil() as i64);
    for j in y0..=y1 {
        for i in x0..=x1 {
            let (dx, dy) = (i as f64 + 0.5 - x, j as f64 + 0.5 - y);
            if dx * dx + dy * dy <= r * r {
                c.put(i, j, color);
            }
        }
    }
}

/// A 1-px line from `a` to `b` (pixel-corner coordinates), one sample per pixel step.
pub fn line(c: &mut Canvas, a: [f64; 2], b: [f64; 2], color: [u8; 3]) {
    let steps = (b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil().max(1.0) as i64;
    for s in 0..=steps {
        let t = s as f64 / steps as f64;
        let (x, y) = (a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1]));
        c.put(x.floor() as i64, y.floor() as i64, color);
    }
}

/// Where an idx point of a `w`×`h` picture lands on its scaled tile at `x_off`
/// (pixel-corner coordinates of the canvas).
#[must_use]
pub fn tile_point(p: [f64; 2], w: u32, h: u32, tw: u32, th: u32, x_off: u32) -> [f64; 2] {
    [f64::from(x_off) + (p[0] + 0.5) * f64::from(tw) / f64::from(w), (p[1] + 0.5) * f64::from(th) / f64::from(h)]
}

/// Draw a dot: dark ring, then the colour.
pub fn dot(c: &mut Canvas, p: [f64; 2], color: [u8; 3]) {
    disk(c, p[0], p[1], 3.2, [0, 0, 0]);
    disk(c, p[0], p[1], 2.2, color);
}

/// One sheet row: `tiles` scaled to height `th`, `gap` px apart and at both
/// ends; lines between tiles `linked[0]` and `linked[1]`, then the dots.
#[must_use]
pub fn row(tiles: &[&Shown], th: u32, gap: u32, lines: &[(usize, [f64; 2], [f64; 2])], linked: [usize; 2]) -> Canvas {
    let widths: Vec<u32> = tiles.iter().map(|t| scaled_width(t.image.width, t.image.height, th)).collect();
    let width = gap + widths.iter().map(|w| w + gap).sum::<u32>();
    let mut c = Rgb8::new(width, th);
    c.data.fill(BACKGROUND);
    let mut offsets = Vec::with_capacity(tiles.len());
    let mut x = gap;
    for (t, &tw) in tiles.iter().zip(&widths) {
        c.blit(&t.image.resize(tw, th), x, 0);
        offsets.push(x);
        x += tw + gap;
    }
    let place = |k: usize, p: [f64; 2]| {
        let t = &tiles[k].image;
        tile_point(p, t.width, t.height, widths[k], th, offsets[k])
    };
    for &(i, a, b) in lines {
        line(&mut c, place(linked[0], a), place(linked[1], b), point_color(i));
    }
    for (k, t) in tiles.iter().enumerate() {
        for &(i, p) in &t.points {
            dot(&mut c, place(k, p), point_color(i));
        }
    }
    c
}

/// Rows stacked top to bottom, `gap` px apart and at the top and bottom,
/// left-aligned on a sheet as wide as the widest row.
#[must_use]
pub fn stack(rows: &[Canvas], gap: u32) -> Canvas {
    let width = rows.iter().map(|r| r.width).max().unwrap_or(1).max(1);
    let height = gap + rows.iter().map(|r| r.height + gap).sum::<u32>();
    let mut sheet = Rgb8::new(width, height);
    sheet.data.fill(BACKGROUND);
    let mut y = gap;
    for r in rows {
        sheet.blit(r, 0, y);
        y += r.height + gap;
    }
    sheet
}

/// Two pictures side by side (top-aligned, black where the shorter one ends).
#[must_use]
pub fn side_by_side(a: &Rgb8, b: &Rgb8) -> Rgb8 {
    let mut c = Rgb8::new(a.width + b.width, a.height.max(b.height));
    c.blit(a, 0, 0);
    c.blit(b, a.width, 0);
    c
}

/// The colour of correspondence `i` (the same in every picture and topic):
/// hues spaced by the golden ratio, full saturation.
#[must_use]
pub fn point_color(i: usize) -> [u8; 3] {
    let h = (i as f64 * 0.618_033_988_749_895).fract() * 6.0;
    let x = 1.0 - (h % 2.0 - 1.0).abs();
    let (r, g, b) = match h as u32 {
        0 => (1.0, x, 0.0),
        1 => (x, 1.0, 0.0),
        2 => (0.0, 1.0, x),
        3 => (0.0, x, 1.0),
        4 => (x, 0.0, 1.0),
        _ => (1.0, 0.0, x),
    };
    let c = |v: f64| (55.0 + 200.0 * v).round() as u8;
    [c(r), c(g), c(b)]
}

/// One image with its points (idx convention) for drawing and annotating.
#[derive(Debug, Clone)]
pub struct Shown {
    /// Picture.
    pub image: Rgb8,
    /// Encoded bytes for the MCAP (`png` or `jpeg`).
    pub encoded: Vec<u8>,
    /// `png` or `jpeg`.
    pub format: &'static str,
    /// Points, idx, with the index of their colour.
    pub points: Vec<(usize, [f64; 2])>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dots_lines_and_layout() {
        let img = Rgb8::new(40, 30);
        let shown =
            |pts: Vec<(usize, [f64; 2])>| Shown { image: img.clone(), encoded: Vec::new(), format: "png", points: pts };
        let (a, b) = (shown(vec![(0, [10.0, 5.0])]), shown(vec![(0, [30.0, 20.0])]));
        let r = row(&[&a, &b], 60, 4, &[(0, [10.0, 5.0], [30.0, 20.0])], [0, 1]);
        assert_eq!((r.width, r.height), (4 + 80 + 4 + 80 + 4, 60));
        let at = |c: &Canvas, p: [f64; 2]| {
            let i = (p[1].floor() as usize * c.width as usize + p[0].floor() as usize) * 3;
            [c.data[i], c.data[i + 1], c.data[i + 2]]
        };
        // The dot of A at idx (10, 5) scaled ×2 sits at (4 + 21, 11) in pixel-corner coordinates.
        assert_eq!(tile_point([10.0, 5.0], 40, 30, 80, 60, 4), [25.0, 11.0]);
        assert_eq!(at(&r, [25.0, 11.0]), super::point_color(0));
        // Half-way along the line, away from both dots, the line has the point's colour.
        let mid = [f64::midpoint(25.0, 149.0), f64::midpoint(11.0, 41.0)];
        let ok = (-1..=1).any(|d| at(&r, [mid[0], mid[1] + f64::from(d)]) == super::point_color(0));
        assert!(ok, "line pixel near {mid:?}");
        let s = stack(&[r.clone(), r], 4);
        assert_eq!((s.width, s.height), (172, 4 + 60 + 4 + 60 + 4));
        assert_eq!(scaled_width(160, 120, 200), 267);
    }
}
