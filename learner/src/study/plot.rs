//! PNG figures through plotters: panels of mean lines with a band across seeds, and a
//! grouped bar chart with whiskers, on the canvas of [`super::canvas`].

use super::StudyError;
use super::aggregate::Band;
use super::canvas::{Canvas, FAMILY, draw_err, render};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use std::path::Path;

/// matplotlib's tab10 colours, in order, then two of tab20's light ones: twelve series
/// (the env study's bars) each get their own.
const COLOURS: [RGBColor; 12] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
    RGBColor(174, 199, 232),
    RGBColor(255, 187, 120),
];

/// One labelled mean curve with its band; x runs 1..=len.
#[derive(Debug, Clone)]
pub struct Line {
    /// Legend text.
    pub label: String,
    /// The curve.
    pub band: Band,
}

/// One chart of a figure.
#[derive(Debug, Clone)]
pub struct Panel {
    /// Caption above the chart.
    pub title: String,
    /// X axis description.
    pub x_label: String,
    /// Y axis description.
    pub y_label: String,
    /// Curves, each in its own colour.
    pub lines: Vec<Line>,
}

/// One group of bars (one x position) of a bar chart.
#[derive(Debug, Clone)]
pub struct BarGroup {
    /// Text under the group.
    pub label: String,
    /// `(value, low, high)` per series; the whisker spans low..high.
    pub bars: Vec<(f64, f64, f64)>,
}

/// An axis tick as a reader writes it: whole numbers with thousands separators where the
/// axis spans 10 or more, otherwise at most two decimals without trailing zeros.
pub fn tick(value: f64, span: f64) -> String {
    if span >= 10.0 {
        let whole = value.round();
        let digits = format!("{:.0}", whole.abs());
        let mut grouped = String::new();
        for (i, c) in digits.chars().enumerate() {
            if i > 0 && (digits.len() - i) % 3 == 0 {
                grouped.push(',');
            }
            grouped.push(c);
        }
        if whole < 0.0 {
            format!("-{grouped}")
        } else {
            grouped
        }
    } else {
        let text = format!("{value:.2}");
        let text = text.trim_end_matches('0').trim_end_matches('.');
        if text == "-0" {
            "0".into()
        } else {
            text.into()
        }
    }
}

/// The legend box, top left, as every figure here draws it.
fn draw_legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    path: &Path,
) -> Result<(), StudyError> {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(draw_err(path))
}

fn draw_panel(area: &Canvas<'_>, panel: &Panel, path: &Path) -> Result<(), StudyError> {
    let err = draw_err(path);
    let len = panel
        .lines
        .iter()
        .map(|l| l.band.mean.len())
        .max()
        .unwrap_or(0)
        .max(2);
    let (mut lo, mut hi) = panel
        .lines
        .iter()
        .map(|l| l.band.extent())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |a, b| {
            (a.0.min(b.0), a.1.max(b.1))
        });
    if !(lo.is_finite() && hi.is_finite()) {
        (lo, hi) = (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    let (x_span, y_span) = (len as f64 - 1.0, hi - lo + 2.0 * pad);
    let mut chart = ChartBuilder::on(area)
        .caption(&panel.title, (FAMILY, 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(1f64..len as f64, (lo - pad)..(hi + pad))
        .map_err(&err)?;
    chart
        .configure_mesh()
        .x_desc(&panel.x_label)
        .y_desc(&panel.y_label)
        .x_label_formatter(&|x| tick(*x, x_span))
        .y_label_formatter(&|y| tick(*y, y_span))
        .light_line_style(WHITE)
        .draw()
        .map_err(&err)?;
    for (i, line) in panel.lines.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let b = &line.band;
        let mut outline: Vec<(f64, f64)> =
            b.hi.iter()
                .enumerate()
                .map(|(x, &y)| ((x + 1) as f64, y))
                .collect();
        outline.extend(
            b.lo.iter()
                .enumerate()
                .rev()
                .map(|(x, &y)| ((x + 1) as f64, y)),
        );
        chart
            .draw_series(std::iter::once(Polygon::new(
                outline,
                colour.mix(0.18).filled(),
            )))
            .map_err(&err)?;
        chart
            .draw_series(LineSeries::new(
                b.mean.iter().enumerate().map(|(x, &y)| ((x + 1) as f64, y)),
                colour.stroke_width(2),
            ))
            .map_err(&err)?
            .label(format!("{} (n={})", line.label, b.seeds))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(3))
            });
    }
    draw_legend(&mut chart, path)?;
    Ok(())
}

/// Draws `panels` in a grid of `cols` columns under one `title`, into the PNG `path`.
pub fn line_panels(
    path: &Path,
    title: &str,
    panels: &[Panel],
    cols: usize,
) -> Result<(), StudyError> {
    let cols = cols.clamp(1, panels.len().max(1));
    let rows = panels.len().div_ceil(cols).max(1);
    let size = (600 * cols as u32 + 100, 420 * rows as u32 + 60);
    render(path, size, |root| {
        let root = root.titled(title, (FAMILY, 28)).map_err(draw_err(path))?;
        for (area, panel) in root.split_evenly((rows, cols)).iter().zip(panels) {
            draw_panel(area, panel, path)?;
        }
        Ok(())
    })
}

