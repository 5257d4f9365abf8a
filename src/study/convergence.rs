//! `mpflow study convergence`: every metric's error against wall time over a
//! matrix of cell sizes and points per element, each run independent.

use std::path::PathBuf;

use anyhow::Context;
use plotters::prelude::*;
use serde::Serialize;

/// Arguments of `mpflow study convergence`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scene file or preset.
    #[arg(default_value = "free-overfall")]
    pub case: String,
    /// Cell sizes (m).
    #[arg(long, value_delimiter = ',', default_values_t = [0.03, 0.02, 0.01, 0.005])]
    pub cells: Vec<f64>,
    /// Points per element; default 4, 8 and the two largest the element supports.
    #[arg(long, value_delimiter = ',')]
    pub ppe: Vec<usize>,
    /// Overrides applied to every run.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
    /// When each run is read: as the case says (`case`: to steady state for
    /// the shipped inflow cases), or at the paper's t = 2 s (`paper`: no
    /// steady-state end, `time.end = 2`).
    #[arg(long, value_enum, default_value_t = Protocol::Case)]
    pub protocol: Protocol,
    /// Output folder for the CSV, Markdown table and plot.
    #[arg(long, default_value = "study-convergence")]
    pub out: PathBuf,
    /// Write the rows as JSON here.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Worker threads per run.
    #[arg(long)]
    pub threads: Option<usize>,
}

/// When a run of the study is read.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum Protocol {
    /// As the case says (`time.steady`, `time.end`).
    Case,
    /// The paper's: at t = 2 s, whether steady or not.
    Paper,
}

/// One run of the matrix.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Cell size (m).
    pub cell: f64,
    /// Points per element.
    pub ppe: usize,
    /// Dimension.
    pub dimension: usize,
    /// Peak point count.
    pub particles: usize,
    /// Steps.
    pub steps: u64,
    /// Mean time step (s).
    pub dt: f64,
    /// Wall time (s).
    pub wall_seconds: f64,
    /// Particle-steps per second.
    pub particle_steps_per_second: f64,
    /// Simulated time the run was read at (s).
    pub end_time: f64,
    /// When it was judged steady, if it was.
    pub steady_at: Option<f64>,
    /// Metric name → (value, relative error).
    pub metrics: Vec<(String, f64, Option<f64>)>,
    /// The solver's error, when the run failed.
    pub error: Option<String>,
}

/// The paper's Table 1 (8 PPE): cell, brink-depth error.
const PAPER: [(f64, f64); 3] = [(0.03, 0.0344), (0.01, 0.0190), (0.005, 0.0188)];

