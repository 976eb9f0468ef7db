//! Pictures of training: a run's loss and validation curves, and the learning curve of the
//! shipped weights against the paper and the baselines. Text is drawn with a bundled DejaVu
//! font, so nothing is needed from the machine.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;
use serde::Deserialize;

const FONT: &str = "sans-serif";

fn register_font() -> Result<(), String> {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font(
            FONT,
            FontStyle::Normal,
            include_bytes!("../../assets/fonts/DejaVuSans.ttf"),
        )
        .is_ok()
    });
    ok.then_some(())
        .ok_or_else(|| "the bundled font did not load".into())
}

fn e(err: impl std::fmt::Display) -> String {
    err.to_string()
}

/// `(step, samples, value)` of every `kind` record of a log that has `field`; samples come from
/// the training records (validation records carry only the step).
fn log_series(text: &str, kind: &str, field: &str) -> Vec<(f64, f64, f64)> {
    let records: Vec<serde_json::Value> = text
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let mut samples_at: Vec<(f64, f64)> = records
        .iter()
        .filter(|v| v["kind"] == "train")
        .filter_map(|v| Some((v["step"].as_f64()?, v["samples"].as_f64()?)))
        .collect();
    samples_at.sort_by(|a, b| a.0.total_cmp(&b.0));
    let per_step = samples_at
        .last()
        .map(|&(s, n)| if s > 0.0 { n / s } else { 0.0 })
        .unwrap_or(0.0);
    records
        .iter()
        .filter(|v| v["kind"] == kind)
        .filter_map(|v| {
            let step = v["step"].as_f64()?;
            Some((step, step * per_step, v[field].as_f64()?))
        })
        .collect()
}

/// The loss and validation error of a run's JSONL log against the optimiser step, as a PNG.
pub fn plot_log(log: &Path, out: &Path) -> Result<(), String> {
    register_font()?;
    let text = String::from_utf8_lossy(&crate::io::read(log)?).into_owned();
    let train: Vec<(f64, f64)> = log_series(&text, "train", "loss")
        .into_iter()
        .map(|(s, _, l)| (s, l.max(1e-9)))
        .collect();
    let val: Vec<(f64, f64)> = log_series(&text, "val", "error_x1000")
        .into_iter()
        .map(|(s, _, v)| (s, (v / 1e3).max(1e-9)))
        .collect();
    if train.is_empty() {
        return Err(format!("{}: no training records to plot", log.display()));
    }
    let (w, h) = (900u32, 520u32);
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    // Drawn in memory, then written as every output is (atomically, errors naming the path).
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(e)?;
        let xmax = train.iter().chain(&val).map(|p| p.0).fold(1.0, f64::max);
        let ys: Vec<f64> = train.iter().chain(&val).map(|p| p.1).collect();
        // A margin of a factor 1.5 either way keeps the extreme points off the frame.
        let ymin = ys.iter().cloned().fold(f64::INFINITY, f64::min).max(1e-9) / 1.5;
        let ymax = ys.iter().cloned().fold(0.0, f64::max).max(ymin * 10.0) * 1.5;
        let mut chart = ChartBuilder::on(&root)
            .caption("Training curves", (FONT, 22))
            .margin(15)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(0f64..xmax, (ymin..ymax).log_scale())
            .map_err(e)?;
        chart
            .configure_mesh()
            .x_desc("optimiser step")
            .y_desc("loss / error (log scale)")
            .x_label_formatter(&|x| {
                if x.fract() == 0.0 {
                    format!("{x:.0}")
                } else {
                    format!("{x:.1}")
                }
            })
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 16))
            .draw()
            .map_err(e)?;
        chart
            .draw_series(LineSeries::new(train, &BLUE))
            .map_err(e)?
            .label("training loss")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
        if !val.is_empty() {
            // Markers as well as the line: a run's first validation is a single point.
            chart
                .draw_series(val.iter().map(|&p| Circle::new(p, 4, RED.filled())))
                .map_err(e)?;
            chart
                .draw_series(LineSeries::new(val, RED.stroke_width(2)))
                .map_err(e)?
                .label("validation error (normalised box centres)")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], RED.stroke_width(2)));
        }
        chart
            .configure_series_labels()
            .label_font((FONT, 14))
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .draw()
            .map_err(e)?;
        root.present().map_err(e)?;
    }
    crate::io::write_png(out, &rgb, w, h)
}

/// What the learning-curve picture shows: the shipped runs' logs and measured results (the
/// model cards' numbers), and the paper's and the baselines' results.
#[derive(Deserialize)]
pub struct CurveManifest {
    pub simb: SimbCurve,
    pub phyre: PhyreCurve,
}

