//! SVG figures of actuator experiments, in the style of the paper's figures: stacked time traces
//! sharing one time axis (Figs. 6-12) and x-y characteristics with measured points (Figs. 4-5, 15).
//!
//! Plain data in (`(x, y)` pairs), an SVG file out. The crate knows nothing of the physics: the
//! caller converts units and names the series. Only plotters' SVG backend is used, so nothing
//! needs fonts or system libraries; the viewer renders the text.
//!
//! ```no_run
//! use camless_plot::{Panel, Series, TimeTraces};
//! let t: Vec<(f64, f64)> = (0..100).map(|k| (k as f64 * 0.1, (k as f64 * 0.1).sin())).collect();
//! TimeTraces::new("Valve release")
//!     .panel(Panel::new("position [mm]").series(Series::line("model", t)))
//!     .marker(2.0, "release command")
//!     .write_svg("release.svg".as_ref())?;
//! # Ok::<(), camless_plot::PlotError>(())
//! ```

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

/// Figure width [px].
const WIDTH: u32 = 1100;
/// Height of one panel of a time-trace figure [px].
const PANEL_HEIGHT: u32 = 230;
/// Extra height of the bottom panel, which carries the time axis labels [px].
const X_AXIS_HEIGHT: u32 = 45;
/// Height of the title strip [px].
const TITLE_HEIGHT: u32 = 40;
/// Space for the y tick labels and axis description, equal in all panels so they line up [px].
const Y_LABEL_AREA: u32 = 70;
/// Height of an x-y figure [px].
const XY_HEIGHT: u32 = 620;
const FONT: &str = "sans-serif";

/// An sRGB colour.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rgb(pub u8, pub u8, pub u8);

/// Colours given to series in order when they name none: distinct on screen and in grey print
/// (the "Tableau 10" set).
pub const PALETTE: [Rgb; 8] = [
    Rgb(31, 119, 180),
    Rgb(214, 39, 40),
    Rgb(44, 160, 44),
    Rgb(255, 127, 14),
    Rgb(148, 103, 189),
    Rgb(140, 86, 75),
    Rgb(227, 119, 194),
    Rgb(23, 190, 207),
];

/// Colours of vertical markers: dark, so they read apart from the data.
const MARKER_COLOURS: [Rgb; 4] = [
    Rgb(60, 60, 60),
    Rgb(120, 60, 140),
    Rgb(0, 110, 110),
    Rgb(150, 110, 0),
];

/// The `k`-th palette colour, wrapping around.
pub fn palette(k: usize) -> Rgb {
    PALETTE[k % PALETTE.len()]
}

/// How a series is drawn.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Stroke {
    /// A continuous line (a model prediction).
    #[default]
    Solid,
    /// A dashed line (a simplified model, an ideal reference).
    Dashed,
    /// Crosses at the points, no line (measured data, like the paper's `*`).
    Markers,
}

/// One named data series. An empty `name` keeps it out of the legend; a series with a name and
/// no points shows only in the legend (to explain a line style shared by several curves).
#[derive(Debug, Clone, PartialEq)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
    pub stroke: Stroke,
    /// `None`: the next palette colour of its panel or figure.
    pub colour: Option<Rgb>,
}

impl Series {
    /// A solid line.
    pub fn line(name: impl Into<String>, points: impl Into<Vec<(f64, f64)>>) -> Self {
        Self {
            name: name.into(),
            points: points.into(),
            stroke: Stroke::Solid,
            colour: None,
        }
    }

    /// A dashed line.
    pub fn dashed(name: impl Into<String>, points: impl Into<Vec<(f64, f64)>>) -> Self {
        Self {
            stroke: Stroke::Dashed,
            ..Self::line(name, points)
        }
    }

    /// Scatter points drawn as crosses.
    pub fn markers(name: impl Into<String>, points: impl Into<Vec<(f64, f64)>>) -> Self {
        Self {
            stroke: Stroke::Markers,
            ..Self::line(name, points)
        }
    }

    /// The same series in a chosen colour.
    pub fn colour(mut self, colour: Rgb) -> Self {
        self.colour = Some(colour);
        self
    }
}

/// One panel of a [`TimeTraces`] figure: a y axis with its label (quantity and unit) and series.
#[derive(Debug, Clone, PartialEq)]
pub struct Panel {
    /// Axis description with the unit, e.g. `"position [mm]"`.
    pub y_label: String,
    pub series: Vec<Series>,
    /// Fixed y range; `None` fits the data with a margin.
    pub y_range: Option<(f64, f64)>,
}

