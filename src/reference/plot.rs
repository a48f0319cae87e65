//! A small log-log line plot written as PNG, with an embedded 5x7 bitmap font (drawn here,
//! no font files or system fonts): axes with decade ticks and labels, a title, axis
//! labels, a legend. Enough for `photonstore converge`'s error-against-time figure.

use image::{Rgb, RgbImage};

/// One series of a plot.
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend text.
    pub label: String,
    /// RGB colour.
    pub colour: [u8; 3],
    /// Points (x, y), both > 0 (others are skipped).
    pub points: Vec<(f64, f64)>,
    /// Labels drawn beside the points (empty or one per point).
    pub point_labels: Vec<String>,
    /// Dashed line.
    pub dashed: bool,
}

/// Glyph rows (5 bits each, MSB left) of the characters the plots use; unknown characters
/// draw as a box. Lowercase letters are drawn as uppercase except `e` (exponents).
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        'A' => [0x0E, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'B' => [0x1E, 0x11, 0x11, 0x1E, 0x11, 0x11, 0x1E],
        'C' => [0x0E, 0x11, 0x10, 0x10, 0x10, 0x11, 0x0E],
        'D' => [0x1C, 0x12, 0x11, 0x11, 0x11, 0x12, 0x1C],
        'E' if c == 'e' => [0x00, 0x00, 0x0E, 0x11, 0x1F, 0x10, 0x0E],
        'E' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x1F],
        'F' => [0x1F, 0x10, 0x10, 0x1E, 0x10, 0x10, 0x10],
        'G' => [0x0E, 0x11, 0x10, 0x17, 0x11, 0x11, 0x0F],
        'H' => [0x11, 0x11, 0x11, 0x1F, 0x11, 0x11, 0x11],
        'I' => [0x0E, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'J' => [0x07, 0x02, 0x02, 0x02, 0x02, 0x12, 0x0C],
        'K' => [0x11, 0x12, 0x14, 0x18, 0x14, 0x12, 0x11],
        'L' => [0x10, 0x10, 0x10, 0x10, 0x10, 0x10, 0x1F],
        'M' => [0x11, 0x1B, 0x15, 0x15, 0x11, 0x11, 0x11],
        'N' => [0x11, 0x11, 0x19, 0x15, 0x13, 0x11, 0x11],
        'O' => [0x0E, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'P' => [0x1E, 0x11, 0x11, 0x1E, 0x10, 0x10, 0x10],
        'Q' => [0x0E, 0x11, 0x11, 0x11, 0x15, 0x12, 0x0D],
        'R' => [0x1E, 0x11, 0x11, 0x1E, 0x14, 0x12, 0x11],
        'S' => [0x0F, 0x10, 0x10, 0x0E, 0x01, 0x01, 0x1E],
        'T' => [0x1F, 0x04, 0x04, 0x04, 0x04, 0x04, 0x04],
        'U' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x11, 0x0E],
        'V' => [0x11, 0x11, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'W' => [0x11, 0x11, 0x11, 0x15, 0x15, 0x15, 0x0A],
        'X' => [0x11, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x11],
        'Y' => [0x11, 0x11, 0x11, 0x0A, 0x04, 0x04, 0x04],
        'Z' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x10, 0x1F],
        ' ' => [0; 7],
        '.' => [0, 0, 0, 0, 0, 0x0C, 0x0C],
        ',' => [0, 0, 0, 0, 0x0C, 0x04, 0x08],
        '-' => [0, 0, 0, 0x1F, 0, 0, 0],
        '+' => [0, 0x04, 0x04, 0x1F, 0x04, 0x04, 0],
        '=' => [0, 0, 0x1F, 0, 0x1F, 0, 0],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '/' => [0x01, 0x01, 0x02, 0x04, 0x08, 0x10, 0x10],
        ':' => [0, 0x0C, 0x0C, 0, 0x0C, 0x0C, 0],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '^' => [0x04, 0x0A, 0x11, 0, 0, 0, 0],
        '_' => [0, 0, 0, 0, 0, 0, 0x1F],
        '[' => [0x0E, 0x08, 0x08, 0x08, 0x08, 0x08, 0x0E],
        ']' => [0x0E, 0x02, 0x02, 0x02, 0x02, 0x02, 0x0E],
        _ => [0x1F, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1F],
    }
}