/// Runs the study.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut base = crate::case::load(&args.case, &args.set)?;
    if args.protocol == Protocol::Paper {
        base.time.steady = None;
        base.time.end = 2.0;
    }
    let ppes = if args.ppe.is_empty() {
        let s = mpflow_solver::core::seeding::supported_counts(base.dimension);
        let mut v = vec![4, 8];
        v.extend(s.iter().rev().take(2).rev());
        v.retain(|p| s.contains(p));
        v.dedup();
        v
    } else {
        args.ppe.clone()
    };
    let total = args.cells.len() * ppes.len();
    let mut rows = Vec::new();
    for &ppe in &ppes {
        for &cell in &args.cells {
            let scene = base
                .with_overrides(&[format!("mesh.cell={cell}"), format!("particles.per_element={ppe}")])
                .with_context(|| format!("cell {cell}, PPE {ppe}"))?;
            let row = match super::run_scene(&scene, args.threads)? {
                Ok(r) => Row {
                    cell,
                    ppe,
                    dimension: r.dimension,
                    particles: r.particles.max,
                    steps: r.steps,
                    dt: r.dt,
                    wall_seconds: r.wall_seconds,
                    particle_steps_per_second: r.particle_steps_per_second,
                    end_time: r.end_time,
                    steady_at: r.steady_at,
                    metrics: r.metrics.iter().map(|m| (m.name.clone(), m.value, m.relative_error)).collect(),
                    error: None,
                },
                Err(e) => Row {
                    cell,
                    ppe,
                    dimension: scene.dimension,
                    particles: 0,
                    steps: 0,
                    dt: 0.0,
                    wall_seconds: 0.0,
                    particle_steps_per_second: 0.0,
                    end_time: 0.0,
                    steady_at: None,
                    metrics: Vec::new(),
                    error: Some(e.to_string()),
                },
            };
            eprintln!(
                "[{}/{total}] cell {cell} PPE {ppe}: {:.1} s wall, {} points, read at t = {:.2} s{}{}",
                rows.len() + 1,
                row.wall_seconds,
                row.particles,
                row.end_time,
                if row.steady_at.is_some() { " (steady)" } else { "" },
                row.metrics
                    .first()
                    .map(|m| format!(", {} = {:.5} ({:.2} %)", m.0, m.1, m.2.unwrap_or(0.0) * 100.0))
                    .or(row.error.as_ref().map(|e| format!(", failed: {e}")))
                    .unwrap_or_default()
            );
            rows.push(row);
        }
    }
    std::fs::create_dir_all(&args.out)?;
    super::write(&args.out.join("convergence.csv"), &csv(&rows))?;
    super::write(&args.out.join("convergence.md"), &markdown(&rows, &base.name))?;
    plot(&rows, &args.out.join("convergence.png"))?;
    if let Some(p) = &args.report {
        super::write(p, &serde_json::to_string_pretty(&rows)?)?;
    }
    println!("{}", markdown(&rows, &base.name));
    Ok(())
}

fn metric_names(rows: &[Row]) -> Vec<String> {
    let mut names: Vec<String> = Vec::new();
    for r in rows {
        for m in &r.metrics {
            if !names.contains(&m.0) {
                names.push(m.0.clone());
            }
        }
    }
    names
}

fn csv(rows: &[Row]) -> String {
    let names = metric_names(rows);
    let mut s = String::from("cell,ppe,dimension,particles,steps,dt,wall_seconds,particle_steps_per_second");
    for n in &names {
        s += &format!(",{n},{n}_relative_error");
    }
    s += ",error,end_time,steady_at\n";
    for r in rows {
        s += &format!(
            "{},{},{},{},{},{:e},{:.3},{:.0}",
            r.cell, r.ppe, r.dimension, r.particles, r.steps, r.dt, r.wall_seconds, r.particle_steps_per_second
        );
        for n in &names {
            match r.metrics.iter().find(|m| &m.0 == n) {
                Some(m) => s += &format!(",{},{}", m.1, m.2.map_or(String::new(), |e| e.to_string())),
                None => s += ",,",
            }
        }
        let steady = r.steady_at.map_or(String::new(), |t| t.to_string());
        s += &format!(",{},{},{steady}\n", r.error.clone().unwrap_or_default().replace(',', ";"), r.end_time);
    }
    s
}

fn markdown(rows: &[Row], case: &str) -> String {
    let names = metric_names(rows);
    let mut s = format!(
        "Convergence of `{case}`\n\n| cell (m) | PPE | D | particles | steps | Δt (s) | wall (s) | Mpart-steps/s | read at t (s) |"
    );
    for n in &names {
        s += &format!(" {n} | error |");
    }
    s += "\n|---|---|---|---|---|---|---|---|---|";
    s += &"---|---|".repeat(names.len());
    s += "\n";
    for r in rows {
        s += &format!(
            "| {} | {} | {} | {} | {} | {:.3e} | {:.1} | {:.2} | {:.2}{} |",
            r.cell,
            r.ppe,
            r.dimension,
            r.particles,
            r.steps,
            r.dt,
            r.wall_seconds,
            r.particle_steps_per_second / 1e6,
            r.end_time,
            if r.steady_at.is_some() { " steady" } else { "" }
        );
        for n in &names {
            match r.metrics.iter().find(|m| &m.0 == n) {
                Some(m) => {
                    s += &format!(" {:.5} | {} |", m.1, m.2.map_or("–".into(), |e| format!("{:.2} %", e * 100.0)))
                }
                None => s += " – | – |",
            }
        }
        if let Some(e) = &r.error {
            s += &format!(" failed: {e}");
        }
        s += "\n";
    }
    s
}