impl Panel {
    pub fn new(y_label: impl Into<String>) -> Self {
        Self {
            y_label: y_label.into(),
            series: Vec::new(),
            y_range: None,
        }
    }

    /// Adds a series.
    pub fn series(mut self, series: Series) -> Self {
        self.series.push(series);
        self
    }

    /// Fixes the y range instead of fitting it to the data.
    pub fn y_range(mut self, lo: f64, hi: f64) -> Self {
        self.y_range = Some((lo, hi));
        self
    }
}

/// A vertical line across every panel at an instant, e.g. "release command".
#[derive(Debug, Clone, PartialEq)]
pub struct VerticalMarker {
    pub x: f64,
    pub label: String,
}

/// A stacked time-trace figure: panels share the x (time) axis, which is labelled on the bottom
/// panel only; vertical markers cross all panels and are explained in the top panel's legend.
#[derive(Debug, Clone, PartialEq)]
pub struct TimeTraces {
    pub title: String,
    /// Description of the shared axis; `"time [ms]"` by default.
    pub x_label: String,
    pub panels: Vec<Panel>,
    pub markers: Vec<VerticalMarker>,
    /// Fixed x range; `None` fits the data and the markers.
    pub x_range: Option<(f64, f64)>,
}

impl TimeTraces {
    pub fn new(title: impl Into<String>) -> Self {
        Self {
            title: title.into(),
            x_label: "time [ms]".to_string(),
            panels: Vec::new(),
            markers: Vec::new(),
            x_range: None,
        }
    }

    /// Adds a panel below the existing ones.
    pub fn panel(mut self, panel: Panel) -> Self {
        self.panels.push(panel);
        self
    }

    /// Adds a vertical marker at `x`.
    pub fn marker(mut self, x: f64, label: impl Into<String>) -> Self {
        self.markers.push(VerticalMarker {
            x,
            label: label.into(),
        });
        self
    }

    pub fn x_label(mut self, label: impl Into<String>) -> Self {
        self.x_label = label.into();
        self
    }

    pub fn x_range(mut self, lo: f64, hi: f64) -> Self {
        self.x_range = Some((lo, hi));
        self
    }

    /// The figure as an SVG document.
    pub fn render_svg(&self) -> Result<String, PlotError> {
        render_time_traces(self)
    }

    /// Writes the figure to `path` (an `.svg` file), replacing it whole: a viewer never sees a
    /// half-written file.
    pub fn write_svg(&self, path: &Path) -> Result<(), PlotError> {
        write_file(path, &self.render_svg()?)
    }
}

/// An x-y figure: several named curves and scatter series on one pair of axes.
#[derive(Debug, Clone, PartialEq)]
pub struct XyFigure {
    pub title: String,
    /// Axis descriptions with units, e.g. `"current [A]"`.
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    pub x_range: Option<(f64, f64)>,
    pub y_range: Option<(f64, f64)>,
}

impl XyFigure {
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Self {
        Self {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            x_range: None,
            y_range: None,
        }
    }

    /// Adds a series.
    pub fn series(mut self, series: Series) -> Self {
        self.series.push(series);
        self
    }

    pub fn x_range(mut self, lo: f64, hi: f64) -> Self {
        self.x_range = Some((lo, hi));
        self
    }

    pub fn y_range(mut self, lo: f64, hi: f64) -> Self {
        self.y_range = Some((lo, hi));
        self
    }

    /// The figure as an SVG document.
    pub fn render_svg(&self) -> Result<String, PlotError> {
        render_xy(self)
    }

    /// Writes the figure to `path` (an `.svg` file), replacing it whole.
    pub fn write_svg(&self, path: &Path) -> Result<(), PlotError> {
        write_file(path, &self.render_svg()?)
    }
}

