//! PNG plots with words: a title, axes with units and tick labels, and a legend, drawn by
//! plotters into a pixel buffer with the DejaVu Sans font embedded in the binary (no system font
//! is read). Line charts and top views ([`chart`]), and image grids with their row and column
//! titles ([`comparison_grid`]).

use image::RgbImage;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};
use std::sync::Once;

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mark {
    /// A polyline through the points.
    Line,
    /// A diagonal cross at each point.
    Cross,
    /// A hollow square at each point.
    Square,
}

/// One series: points in data units, colour, mark, and its legend label (series with the same
/// label share one legend entry; `None`: not in the legend).
#[derive(Debug, Clone)]
pub struct Series {
    /// Legend label.
    pub label: Option<String>,
    /// Points in data units.
    pub points: Vec<(f64, f64)>,
    /// Colour.
    pub color: [u8; 3],
    /// Mark.
    pub mark: Mark,
}

impl Series {
    /// A labelled polyline.
    pub fn line(label: &str, points: Vec<(f64, f64)>, color: [u8; 3]) -> Self {
        Self {
            label: Some(label.to_owned()),
            points,
            color,
            mark: Mark::Line,
        }
    }
}

/// Words around a chart.
#[derive(Debug, Clone)]
pub struct Chart<'a> {
    /// Title above the plot.
    pub title: &'a str,
    /// x-axis label with its unit.
    pub x_label: &'a str,
    /// y-axis label with its unit.
    pub y_label: &'a str,
    /// Same data units per pixel on both axes (maps, top views).
    pub equal_aspect: bool,
    /// Logarithmic y axis (values ≤ 0 are left out).
    pub log_y: bool,
}

/// Colours of the series: ground truth black, estimate red, then blue, green.
pub const COLORS: [[u8; 3]; 4] = [[20, 20, 20], [220, 40, 30], [30, 90, 220], [30, 160, 60]];

static FONT: Once = Once::new();

/// Registers the embedded font once per process; every drawing call needs it.
fn fonts() {
    FONT.call_once(|| {
        // DejaVu Sans parses; a failure here would be a broken dependency, reported as missing
        // text (plotters then returns a font error, which the callers turn into a plain plot).
        let _ = register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
        let _ = register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold());
    });
}

type DrawResult<T> = Result<T, Box<dyn std::error::Error>>;

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// The data bounds of `series`, padded by 5 %, and stretched to equal units per pixel over a
/// `pw`×`ph` plot area when `equal`.
fn bounds(series: &[Series], equal: bool, pw: f64, ph: f64) -> (f64, f64, f64, f64) {
    let pts = series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|p| p.0.is_finite() && p.1.is_finite());
    let (mut x0, mut x1, mut y0, mut y1) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in pts {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y0 = y0.min(y);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        return (0.0, 1.0, 0.0, 1.0);
    }
    let pad = |a: f64, b: f64| {
        let r = (b - a).max(1e-9);
        (a - 0.05 * r, b + 0.05 * r)
    };
    let ((mut x0, mut x1), (mut y0, mut y1)) = (pad(x0, x1), pad(y0, y1));
    if equal {
        let per = ((x1 - x0) / pw).max((y1 - y0) / ph);
        let (cx, cy) = (0.5 * (x0 + x1), 0.5 * (y0 + y1));
        x0 = cx - 0.5 * per * pw;
        x1 = cx + 0.5 * per * pw;
        y0 = cy - 0.5 * per * ph;
        y1 = cy + 0.5 * per * ph;
    }
    (x0, x1, y0, y1)
}

