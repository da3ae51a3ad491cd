//! The project's pictures. A [`Figure`] describes a picture as data: a title, a few lines of notes
//! and panels stacked top to bottom, each either line series (optionally with a shaded confidence
//! band, dashed for reference levels) or grouped horizontal bars (optionally with an interval
//! whisker and a dot per underlying value, on a linear or a log10 axis). [`Figure::render`] draws
//! that one description with plotters to SVG and to PNG, so every picture exists in both formats and
//! no caller writes SVG or axes by hand. The legend sits in its own column right of the panels, one
//! row per label, so entries never overlap.
//!
//! Text needs the system's sans-serif font through fontconfig (plotters' `ttf` feature; on Debian
//! the packages `fonts-dejavu-core` to run and `libfontconfig1-dev` to build): it supplies the
//! glyphs of the PNG and the text metrics used for the layout of both formats.

use plotters::chart::MeshStyle;
use plotters::coord::Shift;
use plotters::coord::ranged1d::{DefaultFormatting, KeyPointHint};
use plotters::coord::types::RangedCoordf64;
use plotters::element::DashedPathElement;
use plotters::prelude::*;

/// Why a picture could not be drawn.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// plotters failed; for the PNG this usually means no system font was found.
    #[error(
        "drawing the {format} picture: {message} (text needs a sans-serif system font through fontconfig, e.g. Debian's fonts-dejavu-core)"
    )]
    Draw {
        /// "SVG" or "PNG".
        format: &'static str,
        /// plotters' message.
        message: String,
    },
    /// The PNG encoder failed.
    #[error("encoding the PNG: {0}")]
    Png(#[from] png::EncodingError),
    /// The description is inconsistent (e.g. a bar group without a value per category).
    #[error("picture `{title}`: {reason}")]
    Invalid {
        /// The figure's title.
        title: String,
        /// What is wrong.
        reason: String,
    },
}

/// A colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rgb(pub u8, pub u8, pub u8);

impl Rgb {
    fn style(self) -> RGBColor {
        RGBColor(self.0, self.1, self.2)
    }
}

/// Grey, for reference levels and dense baselines.
pub const GREY: Rgb = Rgb(150, 150, 150);

/// The `i`-th colour of a qualitative palette (Tableau 10), repeating after ten.
pub fn palette(i: usize) -> Rgb {
    const TAB10: [Rgb; 10] = [
        Rgb(31, 119, 180),
        Rgb(255, 127, 14),
        Rgb(44, 160, 44),
        Rgb(214, 39, 40),
        Rgb(148, 103, 189),
        Rgb(140, 86, 75),
        Rgb(227, 119, 194),
        Rgb(127, 127, 127),
        Rgb(188, 189, 34),
        Rgb(23, 190, 207),
    ];
    TAB10[i % TAB10.len()]
}

/// A picture: title, note lines under it, panels stacked top to bottom, a legend column.
#[derive(Clone, Debug)]
pub struct Figure {
    /// Drawn at the top.
    pub title: String,
    /// Lines of text under the title (e.g. measured figures).
    pub notes: Vec<String>,
    /// Picture width in pixels (the height follows from the notes and panels).
    pub width: u32,
    /// Top to bottom.
    pub panels: Vec<Panel>,
}

/// One chart of a figure.
#[derive(Clone, Debug)]
pub struct Panel {
    /// Plot height in pixels, axis labels included.
    pub height: u32,
    /// Horizontal axis description.
    pub x_label: String,
    /// Vertical axis description.
    pub y_label: String,
    /// What the panel draws.
    pub kind: PanelKind,
}

/// Line series or bars.
#[derive(Clone, Debug)]
pub enum PanelKind {
    /// Line series over a numeric x axis.
    Lines(Lines),
    /// Horizontal bars, one row per category.
    Bars(Bars),
}

/// Line series; axis ranges default to the data's (from 0 when the data are positive).
#[derive(Clone, Debug, Default)]
pub struct Lines {
    /// Fixed x range, or `None` for the data's.
    pub x_range: Option<(f64, f64)>,
    /// Fixed y range, or `None` for the data's.
    pub y_range: Option<(f64, f64)>,
    /// Drawn in order (later on top).
    pub series: Vec<Series>,
}

