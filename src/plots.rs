//! PNG plots written next to the snapshots by `mpflow run --out`: the free
//! surface along the channel and the pressure and velocity profiles of each
//! section, in the paper's non-dimensional form where the scene gives y_c.

use std::path::{Path, PathBuf};
use std::sync::Once;

use anyhow::Context;
use mpflow_solver::{Report, SectionSample};
use plotters::prelude::*;

/// Font family name the plots use.
pub const FONT: &str = "sans-serif";

/// Registers the embedded DejaVu font once (no system fontconfig needed).
pub fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // A failure here only loses the text of the plots.
        let _ = plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular());
    });
}

/// Writes the plots the report has data for; returns the files written.
pub fn write_all(report: &Report, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    register_font();
    let mut out = Vec::new();
    if !report.surface.is_empty() {
        let path = dir.join("surface_profile.png");
        surface(report, &path).context("plotting the free surface")?;
        out.push(path);
    }
    let mut names: Vec<&str> = report.sections.iter().map(|s| s.name.as_str()).collect();
    names.dedup();
    names.sort();
    names.dedup();
    if !names.is_empty() {
        let last: Vec<&SectionSample> =
            names.iter().filter_map(|n| report.sections.iter().rev().find(|s| s.name == *n)).collect();
        let path = dir.join("section_profiles.png");
        sections(&last, &path).context("plotting the section profiles")?;
        out.push(path);
    }
    Ok(out)
}

fn surface(report: &Report, path: &Path) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1000, 420)).into_drawing_area();
    root.fill(&WHITE)?;
    let xs = report.surface.iter().map(|p| p[0]);
    let ys = report.surface.iter().map(|p| p[1]);
    let (x0, x1) = (xs.clone().fold(f64::INFINITY, f64::min), xs.fold(f64::NEG_INFINITY, f64::max));
    let (y0, y1) = (ys.clone().fold(f64::INFINITY, f64::min).min(0.0), ys.fold(f64::NEG_INFINITY, f64::max));
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{}: free surface at t = {:.2} s", report.case, report.end_time), (FONT, 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..(y1 * 1.1))?;
    chart.configure_mesh().x_desc("x (m)").y_desc("y (m)").label_style((FONT, 14)).draw()?;
    chart
        .draw_series(LineSeries::new(report.surface.iter().map(|p| (p[0], p[1])), BLUE.stroke_width(2)))?
        .label("highest water point")
        .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLUE));
    chart.configure_series_labels().label_font((FONT, 14)).border_style(BLACK).draw()?;
    root.present()?;
    Ok(())
}

fn sections(samples: &[&SectionSample], path: &Path) -> anyhow::Result<()> {
    let root = BitMapBackend::new(path, (1100, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let (left, right) = root.split_horizontally(550);
    let colours = [RED, BLUE, GREEN, MAGENTA, CYAN];
    let nondim = samples.iter().all(|s| s.nondimensional.is_some());
    // Each point as (height, pressure, speed), non-dimensional where possible.
    let series: Vec<Vec<(f64, f64, f64)>> = samples
        .iter()
        .map(|s| match &s.nondimensional {
            Some(nd) if nondim => nd.points.iter().map(|p| (p[0], p[1], p[2])).collect(),
            _ => s.points.iter().map(|p| (p[0], p[1], p[2].hypot(p[3]))).collect(),
        })
        .collect();
    let all = series.iter().flatten();
    let ymax = all.clone().map(|p| p.0).fold(0.0, f64::max).max(1e-6) * 1.1;
    let pmax = all.clone().map(|p| p.1).fold(0.0, f64::max).max(1e-6) * 1.1;
    let pmin = all.clone().map(|p| p.1).fold(0.0, f64::min);
    let vmax = all.map(|p| p.2).fold(0.0, f64::max).max(1e-6) * 1.1;
    let (yl, pl, vl) = if nondim { ("y / y_c", "p / (γ y_c)", "|v| / v_c") } else { ("y (m)", "p (Pa)", "|v| (m/s)") };
    let t = samples.first().map_or(0.0, |s| s.t);
    let mut pc = ChartBuilder::on(&left)
        .caption(format!("pressure at t = {t:.2} s"), (FONT, 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(pmin..pmax, 0.0..ymax)?;
    pc.configure_mesh().x_desc(pl).y_desc(yl).label_style((FONT, 14)).draw()?;
    let mut vc = ChartBuilder::on(&right)
        .caption(format!("speed at t = {t:.2} s"), (FONT, 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(55)
        .build_cartesian_2d(0.0..vmax.max(if nondim { 1.8 } else { 0.0 }), 0.0..ymax)?;
    vc.configure_mesh().x_desc(vl).y_desc(yl).label_style((FONT, 14)).draw()?;
    for (k, (s, pts)) in samples.iter().zip(&series).enumerate() {
        let c = colours[k % colours.len()];
        pc.draw_series(pts.iter().map(|p| Circle::new((p.1, p.0), 3, c.filled())))?
            .label(s.name.clone())
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
        vc.draw_series(pts.iter().map(|p| Circle::new((p.2, p.0), 3, c.filled())))?
            .label(s.name.clone())
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, c.filled()));
    }
    if nondim {
        // Bernoulli bound without loss, p ≥ 0: v/v_c ≤ √(3 − 2 y/y_c).
        let bound = (0..=40).map(|i| {
            let y = 0.75 * i as f64 / 40.0;
            ((3.0 - 2.0 * y).sqrt(), y)
        });
        vc.draw_series(LineSeries::new(bound, BLACK.stroke_width(1)))?
            .label("Bernoulli bound")
            .legend(|(x, y)| PathElement::new([(x, y), (x + 20, y)], BLACK));
    }
    pc.configure_series_labels().label_font((FONT, 14)).border_style(BLACK).draw()?;
    vc.configure_series_labels().label_font((FONT, 14)).border_style(BLACK).draw()?;
    root.present()?;
    Ok(())
}