/// Why a figure could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// A time-trace figure needs at least one panel.
    #[error("figure {figure:?} has no panels")]
    NoPanels { figure: String },
    /// Nothing finite to plot on an axis whose range is not fixed.
    #[error("{axis} of figure {figure:?} has no finite data to fit its range to")]
    NoData { figure: String, axis: String },
    /// A fixed axis range that is empty, reversed or not finite.
    #[error("{axis} range of figure {figure:?} must be finite with lo < hi, got {lo}..{hi}")]
    BadRange {
        figure: String,
        axis: String,
        lo: f64,
        hi: f64,
    },
    /// plotters failed while drawing (not expected with the in-memory SVG backend).
    #[error("drawing figure {figure:?}: {detail}")]
    Draw { figure: String, detail: String },
    /// The SVG file could not be written.
    #[error("cannot write {}", path.display())]
    Write {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
}

/// Writes next to the target, then renames: the file is either the old or the new figure.
fn write_file(path: &Path, svg: &str) -> Result<(), PlotError> {
    let err = |source| PlotError::Write {
        path: path.to_path_buf(),
        source,
    };
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = PathBuf::from(tmp);
    std::fs::write(&tmp, svg).map_err(err)?;
    std::fs::rename(&tmp, path).map_err(|e| {
        // Best effort: do not leave the temporary behind; the rename error is what matters.
        let _ = std::fs::remove_file(&tmp);
        err(e)
    })
}

fn rgb(c: Rgb) -> RGBColor {
    RGBColor(c.0, c.1, c.2)
}

/// The range of the finite values of `values`, widened by 5 % each side (and to ±1 around a
/// constant) so curves do not run along the frame.
fn fit_range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        return None;
    }
    let span = hi - lo;
    if span <= f64::EPSILON * lo.abs().max(1.0) {
        let pad = (lo.abs() * 0.1).max(1.0);
        return Some((lo - pad, hi + pad));
    }
    Some((lo - 0.05 * span, hi + 0.05 * span))
}

/// The fixed range if given and valid, else the fitted one.
fn axis_range(
    figure: &str,
    axis: &str,
    fixed: Option<(f64, f64)>,
    values: impl Iterator<Item = f64>,
) -> Result<(f64, f64), PlotError> {
    match fixed {
        Some((lo, hi)) if lo.is_finite() && hi.is_finite() && lo < hi => Ok((lo, hi)),
        Some((lo, hi)) => Err(PlotError::BadRange {
            figure: figure.to_string(),
            axis: axis.to_string(),
            lo,
            hi,
        }),
        None => fit_range(values).ok_or_else(|| PlotError::NoData {
            figure: figure.to_string(),
            axis: axis.to_string(),
        }),
    }
}