/// One line; non-finite points are left out.
#[derive(Clone, Debug)]
pub struct Series {
    /// Legend text (entries with the same label across panels appear once).
    pub label: Option<String>,
    /// Line, marker and band colour.
    pub colour: Rgb,
    /// Dashed (reference levels) instead of solid.
    pub dashed: bool,
    /// A dot on every point.
    pub markers: bool,
    /// (x, y) in x order.
    pub points: Vec<(f64, f64)>,
    /// (x, lower, upper) of a shaded band, in x order; empty for none.
    pub band: Vec<(f64, f64, f64)>,
}

impl Series {
    /// A solid line with dots and no band.
    pub fn line(label: impl Into<String>, colour: Rgb, points: Vec<(f64, f64)>) -> Series {
        Series {
            label: Some(label.into()),
            colour,
            dashed: false,
            markers: true,
            points,
            band: vec![],
        }
    }

    /// A dashed horizontal line at `y` from `x0` to `x1`.
    pub fn level(label: Option<String>, colour: Rgb, y: f64, (x0, x1): (f64, f64)) -> Series {
        Series {
            label,
            colour,
            dashed: true,
            markers: false,
            points: vec![(x0, y), (x1, y)],
            band: vec![],
        }
    }
}

/// Grouped horizontal bars: one row per category, one bar per group in each row.
#[derive(Clone, Debug, Default)]
pub struct Bars {
    /// Row names, top to bottom.
    pub categories: Vec<String>,
    /// A log10 value axis (values below 1 draw as empty bars).
    pub log: bool,
    /// A fixed value axis (linear axes only; e.g. 0..1 for shares), or `None` for the data's.
    pub range: Option<(f64, f64)>,
    /// One bar per category each.
    pub groups: Vec<BarGroup>,
}

/// One bar series.
#[derive(Clone, Debug)]
pub struct BarGroup {
    /// Legend text.
    pub label: String,
    /// Bar colour.
    pub colour: Rgb,
    /// One value per category.
    pub values: Vec<f64>,
    /// Per category an interval drawn as a whisker, or empty for none.
    pub intervals: Vec<Option<(f64, f64)>>,
    /// Per category the underlying values, drawn as dots, or empty for none.
    pub dots: Vec<Vec<f64>>,
}

const FONT: &str = "sans-serif";
const TITLE_SIZE: u32 = 18;
/// Not below 14: at 13 px and less plotters' bitmap text loses the upper part of glyphs such as `j`
/// and `J` (each glyph is rasterized into a square of the font size).
const TEXT_SIZE: u32 = 14;
const LINE_GAP: u32 = 6;
const MARGIN: u32 = 10;
const SWATCH: u32 = 24;

impl Figure {
    /// The picture as SVG text and as PNG bytes, in that order, with their file extensions.
    pub fn render(&self) -> Result<[(&'static str, Vec<u8>); 2], PlotError> {
        Ok([("svg", self.svg()?.into_bytes()), ("png", self.png()?)])
    }

    /// The picture as SVG.
    pub fn svg(&self) -> Result<String, PlotError> {
        self.validate()?;
        let mut out = String::new();
        {
            let root = SVGBackend::with_string(&mut out, self.size()).into_drawing_area();
            self.draw(&root).map_err(|e| draw_error("SVG", e))?;
            root.present().map_err(|e| draw_error("SVG", e))?;
        }
        Ok(out)
    }

    /// The picture as PNG (8-bit RGB).
    pub fn png(&self) -> Result<Vec<u8>, PlotError> {
        self.validate()?;
        let (w, h) = self.size();
        let mut rgb = vec![0u8; 3 * w as usize * h as usize];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
            self.draw(&root).map_err(|e| draw_error("PNG", e))?;
            root.present().map_err(|e| draw_error("PNG", e))?;
        }
        let mut out = Vec::new();
        let mut encoder = png::Encoder::new(&mut out, w, h);
        encoder.set_color(png::ColorType::Rgb);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header()?;
        writer.write_image_data(&rgb)?;
        writer.finish()?;
        Ok(out)
    }