#[derive(Deserialize)]
pub struct SimbCurve {
    /// The chained runs of the shipped weights, in training order.
    pub runs: Vec<CurveRun>,
    /// Test error x1000 on [0, T] of weights along the runs, `(samples, error, label)`: the
    /// last is the shipped weights (drawn filled), earlier ones hollow.
    pub test: Vec<(f64, f64, String)>,
    /// The same for SimB-5 on [0, 2T] (5 balls; trained on 3), drawn as crosses.
    #[serde(default)]
    pub test5: Vec<(f64, f64, String)>,
    /// The paper's SimB-5 `(samples, error)`.
    #[serde(default)]
    pub paper5: Option<(f64, f64)>,
    /// `(error, label)`: constant across samples.
    pub baselines: Vec<(f64, String)>,
    /// The paper's `(samples, error)`.
    pub paper: (f64, f64),
}

#[derive(Deserialize)]
pub struct CurveRun {
    /// A JSONL training log, relative to the manifest.
    pub log: String,
    pub label: String,
}

#[derive(Deserialize)]
pub struct PhyreCurve {
    /// `(samples, AUCCESS, label)` of shipped weights.
    pub test: Vec<(f64, f64, String)>,
    /// `(AUCCESS, label)`: constant across samples.
    pub baselines: Vec<(f64, String)>,
    /// The paper's `(samples, AUCCESS)`, per setup: `(samples, AUCCESS, label)`.
    pub paper: Vec<(f64, f64, String)>,
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(23, 190, 207),
    RGBColor(227, 119, 194),
    RGBColor(188, 189, 34),
];

/// Error and AUCCESS against training samples for the shipped weights (log axes), with the
/// paper's result and the baselines as lines: where the training budget stands.
pub fn plot_learning_curve(manifest: &Path, out: &Path) -> Result<(), String> {
    register_font()?;
    let bytes = crate::io::read(manifest)?;
    let m: CurveManifest =
        serde_json::from_slice(&bytes).map_err(|err| format!("{}: {err}", manifest.display()))?;
    let dir = manifest.parent().unwrap_or(Path::new("."));
    let mut runs = Vec::new();
    let mut offset = 0.0;
    for run in &m.simb.runs {
        let path = dir.join(&run.log);
        let text = String::from_utf8_lossy(&crate::io::read(&path)?).into_owned();
        let val: Vec<(f64, f64)> = log_series(&text, "val", "error_x1000")
            .into_iter()
            .map(|(_, n, v)| (offset + n, v))
            .collect();
        let trained = log_series(&text, "train", "samples")
            .last()
            .map(|p| p.2)
            .ok_or_else(|| format!("{}: no training records", path.display()))?;
        offset += trained;
        runs.push((run.label.clone(), val));
    }
    let (w, h) = (1400u32, 560u32);
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    // Drawn in memory, then written as every output is (atomically, errors naming the path).
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(e)?;
        let (left, right) = root.split_horizontally(760);
        simb_panel(&left, &m.simb, &runs)?;
        phyre_panel(&right, &m.phyre)?;
        root.present().map_err(e)?;
    }
    crate::io::write_png(out, &rgb, w, h)
}

/// 1000 as "1K", 2e7 as "20M".
fn count(x: f64) -> String {
    match x {
        x if x >= 1e6 => format!("{}M", x / 1e6),
        x if x >= 1e3 => format!("{}K", x / 1e3),
        x => format!("{x}"),
    }
}

/// Baselines in greys and browns, apart from the runs' colours.
const BASELINE: [RGBColor; 2] = [RGBColor(90, 90, 90), RGBColor(170, 110, 80)];

/// Grid and axes of a panel whose x axis counts training samples.
fn draw_samples_mesh<X, Y>(
    chart: &mut ChartContext<'_, BitMapBackend<'_>, Cartesian2d<X, Y>>,
    y_desc: &str,
) -> Result<(), String>
where
    X: Ranged<ValueType = f64> + plotters::coord::ranged1d::ValueFormatter<f64>,
    Y: Ranged<ValueType = f64> + plotters::coord::ranged1d::ValueFormatter<f64>,
{
    chart
        .configure_mesh()
        .x_desc("training samples (log scale)")
        .y_desc(y_desc)
        .x_label_formatter(&|x| count(*x))
        .y_label_formatter(&|y| format!("{y}"))
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 15))
        .draw()
        .map_err(e)
}