/// Tick labels without the trailing zeros plotters' default formatting leaves.
fn tick(v: f64) -> String {
    let s = if v.abs() >= 1e4 || (v != 0.0 && v.abs() < 1e-3) {
        format!("{v:.2e}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    };
    if s == "-0" {
        "0".to_string()
    } else {
        s
    }
}

/// Colours of the series in order: their own, or the next unused palette entry.
fn series_colours(series: &[Series]) -> Vec<Rgb> {
    let mut next = 0;
    series
        .iter()
        .map(|s| {
            s.colour.unwrap_or_else(|| {
                let c = palette(next);
                next += 1;
                c
            })
        })
        .collect()
}

/// One line of a legend: a sample of the stroke and a text.
struct LegendEntry<'a> {
    label: &'a str,
    stroke: Stroke,
    colour: Rgb,
}

/// Legend column width for the longest label [px]: sized so that the text never runs out of
/// the figure, and the legend never covers data (it sits beside the plot, not on it).
fn legend_width(labels: impl Iterator<Item = usize>) -> u32 {
    let longest = labels.max().unwrap_or(0) as u32;
    (60 + 8 * longest).clamp(140, 360)
}

fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    top: i32,
    entries: &[LegendEntry<'_>],
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let font = (FONT, 14).into_font().color(&BLACK);
    for (k, e) in entries.iter().enumerate() {
        let y = top + 20 * k as i32;
        let style = ShapeStyle::from(&rgb(e.colour)).stroke_width(2);
        let (x0, x1) = (10, 42);
        match e.stroke {
            Stroke::Solid => area.draw(&PathElement::new(vec![(x0, y), (x1, y)], style))?,
            Stroke::Dashed => {
                area.draw(&DashedPathElement::new(vec![(x0, y), (x1, y)], 6, 4, style))?
            }
            Stroke::Markers => area.draw(&Cross::new(((x0 + x1) / 2, y), 4, style))?,
        }
        area.draw(&Text::new(
            e.label.to_string(),
            (x1 + 8, y),
            font.pos(plotters::style::text_anchor::Pos::new(
                plotters::style::text_anchor::HPos::Left,
                plotters::style::text_anchor::VPos::Center,
            )),
        ))?;
    }
    Ok(())
}

/// The visible window of a chart: `((x0, x1), (y0, y1))`.
type Window = ((f64, f64), (f64, f64));

/// The part of segment `a`-`b` inside `window` (Liang-Barsky), if any.
fn clip_segment(a: (f64, f64), b: (f64, f64), window: Window) -> Option<((f64, f64), (f64, f64))> {
    let ((x0, x1), (y0, y1)) = window;
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0_f64, 1.0_f64);
    for (p, q) in [
        (-dx, a.0 - x0),
        (dx, x1 - a.0),
        (-dy, a.1 - y0),
        (dy, y1 - a.1),
    ] {
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let r = q / p;
            if p < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    (t0 <= t1).then_some((
        (a.0 + t0 * dx, a.1 + t0 * dy),
        (a.0 + t1 * dx, a.1 + t1 * dy),
    ))
}

/// Splits a polyline into the runs that lie inside `window`, cut exactly at its edges: plotters
/// does not clip, so a curve leaving a fixed range would otherwise run over the axes.
/// Non-finite points break the line too.
fn clip_polyline(points: &[(f64, f64)], window: Window) -> Vec<Vec<(f64, f64)>> {
    let finite = |p: &(f64, f64)| p.0.is_finite() && p.1.is_finite();
    let mut runs: Vec<Vec<(f64, f64)>> = Vec::new();
    let mut current: Vec<(f64, f64)> = Vec::new();
    let mut flush = |current: &mut Vec<(f64, f64)>| {
        if current.len() > 1 {
            runs.push(std::mem::take(current));
        } else {
            current.clear();
        }
    };
    for pair in points.windows(2) {
        let (a, b) = (pair[0], pair[1]);
        if !(finite(&a) && finite(&b)) {
            flush(&mut current);
            continue;
        }
        match clip_segment(a, b, window) {
            None => flush(&mut current),
            Some((ca, cb)) => {
                if current.last() != Some(&ca) {
                    flush(&mut current);
                    current.push(ca);
                }
                current.push(cb);
            }
        }
    }
    flush(&mut current);
    runs
}

fn inside(p: &(f64, f64), window: Window) -> bool {
    let ((x0, x1), (y0, y1)) = window;
    p.0 >= x0 && p.0 <= x1 && p.1 >= y0 && p.1 <= y1
}

/// Draws the series of one chart, in order (later ones on top), clipped to `window`.
fn draw_series<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    series: &[Series],
    colours: &[Rgb],
    window: Window,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    for (s, c) in series.iter().zip(colours) {
        let style = ShapeStyle::from(&rgb(*c)).stroke_width(2);
        match s.stroke {
            Stroke::Solid => {
                for run in clip_polyline(&s.points, window) {
                    chart.draw_series(LineSeries::new(run, style))?;
                }
            }
            Stroke::Dashed => {
                for run in clip_polyline(&s.points, window) {
                    chart.draw_series(DashedLineSeries::new(run, 8, 5, style))?;
                }
            }
            Stroke::Markers => {
                let shown = s.points.iter().filter(|p| inside(p, window));
                chart.draw_series(shown.map(|p| Cross::new(*p, 4, style)))?;
            }
        }
    }
    Ok(())
}

fn draw_error(figure: &str) -> impl Fn(String) -> PlotError + '_ {
    move |detail| PlotError::Draw {
        figure: figure.to_string(),
        detail,
    }
}