    fn size(&self) -> (u32, u32) {
        let panels: u32 = self.panels.iter().map(|p| p.height).sum();
        (self.width, self.header_height() + panels + MARGIN)
    }

    fn header_height(&self) -> u32 {
        MARGIN + TITLE_SIZE + LINE_GAP + (TEXT_SIZE + LINE_GAP) * self.notes.len() as u32
    }

    fn validate(&self) -> Result<(), PlotError> {
        let invalid = |reason: String| PlotError::Invalid {
            title: self.title.clone(),
            reason,
        };
        for panel in &self.panels {
            let PanelKind::Bars(bars) = &panel.kind else {
                continue;
            };
            let n = bars.categories.len();
            for g in &bars.groups {
                let ok = g.values.len() == n
                    && (g.intervals.is_empty() || g.intervals.len() == n)
                    && (g.dots.is_empty() || g.dots.len() == n);
                if !ok {
                    return Err(invalid(format!(
                        "bar group `{}` needs one value (and interval, dots) per category ({n})",
                        g.label
                    )));
                }
            }
        }
        Ok(())
    }

    /// The legend entries of every panel, each label once, in order of appearance.
    fn legend(&self) -> Vec<Entry<'_>> {
        let mut entries: Vec<Entry<'_>> = Vec::new();
        for panel in &self.panels {
            let panel_entries: Vec<Entry<'_>> = match &panel.kind {
                PanelKind::Lines(lines) => lines
                    .series
                    .iter()
                    .filter_map(|s| {
                        Some(Entry {
                            label: s.label.as_deref()?,
                            colour: s.colour,
                            mark: if s.dashed { Mark::Dashed } else { Mark::Line },
                        })
                    })
                    .collect(),
                PanelKind::Bars(bars) => bars
                    .groups
                    .iter()
                    .map(|g| Entry {
                        label: &g.label,
                        colour: g.colour,
                        mark: Mark::Box,
                    })
                    .collect(),
            };
            for e in panel_entries {
                if !entries.iter().any(|x| x.label == e.label) {
                    entries.push(e);
                }
            }
        }
        entries
    }

    fn draw<DB: DrawingBackend>(&self, root: &DrawingArea<DB, Shift>) -> Result<(), DrawErr<DB>> {
        root.fill(&WHITE)?;
        let title = (FONT, TITLE_SIZE).into_font();
        let text = (FONT, TEXT_SIZE).into_font();
        root.draw_text(
            &self.title,
            &title.color(&BLACK),
            (MARGIN as i32, MARGIN as i32),
        )?;
        for (i, note) in self.notes.iter().enumerate() {
            let y = MARGIN + TITLE_SIZE + LINE_GAP + (TEXT_SIZE + LINE_GAP) * i as u32;
            root.draw_text(note, &text.color(&BLACK), (MARGIN as i32, y as i32))?;
        }
        let (_, body) = root.split_vertically(self.header_height());
        let entries = self.legend();
        let legend_width = entries
            .iter()
            .map(|e| {
                root.estimate_text_size(e.label, &text.clone().into())
                    .map(|(w, _)| w)
            })
            .try_fold(0, |acc, w| w.map(|w| acc.max(w)))?;
        let legend_width = if entries.is_empty() {
            0
        } else {
            legend_width + SWATCH + 3 * MARGIN
        };
        let (charts, legend) = body.split_horizontally(self.width.saturating_sub(legend_width));
        draw_legend(&legend, &entries)?;
        // One label area width for all panels, so that their plots line up.
        let y_area = self
            .panels
            .iter()
            .map(|p| y_area(root, p))
            .try_fold(0, |acc, w| w.map(|w| acc.max(w)))?;
        let mut area = charts;
        for panel in &self.panels {
            let (this, rest) = area.split_vertically(panel.height);
            match &panel.kind {
                PanelKind::Lines(lines) => draw_lines(&this, panel, lines, y_area)?,
                PanelKind::Bars(bars) => draw_bars(&this, panel, bars, y_area)?,
            }
            area = rest;
        }
        Ok(())
    }
}