/// Draws `text` with its top-left corner at (x, y), `scale` pixels per font pixel.
pub fn draw_text(img: &mut RgbImage, x: i64, y: i64, text: &str, scale: i64, colour: [u8; 3]) {
    let mut prev = ' ';
    for (k, c) in text.chars().enumerate() {
        // The small e only in numbers (1e4); elsewhere letters are capitals.
        let g = if c == 'e' && !prev.is_ascii_digit() {
            glyph('E')
        } else {
            glyph(c)
        };
        prev = c;
        for (row, bits) in g.iter().enumerate() {
            for col in 0..5 {
                if bits & (0x10 >> col) != 0 {
                    for dy in 0..scale {
                        for dx in 0..scale {
                            put(
                                img,
                                x + (k as i64 * 6 + col) * scale + dx,
                                y + row as i64 * scale + dy,
                                colour,
                            );
                        }
                    }
                }
            }
        }
    }
}

/// Width of `text` in pixels at `scale`.
pub fn text_width(text: &str, scale: i64) -> i64 {
    text.chars().count() as i64 * 6 * scale
}

fn put(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3]) {
    if x >= 0 && y >= 0 && (x as u32) < img.width() && (y as u32) < img.height() {
        img.put_pixel(x as u32, y as u32, Rgb(c));
    }
}

/// A thick line (Bresenham, `w` pixels wide), dashed when `dash > 0` (on/off length).
fn line(img: &mut RgbImage, a: (i64, i64), b: (i64, i64), c: [u8; 3], w: i64, dash: i64) {
    let (dx, dy) = ((b.0 - a.0).abs(), -(b.1 - a.1).abs());
    let (sx, sy) = (
        if a.0 < b.0 { 1 } else { -1 },
        if a.1 < b.1 { 1 } else { -1 },
    );
    let (mut x, mut y, mut err) = (a.0, a.1, dx + dy);
    let mut step = 0i64;
    loop {
        if dash == 0 || (step / dash) % 2 == 0 {
            for oy in -(w / 2)..=(w / 2) {
                for ox in -(w / 2)..=(w / 2) {
                    put(img, x + ox, y + oy, c);
                }
            }
        }
        step += 1;
        if (x, y) == b || step > 100_000 {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x += sx;
        }
        if e2 <= dx {
            err += dx;
            y += sy;
        }
    }
}

/// Formats a decade tick 10^k compactly.
fn decade_label(k: i32) -> String {
    match k {
        -3..=-1 => format!("{}", 10f64.powi(k)),
        0..=4 => format!("{}", 10f64.powi(k) as i64),
        _ => format!("1e{k}"),
    }
}