fn render_time_traces(fig: &TimeTraces) -> Result<String, PlotError> {
    if fig.panels.is_empty() {
        return Err(PlotError::NoPanels {
            figure: fig.title.clone(),
        });
    }
    let x_values = fig
        .panels
        .iter()
        .flat_map(|p| p.series.iter().flat_map(|s| s.points.iter().map(|pt| pt.0)))
        .chain(fig.markers.iter().map(|m| m.x));
    let (x0, x1) = axis_range(&fig.title, &fig.x_label, fig.x_range, x_values)?;
    let mut y_ranges = Vec::with_capacity(fig.panels.len());
    for p in &fig.panels {
        let ys = p.series.iter().flat_map(|s| s.points.iter().map(|pt| pt.1));
        y_ranges.push(axis_range(&fig.title, &p.y_label, p.y_range, ys)?);
    }
    let legend_w = legend_width(
        fig.panels
            .iter()
            .flat_map(|p| p.series.iter().map(|s| s.name.chars().count()))
            .chain(fig.markers.iter().map(|m| m.label.chars().count())),
    );
    let n = fig.panels.len() as u32;
    let height = TITLE_HEIGHT + n * PANEL_HEIGHT + X_AXIS_HEIGHT;
    let mut svg = String::new();
    {
        let err = draw_error(&fig.title);
        let root = SVGBackend::with_string(&mut svg, (WIDTH, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let body = root
            .titled(&fig.title, (FONT, 22))
            .map_err(|e| err(e.to_string()))?;
        let mut rest = body;
        for (k, (panel, &(y0, y1))) in fig.panels.iter().zip(&y_ranges).enumerate() {
            let last = k + 1 == fig.panels.len();
            let h = if last {
                PANEL_HEIGHT + X_AXIS_HEIGHT
            } else {
                PANEL_HEIGHT
            };
            let (area, below) = rest.split_vertically(h);
            rest = below;
            let (plot_area, legend_area) = area.split_horizontally(WIDTH - legend_w);
            let mut chart = ChartBuilder::on(&plot_area)
                .margin_top(8)
                .margin_right(10)
                .margin_left(5)
                .x_label_area_size(if last { X_AXIS_HEIGHT + 5 } else { 5 })
                .y_label_area_size(Y_LABEL_AREA)
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(|e| err(e.to_string()))?;
            let blank = |_: &f64| String::new();
            let ticks = |v: &f64| tick(*v);
            let mut mesh = chart.configure_mesh();
            mesh.y_desc(panel.y_label.as_str())
                .y_label_formatter(&ticks)
                .label_style((FONT, 14))
                .axis_desc_style((FONT, 15))
                .light_line_style(RGBColor(235, 235, 235))
                .bold_line_style(RGBColor(205, 205, 205))
                .max_light_lines(4)
                .x_labels(12)
                .y_labels(6);
            if last {
                mesh.x_desc(fig.x_label.as_str()).x_label_formatter(&ticks);
            } else {
                mesh.x_label_formatter(&blank);
            }
            mesh.draw().map_err(|e| err(e.to_string()))?;
            for (m, marker) in fig.markers.iter().enumerate() {
                let style = ShapeStyle::from(&rgb(MARKER_COLOURS[m % MARKER_COLOURS.len()]))
                    .stroke_width(2);
                chart
                    .draw_series(DashedLineSeries::new(
                        [(marker.x, y0), (marker.x, y1)],
                        4,
                        4,
                        style,
                    ))
                    .map_err(|e| err(e.to_string()))?;
            }
            let colours = series_colours(&panel.series);
            draw_series(&mut chart, &panel.series, &colours, ((x0, x1), (y0, y1)))
                .map_err(|e| err(e.to_string()))?;
            let mut entries: Vec<LegendEntry<'_>> = panel
                .series
                .iter()
                .zip(&colours)
                .filter(|(s, _)| !s.name.is_empty())
                .map(|(s, c)| LegendEntry {
                    label: &s.name,
                    stroke: s.stroke,
                    colour: *c,
                })
                .collect();
            if k == 0 {
                entries.extend(
                    fig.markers
                        .iter()
                        .enumerate()
                        .map(|(m, marker)| LegendEntry {
                            label: &marker.label,
                            stroke: Stroke::Dashed,
                            colour: MARKER_COLOURS[m % MARKER_COLOURS.len()],
                        }),
                );
            }
            draw_legend(&legend_area, 20, &entries).map_err(|e| err(e.to_string()))?;
        }
        root.present().map_err(|e| err(e.to_string()))?;
    }
    Ok(svg)
}

fn render_xy(fig: &XyFigure) -> Result<String, PlotError> {
    let xs = fig.series.iter().flat_map(|s| s.points.iter().map(|p| p.0));
    let (x0, x1) = axis_range(&fig.title, &fig.x_label, fig.x_range, xs)?;
    let ys = fig.series.iter().flat_map(|s| s.points.iter().map(|p| p.1));
    let (y0, y1) = axis_range(&fig.title, &fig.y_label, fig.y_range, ys)?;
    let legend_w = legend_width(fig.series.iter().map(|s| s.name.chars().count()));
    let mut svg = String::new();
    {
        let err = draw_error(&fig.title);
        let root = SVGBackend::with_string(&mut svg, (WIDTH, XY_HEIGHT)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        let body = root
            .titled(&fig.title, (FONT, 22))
            .map_err(|e| err(e.to_string()))?;
        let (plot_area, legend_area) = body.split_horizontally(WIDTH - legend_w);
        let mut chart = ChartBuilder::on(&plot_area)
            .margin_top(8)
            .margin_right(10)
            .margin_left(5)
            .x_label_area_size(X_AXIS_HEIGHT + 5)
            .y_label_area_size(Y_LABEL_AREA)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| err(e.to_string()))?;
        let ticks = |v: &f64| tick(*v);
        chart
            .configure_mesh()
            .x_desc(fig.x_label.as_str())
            .y_desc(fig.y_label.as_str())
            .x_label_formatter(&ticks)
            .y_label_formatter(&ticks)
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 15))
            .light_line_style(RGBColor(235, 235, 235))
            .bold_line_style(RGBColor(205, 205, 205))
            .max_light_lines(4)
            .draw()
            .map_err(|e| err(e.to_string()))?;
        let colours = series_colours(&fig.series);
        draw_series(&mut chart, &fig.series, &colours, ((x0, x1), (y0, y1)))
            .map_err(|e| err(e.to_string()))?;
        let entries: Vec<LegendEntry<'_>> = fig
            .series
            .iter()
            .zip(&colours)
            .filter(|(s, _)| !s.name.is_empty())
            .map(|(s, c)| LegendEntry {
                label: &s.name,
                stroke: s.stroke,
                colour: *c,
            })
            .collect();
        draw_legend(&legend_area, 20, &entries).map_err(|e| err(e.to_string()))?;
        root.present().map_err(|e| err(e.to_string()))?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn sine(n: usize, scale: f64) -> Vec<(f64, f64)> {
        (0..n)
            .map(|k| {
                let t = k as f64 * 0.1;
                (t, scale * t.sin())
            })
            .collect()
    }

    /// Parses the document: unbalanced tags or bad escapes fail here.
    fn well_formed(svg: &str) -> roxmltree::Document<'_> {
        let doc = roxmltree::Document::parse(svg).expect("SVG is well-formed XML");
        assert_eq!(doc.root_element().tag_name().name(), "svg");
        doc
    }

    fn texts(doc: &roxmltree::Document<'_>) -> Vec<String> {
        doc.descendants()
            .filter(|n| n.has_tag_name("text"))
            .filter_map(|n| n.text().map(|t| t.trim().to_string()))
            .collect()
    }

    #[test]
    fn time_traces_write_well_formed_svg_with_labels() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("traces.svg");
        TimeTraces::new("Release & catch <test>")
            .panel(
                Panel::new("position [mm]")
                    .series(Series::line("model", sine(200, 4.0)))
                    .series(Series::dashed("ideal oscillation", sine(200, 3.0))),
            )
            .panel(Panel::new("current [A]").series(Series::line("upper coil", sine(200, 0.4))))
            .panel(Panel::new("voltage [V]").series(Series::markers("measured", sine(20, 180.0))))
            .marker(2.0, "release command")
            .marker(5.5, "motion start")
            .write_svg(&path)
            .unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        let doc = well_formed(&svg);
        let texts = texts(&doc);
        for label in [
            "Release & catch <test>",
            "position [mm]",
            "current [A]",
            "voltage [V]",
            "time [ms]",
            "model",
            "ideal oscillation",
            "upper coil",
            "measured",
            "release command",
            "motion start",
        ] {
            assert!(
                texts.iter().any(|t| t == label),
                "missing {label:?} in {texts:?}"
            );
        }
        // No temporary file left behind.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn only_the_bottom_panel_labels_the_time_axis() {
        let svg = TimeTraces::new("t")
            .panel(Panel::new("a [1]").series(Series::line("a", sine(50, 1.0))))
            .panel(Panel::new("b [1]").series(Series::line("b", sine(50, 1.0))))
            .render_svg()
            .unwrap();
        std::fs::write("/tmp/probe.svg", &svg).unwrap();
        let doc = well_formed(&svg);
        let n = texts(&doc).iter().filter(|t| *t == "time [ms]").count();
        assert_eq!(n, 1);
    }

    #[test]
    fn xy_figure_has_curves_points_axes_and_legend() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("force.svg");
        let curve = |g: f64| -> Vec<(f64, f64)> {
            (0..=50)
                .map(|k| (k as f64 * 0.2, (k as f64 * 0.2).powi(2) / (1.0 + g)))
                .collect()
        };
        XyFigure::new("Force versus current", "current [A]", "force [N]")
            .series(Series::line("x = 1 mm", curve(1.0)).colour(palette(0)))
            .series(Series::dashed("", curve(0.5)).colour(palette(0)))
            .series(Series::markers(
                "synthetic measurement",
                vec![(1.0, 0.5), (2.0, 2.0)],
            ))
            .series(Series::dashed("dashed: no saturation", Vec::new()).colour(Rgb(0, 0, 0)))
            .write_svg(&path)
            .unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        let doc = well_formed(&svg);
        let texts = texts(&doc);
        for label in [
            "Force versus current",
            "current [A]",
            "force [N]",
            "x = 1 mm",
            "synthetic measurement",
            "dashed: no saturation",
        ] {
            assert!(texts.iter().any(|t| t == label), "missing {label:?}");
        }
        // The unnamed series stays out of the legend: 3 legend texts.
        assert!(!texts.iter().any(|t| t.is_empty()));
    }

    #[test]
    fn nan_samples_break_the_line_instead_of_the_document() {
        let mut pts = sine(100, 1.0);
        pts[50].1 = f64::NAN;
        pts[51].0 = f64::INFINITY;
        let svg = XyFigure::new("gaps", "x [1]", "y [1]")
            .series(Series::line("s", pts))
            .render_svg()
            .unwrap();
        well_formed(&svg);
        assert!(!svg.contains("NaN") && !svg.contains("inf"));
    }

    #[test]
    fn empty_or_bad_input_is_an_error_not_a_panic() {
        let e = TimeTraces::new("none").render_svg().unwrap_err();
        assert!(matches!(e, PlotError::NoPanels { .. }), "{e}");
        let e = TimeTraces::new("empty")
            .panel(Panel::new("position [mm]"))
            .render_svg()
            .unwrap_err();
        assert!(e.to_string().contains("has no finite data"), "{e}");
        let e = XyFigure::new("r", "x [1]", "y [1]")
            .series(Series::line("s", sine(10, 1.0)))
            .x_range(1.0, 1.0)
            .render_svg()
            .unwrap_err();
        assert!(e.to_string().contains("lo < hi"), "{e}");
        let e = XyFigure::new("w", "x [1]", "y [1]")
            .series(Series::line("s", sine(10, 1.0)))
            .write_svg(Path::new("/nonexistent-dir/w.svg"))
            .unwrap_err();
        assert!(e.to_string().contains("/nonexistent-dir/w.svg"), "{e}");
    }

    #[test]
    fn lines_are_cut_at_a_fixed_range() {
        let window = ((0.0, 10.0), (0.0, 1.0));
        let runs = clip_polyline(&[(0.0, 0.0), (2.0, 2.0), (4.0, 0.0), (5.0, 0.5)], window);
        assert_eq!(
            runs,
            vec![
                vec![(0.0, 0.0), (1.0, 1.0)],
                vec![(3.0, 1.0), (4.0, 0.0), (5.0, 0.5)]
            ]
        );
        let svg = XyFigure::new("clip", "x [1]", "y [1]")
            .series(Series::line("steep", vec![(0.0, 0.0), (1.0, 100.0)]))
            .y_range(0.0, 1.0)
            .render_svg()
            .unwrap();
        well_formed(&svg);
    }

    #[test]
    fn constant_data_gets_a_usable_range() {
        assert_eq!(fit_range([2.0, 2.0].into_iter()), Some((1.0, 3.0)));
        let (lo, hi) = fit_range([0.0, 10.0].into_iter()).unwrap();
        assert!(lo < 0.0 && hi > 10.0);
        assert_eq!(fit_range([f64::NAN].into_iter()), None);
    }

    #[test]
    fn ticks_are_short() {
        assert_eq!(tick(2.5), "2.5");
        assert_eq!(tick(10.0), "10");
        assert_eq!(tick(-0.0), "0");
        assert_eq!(tick(0.125), "0.125");
        assert_eq!(tick(15000.0), "1.50e4");
    }
}