type DrawErr<DB> = DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>;

fn draw_error<E: std::error::Error + Send + Sync>(
    format: &'static str,
    e: DrawingAreaErrorKind<E>,
) -> PlotError {
    PlotError::Draw {
        format,
        message: e.to_string(),
    }
}

/// How a legend entry is drawn.
#[derive(Clone, Copy)]
enum Mark {
    Line,
    Dashed,
    Box,
}

struct Entry<'a> {
    label: &'a str,
    colour: Rgb,
    mark: Mark,
}

/// One row per entry: a swatch and the label.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    entries: &[Entry],
) -> Result<(), DrawErr<DB>> {
    let text = (FONT, TEXT_SIZE).into_font();
    let x = MARGIN as i32;
    for (i, e) in entries.iter().enumerate() {
        let y = (2 * MARGIN + (TEXT_SIZE + 2 * LINE_GAP) * i as u32) as i32;
        let mid = y + TEXT_SIZE as i32 / 2;
        let colour = e.colour.style();
        let end = x + SWATCH as i32;
        match e.mark {
            Mark::Line => area.draw(&PathElement::new(
                [(x, mid), (end, mid)],
                colour.stroke_width(2),
            ))?,
            Mark::Dashed => area.draw(&DashedPathElement::new(
                [(x, mid), (end, mid)],
                6,
                4,
                colour.stroke_width(2),
            ))?,
            Mark::Box => area.draw(&Rectangle::new(
                [(x + 6, mid - 6), (x + 18, mid + 6)],
                colour.filled(),
            ))?,
        }
        area.draw_text(e.label, &text.color(&BLACK), (end + MARGIN as i32, y))?;
    }
    Ok(())
}

/// A linear axis whose ticks (grid lines and labels) are the given values.
struct Axis {
    linear: RangedCoordf64,
    ticks: Vec<f64>,
}

fn axis(range: (f64, f64), ticks: Vec<f64>) -> Axis {
    Axis {
        linear: (range.0..range.1).into(),
        ticks,
    }
}

impl Ranged for Axis {
    type FormatOption = DefaultFormatting;
    type ValueType = f64;

    fn map(&self, value: &f64, limit: (i32, i32)) -> i32 {
        self.linear.map(value, limit)
    }

    fn key_points<Hint: KeyPointHint>(&self, hint: Hint) -> Vec<f64> {
        if hint.weight().allow_light_points() {
            vec![]
        } else {
            self.ticks.clone()
        }
    }

    fn range(&self) -> std::ops::Range<f64> {
        self.linear.range()
    }
}

/// The x and y ranges and ticks of a line panel.
type Scales = (((f64, f64), Vec<f64>), ((f64, f64), Vec<f64>));

fn line_scales(lines: &Lines) -> Scales {
    let finite = |v: &f64| v.is_finite();
    let xs = lines
        .series
        .iter()
        .flat_map(|s| s.points.iter().map(|p| p.0))
        .filter(finite);
    let ys = lines
        .series
        .iter()
        .flat_map(|s| {
            let band = s.band.iter().flat_map(|b| [b.1, b.2]);
            s.points.iter().map(|p| p.1).chain(band)
        })
        .filter(finite);
    (scale(lines.x_range, xs), scale(lines.y_range, ys))
}

/// The width of the left label area a panel needs (its widest tick label or category name).
fn y_area<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
) -> Result<u32, DrawErr<DB>> {
    let font: TextStyle = (FONT, TEXT_SIZE).into();
    let labels: Vec<String> = match &panel.kind {
        PanelKind::Lines(lines) => line_scales(lines).1.1.into_iter().map(tick_label).collect(),
        PanelKind::Bars(bars) => bars.categories.clone(),
    };
    let widest = labels
        .iter()
        .map(|l| area.estimate_text_size(l, &font))
        .try_fold(0, |acc, r| r.map(|(w, _)| acc.max(w)))?;
    Ok(widest + 2 * TEXT_SIZE + 4 * LINE_GAP)
}

