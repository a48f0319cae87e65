//! A log-log line plot as SVG (plotters' SVG backend): decade axes with labels, a title,
//! axis labels, a legend and point labels. Text stays text, drawn by whatever shows the
//! file (the web viewer, a browser), so no font is needed here. Enough for
//! `photonstore converge`'s error-against-time figure.

use plotters::prelude::*;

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

/// The positive, finite points of `s`, each with its label.
fn drawable(s: &Series) -> Vec<((f64, f64), Option<&str>)> {
    s.points
        .iter()
        .enumerate()
        .filter(|(_, (x, y))| *x > 0.0 && *y > 0.0 && x.is_finite() && y.is_finite())
        .map(|(i, &p)| (p, s.point_labels.get(i).map(String::as_str)))
        .collect()
}

/// The decades around every drawable point of every series (one decade when there are
/// none, or all points share one value).
fn decade_range(series: &[Series], coord: fn((f64, f64)) -> f64) -> std::ops::Range<f64> {
    let logs: Vec<f64> = series
        .iter()
        .flat_map(drawable)
        .map(|(p, _)| coord(p).log10())
        .collect();
    let lo = logs.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = logs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if lo > hi {
        return 1.0..10.0;
    }
    let (lo, hi) = (lo.floor(), hi.ceil().max(lo.floor() + 1.0));
    10f64.powf(lo)..10f64.powf(hi)
}

/// Renders a log-log plot of `series` as an SVG document (`width` x `height` pixels).
///
/// # Errors
/// The drawing backend's message.
pub fn log_log_svg(
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    width: u32,
    height: u32,
) -> Result<String, String> {
    let mut svg = String::new();
    draw(&mut svg, title, x_label, y_label, series, (width, height)).map_err(|e| e.to_string())?;
    Ok(svg)
}

fn draw<'a>(
    svg: &'a mut String,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    size: (u32, u32),
) -> Result<(), Box<dyn std::error::Error + 'a>> {
    let root = SVGBackend::with_string(svg, size).into_drawing_area();
    root.fill(&WHITE)?;
    let x = decade_range(series, |p| p.0);
    let y = decade_range(series, |p| p.1);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(20)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d(x.log_scale(), y.log_scale())?;
    chart
        .configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for s in series {
        let [r, g, b] = s.colour;
        let colour = RGBColor(r, g, b);
        let points = drawable(s);
        let line = points.iter().map(|(p, _)| *p);
        let style = colour.stroke_width(2);
        let drawn = if s.dashed {
            chart.draw_series(DashedLineSeries::new(line, 8, 5, style))?
        } else {
            chart.draw_series(LineSeries::new(line, style))?
        };
        drawn.label(s.label.as_str()).legend(move |(x, y)| {
            PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(2))
        });
        chart.draw_series(
            points
                .iter()
                .map(|(p, _)| Circle::new(*p, 3, colour.filled())),
        )?;
        chart.draw_series(points.iter().filter_map(|(p, l)| {
            l.map(|l| {
                Text::new(
                    l.to_string(),
                    *p,
                    ("sans-serif", 12).into_font().color(&colour),
                )
            })
        }))?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK)
        .draw()?;
    root.present()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plot_draws_each_series_in_its_colour_with_its_labels() {
        let s = Series {
            label: "photonstore".into(),
            colour: [200, 30, 30],
            points: vec![(0.1, 0.5), (1.0, 0.1), (10.0, 0.03), (-1.0, 0.2)],
            point_labels: vec!["1e4".into(), "1e5".into(), "1e6".into(), "x".into()],
            dashed: false,
        };
        let t = Series {
            label: "reference".into(),
            colour: [40, 80, 200],
            points: vec![(0.5, 0.2), (5.0, 0.06)],
            point_labels: Vec::new(),
            dashed: true,
        };
        let svg = log_log_svg(
            "error against time",
            "seconds",
            "rel. RMSE",
            &[s, t],
            640,
            480,
        )
        .unwrap();
        assert!(svg.starts_with("<svg"), "{}", &svg[..svg.len().min(200)]);
        let lower = svg.to_ascii_lowercase();
        assert!(lower.contains("#c81e1e"), "no line in the first colour");
        assert!(lower.contains("#2850c8"), "no line in the second colour");
        for text in [
            "error against time",
            "seconds",
            "rel. RMSE",
            "photonstore",
            "1e5",
        ] {
            assert!(svg.contains(text), "{text} missing");
        }
        assert!(!svg.contains(">x<"), "a point with x <= 0 was drawn");
        assert!(log_log_svg("empty", "x", "y", &[], 320, 240).is_ok());
    }
}