/// Relative error of the first metric against wall time, log axes, one line
/// per PPE; the paper's Table 1 errors (no run times given) as dashed lines.
fn plot(rows: &[Row], path: &std::path::Path) -> anyhow::Result<()> {
    crate::plots::register_font();
    let pts: Vec<(usize, f64, f64, f64)> = rows
        .iter()
        .filter_map(|r| {
            let e = r.metrics.first()?.2?;
            (r.wall_seconds > 0.0 && e > 0.0).then_some((r.ppe, r.cell, r.wall_seconds, e))
        })
        .collect();
    if pts.is_empty() {
        return Ok(());
    }
    let name = rows.iter().find_map(|r| r.metrics.first().map(|m| m.0.clone())).unwrap_or_default();
    let (tmin, tmax) = pts.iter().fold((f64::INFINITY, 0.0f64), |a, p| (a.0.min(p.2), a.1.max(p.2)));
    let (emin, emax) = pts.iter().fold((f64::INFINITY, 0.0f64), |a, p| (a.0.min(p.3), a.1.max(p.3)));
    let (emin, emax) = (emin.min(0.015) * 0.7, emax.max(0.035) * 1.5);
    let root = BitMapBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{name}: relative error against wall time"), (crate::plots::FONT, 22))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(70)
        .build_cartesian_2d((tmin * 0.7..tmax * 1.5).log_scale(), (emin..emax).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("wall time (s)")
        .x_labels(6)
        .x_label_formatter(&|t| format!("{t:.0}"))
        .y_desc("relative error")
        .y_label_formatter(&|e| format!("{:.1} %", e * 100.0))
        .label_style((crate::plots::FONT, 14))
        .draw()?;
    let colours = [RED, BLUE, GREEN, MAGENTA, CYAN, BLACK];
    let mut ppes: Vec<usize> = pts.iter().map(|p| p.0).collect();
    ppes.sort();
    ppes.dedup();
    for (k, ppe) in ppes.iter().enumerate() {
        let c = colours[k % colours.len()];
        let mut line: Vec<(f64, f64)> = pts.iter().filter(|p| p.0 == *ppe).map(|p| (p.2, p.3)).collect();
        line.sort_by(|a, b| a.0.total_cmp(&b.0));
        chart
            .draw_series(LineSeries::new(line.clone(), c.stroke_width(2)))?
            .label(format!("PPE {ppe}"))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], c.stroke_width(2)));
        chart.draw_series(line.iter().map(|p| Circle::new(*p, 4, c.filled())))?;
        chart.draw_series(
            pts.iter()
                .filter(|p| p.0 == *ppe)
                .map(|p| Text::new(format!("{}", p.1), (p.2, p.3), (crate::plots::FONT, 12))),
        )?;
    }
    let grey = RGBColor(120, 120, 120);
    for (k, (cell, e)) in PAPER.iter().enumerate() {
        chart.draw_series(DashedLineSeries::new([(tmin * 0.7, *e), (tmax * 1.5, *e)], 6, 4, grey.stroke_width(1)))?;
        // The 0.01 and 0.005 m errors (1.90, 1.88 %) nearly coincide: label one above, one below.
        let y = if k == 2 { e * 0.93 } else { e * 1.03 };
        chart.draw_series([Text::new(
            format!("paper, 8 PPE, cell {cell} m: {:.2} % (no run time given)", e * 100.0),
            (tmin * 0.75, y),
            (crate::plots::FONT, 12),
        )])?;
    }
    chart.configure_series_labels().label_font((crate::plots::FONT, 14)).border_style(BLACK).draw()?;
    root.present()?;
    Ok(())
}