type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<Axis, Axis>>;

/// A chart on `area` with the shared margins and a left label area `y_area` wide.
fn chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    x: Axis,
    y: Axis,
    y_area: u32,
) -> Result<Chart<'_, DB>, DrawErr<DB>> {
    ChartBuilder::on(area)
        .margin(MARGIN)
        .x_label_area_size(2 * TEXT_SIZE + 3 * LINE_GAP)
        .y_label_area_size(y_area)
        .build_cartesian_2d(x, y)
}

/// The shared mesh style: axis descriptions, fonts, light grid lines at the ticks only.
fn mesh<'a, 'b, DB: DrawingBackend>(
    chart: &'a mut Chart<'b, DB>,
    panel: &'a Panel,
) -> MeshStyle<'b, 'a, Axis, Axis, DB> {
    let mut style = chart.configure_mesh();
    style
        .x_desc(panel.x_label.as_str())
        .y_desc(panel.y_label.as_str())
        .label_style((FONT, TEXT_SIZE))
        .axis_desc_style((FONT, TEXT_SIZE))
        .light_line_style(WHITE)
        .bold_line_style(RGBColor(225, 225, 225));
    style
}

fn draw_lines<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    lines: &Lines,
    y_area: u32,
) -> Result<(), DrawErr<DB>> {
    let ((x_range, x_ticks), (y_range, y_ticks)) = line_scales(lines);
    let mut chart = chart(area, axis(x_range, x_ticks), axis(y_range, y_ticks), y_area)?;
    mesh(&mut chart, panel)
        .x_label_formatter(&|v| tick_label(*v))
        .y_label_formatter(&|v| tick_label(*v))
        .draw()?;
    let clamp = |(x, y): (f64, f64)| (x, y.clamp(y_range.0, y_range.1));
    for s in &lines.series {
        let colour = s.colour.style();
        let band: Vec<(f64, f64)> = s
            .band
            .iter()
            .filter(|b| b.0.is_finite() && b.1.is_finite() && b.2.is_finite())
            .map(|b| clamp((b.0, b.2)))
            .chain(
                s.band
                    .iter()
                    .rev()
                    .filter(|b| b.0.is_finite() && b.1.is_finite() && b.2.is_finite())
                    .map(|b| clamp((b.0, b.1))),
            )
            .collect();
        if band.len() >= 4 {
            chart.draw_series([Polygon::new(band, colour.mix(0.18).filled())])?;
        }
        let points: Vec<(f64, f64)> = s
            .points
            .iter()
            .copied()
            .filter(|p| p.0.is_finite() && p.1.is_finite())
            .map(clamp)
            .collect();
        if s.dashed {
            chart.draw_series(DashedLineSeries::new(
                points.clone(),
                6,
                4,
                colour.stroke_width(2),
            ))?;
        } else {
            chart.draw_series(LineSeries::new(points.clone(), colour.stroke_width(2)))?;
        }
        if s.markers {
            chart.draw_series(points.iter().map(|&p| Circle::new(p, 3, colour.filled())))?;
        }
    }
    Ok(())
}