/// Each `(value, label)` as a dashed horizontal line across the samples axis, up to `x_max`.
fn draw_baselines<X: Ranged<ValueType = f64>, Y: Ranged<ValueType = f64>>(
    chart: &mut ChartContext<'_, BitMapBackend<'_>, Cartesian2d<X, Y>>,
    baselines: &[(f64, String)],
    x_max: f64,
) -> Result<(), String> {
    for (i, (value, label)) in baselines.iter().enumerate() {
        let c = BASELINE[i % BASELINE.len()];
        chart
            .draw_series(DashedLineSeries::new(
                vec![(1e3, *value), (x_max, *value)],
                8,
                5,
                c.stroke_width(2),
            ))
            .map_err(e)?
            .label(label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    Ok(())
}

type Panel<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

fn simb_panel(
    area: &Panel,
    m: &SimbCurve,
    runs: &[(String, Vec<(f64, f64)>)],
) -> Result<(), String> {
    let mut chart = ChartBuilder::on(area)
        .caption("SimB: prediction error vs training samples", (FONT, 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d((1e3f64..2e8).log_scale(), (1f64..1e4).log_scale())
        .map_err(e)?;
    draw_samples_mesh(&mut chart, "error x1000, normalised centres (log)")?;
    for (i, (label, val)) in runs.iter().enumerate() {
        let c = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(val.clone(), c.stroke_width(2)))
            .map_err(e)?
            .label(label.as_str())
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], c.stroke_width(2)));
    }
    draw_baselines(&mut chart, &m.baselines, 2e8)?;
    for (i, (n, v, label)) in m.test.iter().enumerate() {
        let style = if i + 1 == m.test.len() {
            BLACK.filled()
        } else {
            BLACK.stroke_width(2)
        };
        chart
            .draw_series(std::iter::once(Circle::new((*n, *v), 6, style)))
            .map_err(e)?
            .label(label.as_str())
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, style));
    }
    for (i, (n, v, label)) in m.test5.iter().enumerate() {
        let c = if i + 1 == m.test5.len() {
            BLACK
        } else {
            BASELINE[0]
        };
        chart
            .draw_series(std::iter::once(Cross::new((*n, *v), 6, c.stroke_width(3))))
            .map_err(e)?
            .label(label.as_str())
            .legend(move |(x, y)| Cross::new((x + 10, y), 5, c.stroke_width(3)));
    }
    if let Some((n, v)) = m.paper5 {
        chart
            .draw_series(std::iter::once(Cross::new((n, v), 7, RED.stroke_width(3))))
            .map_err(e)?
            .label("paper, SimB-5 [0, 2T] (RPIN, 20M samples)")
            .legend(|(x, y)| Cross::new((x + 10, y), 5, RED.stroke_width(3)));
    }
    let (n, v) = m.paper;
    chart
        .draw_series(std::iter::once(TriangleMarker::new(
            (n, v),
            8,
            RED.filled(),
        )))
        .map_err(e)?
        .label("paper, SimB [0, T] (RPIN, 20M samples)")
        .legend(|(x, y)| TriangleMarker::new((x + 10, y), 6, RED.filled()));
    draw_legend(&mut chart, SeriesLabelPosition::UpperRight)
}

fn phyre_panel(area: &Panel, m: &PhyreCurve) -> Result<(), String> {
    let mut chart = ChartBuilder::on(area)
        .caption("PHYRE fold 0: AUCCESS vs training samples", (FONT, 20))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(50)
        .build_cartesian_2d((1e3f64..1e7).log_scale(), 0f64..100.0)
        .map_err(e)?;
    draw_samples_mesh(&mut chart, "AUCCESS x100")?;
    draw_baselines(&mut chart, &m.baselines, 1e7)?;
    for (i, (n, v, label)) in m.test.iter().enumerate() {
        let c = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(std::iter::once(Circle::new((*n, *v), 6, c.filled())))
            .map_err(e)?
            .label(label.as_str())
            .legend(move |(x, y)| Circle::new((x + 10, y), 5, c.filled()));
    }
    for (i, (n, v, label)) in m.paper.iter().enumerate() {
        let c = PALETTE[i % PALETTE.len()];
        chart
            .draw_series(std::iter::once(TriangleMarker::new(
                (*n, *v),
                8,
                c.filled(),
            )))
            .map_err(e)?
            .label(label.as_str())
            .legend(move |(x, y)| TriangleMarker::new((x + 10, y), 6, c.filled()));
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)
}

fn draw_legend<'a, X: Ranged<ValueType = f64>, Y: Ranged<ValueType = f64>>(
    chart: &mut ChartContext<'a, BitMapBackend<'a>, Cartesian2d<X, Y>>,
    at: SeriesLabelPosition,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .position(at)
        .label_font((FONT, 13))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()
        .map_err(e)
}