/// How far above the tallest bar (or the reference line) the value axis reaches: a
/// whisker beyond it is cut there and its top written beside it, so that one outlier
/// seed cannot squash the bars that matter.
const HEADROOM: f64 = 1.45;

/// Draws a grouped bar chart: one group per entry of `groups`, one bar per `series`
/// name, whiskers from low to high (cut at [`HEADROOM`] with their top written), and a
/// dashed reference line at `reference`.
pub fn bar_chart(
    path: &Path,
    title: &str,
    y_label: &str,
    series: &[&str],
    groups: &[BarGroup],
    reference: Option<(&str, f64)>,
) -> Result<(), StudyError> {
    let err = draw_err(path);
    let tallest = groups
        .iter()
        .flat_map(|g| g.bars.iter().map(|b| b.0))
        .chain(reference.map(|(_, r)| r))
        .fold(0.0_f64, f64::max)
        .max(1e-9);
    let whiskers = groups
        .iter()
        .flat_map(|g| g.bars.iter().map(|b| b.2))
        .fold(0.0_f64, f64::max);
    let top = whiskers.max(tallest * 1.05).min(tallest * HEADROOM) * 1.08;
    let cut = top / 1.08;
    // Wide enough for the title too (about 11 pixels a character at its size).
    let title_width = 11 * title.chars().count() as u32 + 60;
    let size = (
        (220 * groups.len().max(2) as u32 + 160).max(title_width),
        560,
    );
    render(path, size, |root| {
        let n = groups.len().max(1);
        let mut chart = ChartBuilder::on(root)
            .caption(title, (FAMILY, 24))
            .margin(14)
            .x_label_area_size(50)
            .y_label_area_size(70)
            .build_cartesian_2d(0f64..n as f64, 0f64..top)
            .map_err(&err)?;
        let labels: Vec<String> = groups.iter().map(|g| g.label.clone()).collect();
        chart
            .configure_mesh()
            .disable_x_mesh()
            .x_labels(n * 2 + 1)
            .x_label_formatter(&|x| {
                let i = x.floor() as usize;
                if (x - x.floor() - 0.5).abs() < 1e-6 {
                    labels.get(i).cloned().unwrap_or_default()
                } else {
                    String::new()
                }
            })
            .y_desc(y_label)
            .y_label_formatter(&|y| tick(*y, top))
            .draw()
            .map_err(&err)?;
        let width = 0.8 / series.len().max(1) as f64;
        for (s, name) in series.iter().enumerate() {
            let colour = COLOURS[s % COLOURS.len()];
            let x0 = |g: usize| g as f64 + 0.1 + s as f64 * width;
            chart
                .draw_series(groups.iter().enumerate().map(|(g, grp)| {
                    let v = grp.bars.get(s).map_or(0.0, |b| b.0);
                    Rectangle::new([(x0(g), 0.0), (x0(g) + width * 0.9, v)], colour.filled())
                }))
                .map_err(&err)?
                .label(*name)
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 14, y + 5)], colour.filled())
                });
            chart
                .draw_series(groups.iter().enumerate().filter_map(|(g, grp)| {
                    let b = grp.bars.get(s)?;
                    let xm = x0(g) + width * 0.45;
                    Some(PathElement::new(
                        vec![(xm, b.1.min(cut)), (xm, b.2.min(cut))],
                        BLACK.stroke_width(2),
                    ))
                }))
                .map_err(&err)?;
            chart
                .draw_series(groups.iter().enumerate().filter_map(|(g, grp)| {
                    let b = grp.bars.get(s).filter(|b| b.2 > cut)?;
                    Some(Text::new(
                        format!("max {}", tick(b.2, top)),
                        (x0(g), cut),
                        (FAMILY, 14).into_font().color(&BLACK),
                    ))
                }))
                .map_err(&err)?;
        }
        if let Some((name, r)) = reference {
            chart
                .draw_series(DashedLineSeries::new(
                    vec![(0.0, r), (n as f64, r)],
                    8,
                    6,
                    BLACK.stroke_width(1),
                ))
                .map_err(&err)?
                .label(format!("{name} {r}"))
                .legend(|(x, y)| {
                    EmptyElement::at((x, y))
                        + PathElement::new(vec![(0, 0), (8, 0)], BLACK)
                        + PathElement::new(vec![(13, 0), (20, 0)], BLACK)
                });
        }
        draw_legend(&mut chart, path)
    })
}

#[cfg(test)]
mod tests {
    use super::tick;

    #[test]
    fn ticks_of_wide_axes_are_whole_numbers_with_separators() {
        assert_eq!(tick(200000.0, 2.2e5), "200,000");
        assert_eq!(tick(50.0, 500.0), "50");
        assert_eq!(tick(-50.0, 500.0), "-50");
        assert_eq!(tick(1234.4, 10.0), "1,234");
        assert_eq!(tick(0.0, 450.0), "0");
    }

    #[test]
    fn ticks_of_narrow_axes_keep_two_decimals_at_most() {
        assert_eq!(tick(1.5, 7.0), "1.5");
        assert_eq!(tick(2.0, 7.0), "2");
        assert_eq!(tick(0.126, 1.0), "0.13");
        assert_eq!(tick(-0.001, 1.0), "0");
    }
}