fn draw_bars<DB: DrawingBackend>(
    area: &DrawingArea<DB, Shift>,
    panel: &Panel,
    bars: &Bars,
    y_area: u32,
) -> Result<(), DrawErr<DB>> {
    let t = |v: f64| match (bars.log, v.is_finite()) {
        (_, false) => f64::NAN,
        (true, _) if v < 1.0 => 0.0,
        (true, _) => v.log10(),
        (false, _) => v,
    };
    let values = bars.groups.iter().flat_map(|g| {
        let intervals = g.intervals.iter().flatten().flat_map(|&(lo, hi)| [lo, hi]);
        let dots = g.dots.iter().flatten().copied();
        g.values.iter().copied().chain(intervals).chain(dots)
    });
    let (x_range, x_ticks) = if bars.log {
        let top = values.map(t).filter(|v| v.is_finite()).fold(1.0, f64::max);
        let top = top.ceil();
        ((0.0, top), (0..=top as u32).map(f64::from).collect())
    } else {
        scale(bars.range, values.filter(|v| v.is_finite()))
    };
    // Whiskers and dots outside a fixed range end at its edge.
    let t = |v: f64| t(v).clamp(x_range.0, x_range.1);
    let n = bars.categories.len();
    let names: Vec<&str> = bars.categories.iter().map(String::as_str).collect();
    // Row i (top to bottom) is centred on y = n - 1 - i.
    let rows: Vec<f64> = (0..n).map(|i| i as f64).collect();
    let log = bars.log;
    let mut chart = chart(
        area,
        axis(x_range, x_ticks),
        axis((-0.5, n as f64 - 0.5), rows),
        y_area,
    )?;
    mesh(&mut chart, panel)
        .x_label_formatter(&|v| {
            if log {
                tick_label(10f64.powf(*v))
            } else {
                tick_label(*v)
            }
        })
        .y_label_formatter(&|v| {
            let i = n as f64 - 1.0 - v.round();
            names.get(i as usize).copied().unwrap_or("").to_owned()
        })
        .disable_y_mesh()
        .draw()?;
    let g_count = bars.groups.len().max(1) as f64;
    let thickness = 0.8 / g_count;
    for (g, group) in bars.groups.iter().enumerate() {
        let colour = group.colour.style();
        for (i, &v) in group.values.iter().enumerate() {
            let top = (n - 1 - i) as f64 + 0.4 - thickness * g as f64;
            let mid = top - thickness * 0.5;
            let v = t(v);
            if v.is_finite() {
                chart.draw_series([Rectangle::new(
                    [(x_range.0.max(0.0), top - 0.9 * thickness), (v, top)],
                    colour.mix(0.6).filled(),
                )])?;
            }
            if let Some(Some((lo, hi))) = group.intervals.get(i) {
                chart.draw_series([ErrorBar::new_horizontal(
                    mid,
                    t(*lo),
                    v,
                    t(*hi),
                    BLACK.stroke_width(1),
                    8,
                )])?;
            }
            let dots = group.dots.get(i).map_or(&[][..], Vec::as_slice);
            chart.draw_series(
                dots.iter()
                    .map(|&d| Circle::new((t(d), mid), 3, BLACK.filled())),
            )?;
        }
    }
    Ok(())
}