fn draw_chart(buf: &mut [u8], w: u32, h: u32, c: &Chart, series: &[Series]) -> DrawResult<()> {
    let root = BitMapBackend::with_buffer(buf, (w, h)).into_drawing_area();
    root.fill(&WHITE)?;
    let (label_x, label_y, caption, margin) = (50u32, 70u32, 30u32, 15u32);
    let pw = f64::from(w.saturating_sub(label_y + 2 * margin).max(10));
    let ph = f64::from(h.saturating_sub(label_x + caption + 2 * margin).max(10));
    let mut builder = ChartBuilder::on(&root);
    builder
        .caption(c.title, ("sans-serif", 20))
        .margin(margin)
        .x_label_area_size(label_x)
        .y_label_area_size(label_y);
    if c.log_y {
        let positive: Vec<Series> = series
            .iter()
            .map(|s| Series {
                points: s.points.iter().copied().filter(|p| p.1 > 0.0).collect(),
                ..s.clone()
            })
            .collect();
        let (x0, x1, _, _) = bounds(&positive, false, pw, ph);
        let ys = positive.iter().flat_map(|s| s.points.iter().map(|p| p.1));
        let (lo, hi) = ys.fold((f64::INFINITY, 0.0f64), |(a, b), y| (a.min(y), b.max(y)));
        // Headroom above the data for the legend box.
        let (lo, hi) = if lo.is_finite() {
            (lo / 1.5, hi * 8.0)
        } else {
            (0.1, 10.0)
        };
        let mut chart = builder.build_cartesian_2d(x0..x1, (lo..hi).log_scale())?;
        chart
            .configure_mesh()
            .x_desc(c.x_label)
            .y_desc(c.y_label)
            .y_label_formatter(&|v| {
                let t = format!("{v:.3}");
                t.trim_end_matches('0').trim_end_matches('.').to_string()
            })
            .label_style(("sans-serif", 13))
            .axis_desc_style(("sans-serif", 15))
            .light_line_style(TRANSPARENT)
            .draw()?;
        draw_series(&mut chart, &positive)?;
    } else {
        let (x0, x1, y0, y1) = bounds(series, c.equal_aspect, pw, ph);
        let mut chart = builder.build_cartesian_2d(x0..x1, y0..y1)?;
        chart
            .configure_mesh()
            .x_desc(c.x_label)
            .y_desc(c.y_label)
            .label_style(("sans-serif", 13))
            .axis_desc_style(("sans-serif", 15))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        draw_series(&mut chart, series)?;
    }
    root.present()?;
    Ok(())
}

/// The series and their legend, on a chart of either y scale.
fn draw_series<'a, Y>(
    chart: &mut ChartContext<
        'a,
        BitMapBackend<'a>,
        Cartesian2d<plotters::coord::types::RangedCoordf64, Y>,
    >,
    series: &[Series],
) -> DrawResult<()>
where
    Y: plotters::coord::ranged1d::Ranged<ValueType = f64>,
{
    let mut labelled = std::collections::HashSet::new();
    for s in series {
        let color = rgb(s.color);
        let style = color.stroke_width(2);
        let anno = match s.mark {
            Mark::Line => chart.draw_series(LineSeries::new(s.points.iter().copied(), style))?,
            Mark::Cross => chart.draw_series(
                s.points
                    .iter()
                    .map(|&p| Cross::new(p, 5, color.stroke_width(2))),
            )?,
            Mark::Square => chart.draw_series(s.points.iter().map(|&p| {
                EmptyElement::at(p) + Rectangle::new([(-6, -6), (6, 6)], color.stroke_width(2))
            }))?,
        };
        if let Some(l) = &s.label
            && labelled.insert(l.clone())
        {
            let mark = s.mark;
            anno.label(l.as_str())
                .legend(move |(x, y)| -> DynElement<BitMapBackend, (i32, i32)> {
                    match mark {
                        Mark::Line => {
                            PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                                .into_dyn()
                        }
                        Mark::Cross => Cross::new((x + 10, y), 5, color.stroke_width(2)).into_dyn(),
                        Mark::Square => {
                            Rectangle::new([(x + 4, y - 6), (x + 16, y + 6)], color.stroke_width(2))
                                .into_dyn()
                        }
                    }
                });
        }
    }
    if !labelled.is_empty() {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()?;
    }
    Ok(())
}

/// A chart of `series` with its words, `width`×`height` pixels.
pub fn chart(c: &Chart, series: &[Series], width: u32, height: u32) -> RgbImage {
    fonts();
    let mut buf = vec![0u8; (width * height * 3) as usize];
    if let Err(e) = draw_chart(&mut buf, width, height, c, series) {
        // Only a font failure can get here (the buffer is sized above): say so in the log.
        eprintln!("plot {:?}: {e}", c.title);
    }
    RgbImage::from_raw(width, height, buf).unwrap_or_else(|| RgbImage::new(width, height))
}

/// One row of a comparison grid: its label, ground truth and render (linear RGB).
pub type GridRow = (String, Vec<[f32; 3]>, Vec<[f32; 3]>);