/// Renders a log-log plot of `series` as PNG bytes (`width` x `height` pixels).
///
/// # Errors
/// PNG encoding failures.
pub fn log_log_png(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    width: u32,
    height: u32,
) -> Result<Vec<u8>, image::ImageError> {
    let mut img = RgbImage::from_pixel(width, height, Rgb([255, 255, 255]));
    let (w, h) = (width as i64, height as i64);
    let (left, right, top, bottom) = (90i64, w - 30, 50i64, h - 70);
    // Data ranges in log10, padded to whole decades.
    let pts = series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|(x, y)| *x > 0.0 && *y > 0.0 && x.is_finite() && y.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in pts {
        x0 = x0.min(x.log10());
        x1 = x1.max(x.log10());
        y0 = y0.min(y.log10());
        y1 = y1.max(y.log10());
    }
    if x0 > x1 {
        (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
    }
    let (x0, x1) = (x0.floor(), x1.ceil().max(x0.floor() + 1.0));
    let (y0, y1) = (y0.floor(), y1.ceil().max(y0.floor() + 1.0));
    let px = |x: f64| left + ((x.log10() - x0) / (x1 - x0) * (right - left) as f64) as i64;
    let py = |y: f64| bottom - ((y.log10() - y0) / (y1 - y0) * (bottom - top) as f64) as i64;
    let (black, grey, light) = ([0, 0, 0], [120, 120, 120], [225, 225, 225]);
    // Grid: decades and the 2..9 minor lines.
    for k in (x0 as i32)..=(x1 as i32) {
        for m in 1..10 {
            let v = 10f64.powi(k) * m as f64;
            if v.log10() > x1 + 1e-9 {
                break;
            }
            let x = px(v);
            line(
                &mut img,
                (x, top),
                (x, bottom),
                if m == 1 { [190; 3] } else { light },
                1,
                0,
            );
        }
        let x = px(10f64.powi(k));
        let t = decade_label(k);
        draw_text(
            &mut img,
            x - text_width(&t, 2) / 2,
            bottom + 8,
            &t,
            2,
            black,
        );
    }
    for k in (y0 as i32)..=(y1 as i32) {
        for m in 1..10 {
            let v = 10f64.powi(k) * m as f64;
            if v.log10() > y1 + 1e-9 {
                break;
            }
            let y = py(v);
            line(
                &mut img,
                (left, y),
                (right, y),
                if m == 1 { [190; 3] } else { light },
                1,
                0,
            );
        }
        let y = py(10f64.powi(k));
        let t = decade_label(k);
        draw_text(&mut img, left - 8 - text_width(&t, 2), y - 7, &t, 2, black);
    }
    line(&mut img, (left, bottom), (right, bottom), black, 1, 0);
    line(&mut img, (left, top), (left, bottom), black, 1, 0);
    draw_text(
        &mut img,
        (w - text_width(title, 2)) / 2,
        15,
        title,
        2,
        black,
    );
    draw_text(
        &mut img,
        (left + right - text_width(x_label, 2)) / 2,
        bottom + 35,
        x_label,
        2,
        black,
    );
    // The y label, written horizontally above the axis (no rotated text).
    draw_text(&mut img, 8, top - 18, y_label, 2, black);
    // Series.
    for s in series {
        let valid: Vec<(usize, (f64, f64))> = s
            .points
            .iter()
            .copied()
            .enumerate()
            .filter(|(_, (x, y))| *x > 0.0 && *y > 0.0 && x.is_finite() && y.is_finite())
            .collect();
        for pair in valid.windows(2) {
            let (a, b) = (pair[0].1, pair[1].1);
            let dash = if s.dashed { 8 } else { 0 };
            line(
                &mut img,
                (px(a.0), py(a.1)),
                (px(b.0), py(b.1)),
                s.colour,
                3,
                dash,
            );
        }
        for (i, (x, y)) in &valid {
            let (cx, cy) = (px(*x), py(*y));
            for oy in -4..=4 {
                for ox in -4..=4 {
                    put(&mut img, cx + ox, cy + oy, s.colour);
                }
            }
            if let Some(t) = s.point_labels.get(*i) {
                draw_text(&mut img, cx + 7, cy + 6, t, 1, grey);
            }
        }
    }
    // Legend, top right.
    let lw = series
        .iter()
        .map(|s| text_width(&s.label, 2))
        .max()
        .unwrap_or(0)
        + 50;
    let (lx, mut ly) = (right - lw - 10, top + 10);
    for s in series {
        let dash = if s.dashed { 8 } else { 0 };
        line(&mut img, (lx, ly + 7), (lx + 36, ly + 7), s.colour, 3, dash);
        draw_text(&mut img, lx + 44, ly, &s.label, 2, black);
        ly += 22;
    }
    let mut out = Vec::new();
    img.write_to(&mut std::io::Cursor::new(&mut out), image::ImageFormat::Png)?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plot_has_ink_in_the_data_colour_and_decodes() {
        let s = Series {
            label: "photonstore".into(),
            colour: [200, 30, 30],
            points: vec![(0.1, 0.5), (1.0, 0.1), (10.0, 0.03)],
            point_labels: vec!["1e4".into(), "1e5".into(), "1e6".into()],
            dashed: false,
        };
        let png = log_log_png("t", "seconds", "rel. RMSE", &[s], 640, 480).unwrap();
        let img = image::load_from_memory(&png).unwrap().to_rgb8();
        let red = img.pixels().filter(|p| p.0 == [200, 30, 30]).count();
        assert!(red > 500, "{red}");
    }
}