/// An axis range (the given one, or the data's widened to tick multiples and to 0) and its ticks.
fn scale(fixed: Option<(f64, f64)>, data: impl Iterator<Item = f64>) -> ((f64, f64), Vec<f64>) {
    let (lo, hi) = fixed.unwrap_or_else(|| {
        let (lo, hi) = data.fold((0.0f64, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
        (lo, if hi > lo { hi } else { lo + 1.0 })
    });
    let step = tick_step(hi - lo);
    let (lo, hi) = match fixed {
        Some(range) => range,
        None => ((lo / step).floor() * step, (hi / step).ceil() * step),
    };
    let first = (lo / step).ceil() as i64;
    let last = (hi / step + 1e-9).floor() as i64;
    ((lo, hi), (first..=last).map(|k| k as f64 * step).collect())
}

/// A round tick spacing (1, 2, 2.5 or 5 times a power of ten) giving four to nine ticks over `span`.
fn tick_step(span: f64) -> f64 {
    let raw = span.max(f64::MIN_POSITIVE) / 6.0;
    let power = 10f64.powf(raw.log10().floor());
    [1.0, 2.0, 2.5, 5.0, 10.0]
        .into_iter()
        .map(|m| m * power)
        .find(|&s| s >= raw)
        .unwrap_or(10.0 * power)
}

/// Axis numbers: thousands and millions as "5k", "2.5k", "2M", others plainly with up to two
/// decimals.
pub fn tick_label(v: f64) -> String {
    let v = if v.abs() < 1e-9 { 0.0 } else { v };
    let (scaled, suffix) = if v.abs() >= 1e6 {
        (v / 1e6, "M")
    } else if v.abs() >= 1e3 {
        (v / 1e3, "k")
    } else {
        (v, "")
    };
    let text = format!("{scaled:.2}");
    let text = text.trim_end_matches('0').trim_end_matches('.');
    format!("{text}{suffix}")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn figure(kind: PanelKind) -> Figure {
        Figure {
            title: "a<b & c".into(),
            notes: vec!["note".into()],
            width: 640,
            panels: vec![Panel {
                height: 300,
                x_label: "x".into(),
                y_label: "y".into(),
                kind,
            }],
        }
    }

    fn lines() -> PanelKind {
        PanelKind::Lines(Lines {
            series: vec![
                Series::line(
                    "net",
                    palette(0),
                    vec![(0.0, 1.0), (5.0, f64::NAN), (10.0, 3.0)],
                ),
                Series::level(Some("idle".into()), GREY, 2.0, (0.0, 10.0)),
                Series::level(Some("idle".into()), GREY, 2.5, (0.0, 10.0)),
            ],
            ..Lines::default()
        })
    }

    #[test]
    fn svg_and_png_of_the_same_figure() {
        let [(svg_ext, svg), (png_ext, png)] = figure(lines()).render().unwrap();
        assert_eq!((svg_ext, png_ext), ("svg", "png"));
        let svg = String::from_utf8(svg).unwrap();
        assert!(svg.starts_with("<svg") && svg.trim_end().ends_with("</svg>"));
        assert!(svg.contains("a&lt;b &amp; c"), "title escaped");
        assert!(!svg.contains("NaN"), "non-finite points left out");
        // One legend row per label: "idle" twice in the series, once in the legend.
        assert_eq!(svg.matches(">\nidle\n<").count(), 1, "{svg}");
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
        let size = figure(lines()).size();
        assert_eq!(
            size,
            (
                640,
                MARGIN + TITLE_SIZE + LINE_GAP + TEXT_SIZE + LINE_GAP + 300 + MARGIN
            )
        );
    }

    #[test]
    fn bars_need_a_value_per_category() {
        let bars = |values: Vec<f64>| {
            PanelKind::Bars(Bars {
                categories: vec!["a".into(), "b".into()],
                log: true,
                range: None,
                groups: vec![BarGroup {
                    label: "ops".into(),
                    colour: palette(1),
                    values,
                    intervals: vec![],
                    dots: vec![vec![], vec![3.0, 4.0]],
                }],
            })
        };
        assert!(matches!(
            figure(bars(vec![1.0])).svg(),
            Err(PlotError::Invalid { .. })
        ));
        let svg = figure(bars(vec![0.0, 1000.0])).svg().unwrap();
        for label in ["1k", "a", "b"] {
            assert!(svg.contains(&format!(">\n{label}\n<")), "{label}: {svg}");
        }
    }

    #[test]
    fn scales_reach_round_numbers_and_zero() {
        assert_eq!(
            scale(None, [3.0, 27.3].into_iter()),
            ((0.0, 30.0), vec![0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0])
        );
        let labels: Vec<String> = scale(Some((0.0, 1.0)), [].into_iter())
            .1
            .into_iter()
            .map(tick_label)
            .collect();
        assert_eq!(labels, ["0", "0.2", "0.4", "0.6", "0.8", "1"]);
        assert_eq!(scale(None, [0.0, 15000.0].into_iter()).1.len(), 7);
        assert_eq!(scale(None, [].into_iter()).0, (0.0, 1.0));
    }

    #[test]
    fn tick_labels_read_naturally() {
        assert_eq!(tick_label(5000.0), "5k");
        assert_eq!(tick_label(12500.0), "12.5k");
        assert_eq!(tick_label(2e6), "2M");
        assert_eq!(tick_label(30.0), "30");
        assert_eq!(tick_label(0.5), "0.5");
        assert_eq!(tick_label(0.25), "0.25");
        assert_eq!(tick_label(-1e-12), "0");
    }
}