/// Rows of ground truth | render | 4× absolute error (sRGB-encoded), each image `width`×`height`,
/// under a title, with column titles and each row's label; images scaled up to at least 200 px
/// wide (nearest neighbour) so that the words fit.
pub fn comparison_grid(title: &str, rows: &[GridRow], width: u32, height: u32) -> RgbImage {
    fonts();
    let zoom = 200u32.div_ceil(width.max(1)).max(1);
    let (cw, ch) = (width * zoom, height * zoom);
    let (left, top, gap) = (110u32, 60u32, 6u32);
    let n = rows.len().max(1) as u32;
    let (w, h) = (left + 3 * (cw + gap), top + n * (ch + gap));
    let mut img = RgbImage::from_pixel(w, h, image::Rgb([255, 255, 255]));
    let enc = datasets_synth::render::to_srgb8;
    for (r, (_, gt, est)) in rows.iter().enumerate() {
        for y in 0..ch {
            for x in 0..cw {
                let i = ((y / zoom) * width + x / zoom) as usize;
                let oy = top + r as u32 * (ch + gap) + y;
                let e: f32 = (0..3).map(|c| (gt[i][c] - est[i][c]).abs()).sum::<f32>() / 3.0;
                let v = (4.0 * e * 255.0).min(255.0) as u8;
                img.put_pixel(left + x, oy, image::Rgb(gt[i].map(enc)));
                img.put_pixel(left + cw + gap + x, oy, image::Rgb(est[i].map(enc)));
                img.put_pixel(left + 2 * (cw + gap) + x, oy, image::Rgb([v, v / 3, 0]));
            }
        }
    }
    let mut buf = img.into_raw();
    let words = |buf: &mut [u8]| -> DrawResult<()> {
        let root = BitMapBackend::with_buffer(buf, (w, h)).into_drawing_area();
        root.draw(&Text::new(title, (10, 8), ("sans-serif", 18).into_font()))?;
        for (c, t) in ["ground truth", "render", "4 × |error|"].iter().enumerate() {
            let x = (left + c as u32 * (cw + gap) + 4) as i32;
            root.draw(&Text::new(
                *t,
                (x, (top - 22) as i32),
                ("sans-serif", 14).into_font(),
            ))?;
        }
        for (r, (label, _, _)) in rows.iter().enumerate() {
            let y = (top + r as u32 * (ch + gap) + ch / 2) as i32 - 7;
            root.draw(&Text::new(
                label.as_str(),
                (8, y),
                ("sans-serif", 14).into_font(),
            ))?;
        }
        root.present()?;
        Ok(())
    };
    if let Err(e) = words(&mut buf) {
        eprintln!("plot {title:?}: {e}");
    }
    RgbImage::from_raw(w, h, buf).unwrap_or_else(|| RgbImage::new(w, h))
}

/// Encodes an RGB image as PNG bytes.
pub fn png(img: &RgbImage) -> Vec<u8> {
    let mut out = std::io::Cursor::new(Vec::new());
    // Encoding into memory only fails for zero-sized images, which callers never make.
    if img.write_to(&mut out, image::ImageFormat::Png).is_err() {
        return Vec::new();
    }
    out.into_inner()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Text is drawn: a chart with words has dark pixels in its title band and left margin,
    /// which an empty chart frame lacks.
    #[test]
    fn charts_carry_words() {
        let s = vec![Series::line(
            "estimate",
            vec![(0.0, 0.0), (1.0, 2.0)],
            COLORS[1],
        )];
        let words = Chart {
            title: "Title",
            x_label: "x [m]",
            y_label: "y [m]",
            equal_aspect: false,
            log_y: false,
        };
        let img = chart(&words, &s, 400, 300);
        let dark_in = |x0: u32, x1: u32, y0: u32, y1: u32| {
            (y0..y1)
                .flat_map(|y| (x0..x1).map(move |x| (x, y)))
                .filter(|&(x, y)| img.get_pixel(x, y).0.iter().all(|&v| v < 100))
                .count()
        };
        assert!(dark_in(150, 250, 0, 30) > 20, "title");
        assert!(dark_in(0, 30, 60, 240) > 20, "y-axis label");
        assert!(dark_in(100, 300, 270, 300) > 20, "x-axis label");
        let grid = comparison_grid(
            "renders",
            &[("frame 0".into(), vec![[0.5; 3]; 4], vec![[0.2; 3]; 4])],
            2,
            2,
        );
        assert_eq!(grid.width(), 110 + 3 * 206);
        assert!(
            (0..100).any(|x| grid.get_pixel(x, 15).0[0] < 100),
            "title text"
        );
    }
}
