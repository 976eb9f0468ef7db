//! Loss and validation curves from a run's JSONL log, as a PNG.

use std::path::Path;

use plotters::prelude::*;

pub fn plot_log(log: &Path, out: &Path) -> Result<(), String> {
    let text = String::from_utf8_lossy(&crate::io::read(log)?).into_owned();
    let mut train = Vec::new();
    let mut val = Vec::new();
    for line in text.lines() {
        let Ok(v) = serde_json::from_str::<serde_json::Value>(line) else {
            continue;
        };
        let step = v["step"].as_f64().unwrap_or(0.0);
        match v["kind"].as_str() {
            Some("train") => {
                if let Some(l) = v["loss"].as_f64() {
                    train.push((step, l.max(1e-9)));
                }
            }
            Some("val") => {
                if let Some(e) = v["error_x1000"].as_f64() {
                    val.push((step, (e / 1e3).max(1e-9)));
                }
            }
            _ => {}
        }
    }
    if train.is_empty() {
        return Err("no training records to plot".into());
    }
    let (w, h) = (900u32, 500u32);
    let mut rgb = vec![0u8; (w * h * 3) as usize];
    // Drawn in memory, then written as every output is (atomically, errors naming the path).
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let xmax = train.iter().chain(&val).map(|p| p.0).fold(1.0, f64::max);
        let ys: Vec<f64> = train.iter().chain(&val).map(|p| p.1).collect();
        let ymin = ys.iter().cloned().fold(f64::INFINITY, f64::min).max(1e-9);
        let ymax = ys.iter().cloned().fold(0.0, f64::max).max(ymin * 10.0);
        let mut chart = ChartBuilder::on(&root)
            .margin(15)
            .build_cartesian_2d(0f64..xmax, (ymin..ymax).log_scale())
            .map_err(|e| e.to_string())?;
        // No fonts are assumed on the machine, so no text: grey lines mark each power of ten
        // (log scale); blue is the training loss, red the validation error on [0, T].
        let mut decade = 10f64.powf(ymin.log10().floor());
        while decade <= ymax {
            if decade >= ymin {
                chart
                    .draw_series(LineSeries::new(
                        vec![(0.0, decade), (xmax, decade)],
                        &RGBColor(210, 210, 210),
                    ))
                    .map_err(|e| e.to_string())?;
            }
            decade *= 10.0;
        }
        chart
            .draw_series(LineSeries::new(train, &BLUE))
            .map_err(|e| e.to_string())?
            .label("training loss");
        if !val.is_empty() {
            chart
                .draw_series(LineSeries::new(val, RED.stroke_width(2)))
                .map_err(|e| e.to_string())?
                .label("validation error on [0,T]");
        }
        root.present().map_err(|e| e.to_string())?;
    }
    crate::io::write_png(out, &rgb, w, h)
}
