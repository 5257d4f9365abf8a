//! `mpflow study throughput`: particle-steps per second of one full step on a
//! water block at rest filling a box, 2D and 3D, at three sizes, on 1 and 2
//! threads, with the share of the step each stage takes. The same kernel as
//! `cargo bench --bench throughput`, run through the library's `Simulation`.

use std::path::PathBuf;
use std::time::Instant;

use mpflow_solver::{Scene, Simulation, Stage};
use serde::Serialize;

/// Arguments of `mpflow study throughput`.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Target point counts.
    #[arg(long, value_delimiter = ',', default_values_t = [1e4, 1e5, 1e6])]
    pub points: Vec<f64>,
    /// Thread counts.
    #[arg(long, value_delimiter = ',', default_values_t = [1, 2])]
    pub threads: Vec<usize>,
    /// Dimensions.
    #[arg(long, value_delimiter = ',', default_values_t = [2, 3])]
    pub dimensions: Vec<usize>,
    /// Particle-steps per repetition (steps = this / points, at least 3).
    #[arg(long, default_value_t = 2e6)]
    pub work: f64,
    /// Repetitions per row (the median is reported).
    #[arg(long, default_value_t = 5)]
    pub reps: usize,
    /// Write the rows as JSON here.
    #[arg(long)]
    pub report: Option<PathBuf>,
}

/// One row of the study.
#[derive(Debug, Clone, Serialize)]
pub struct Row {
    /// Dimension.
    pub dimension: usize,
    /// Points.
    pub points: usize,
    /// Threads.
    pub threads: usize,
    /// Median particle-steps per second.
    pub particle_steps_per_second: f64,
    /// Steps per repetition.
    pub steps: u64,
    /// Share of the step per stage (name, share).
    pub stages: Vec<(String, f64)>,
}

/// A water block at rest filling a unit box with `cells` cells per side, 4 PPE.
pub fn box_scene(dimension: usize, cells: usize) -> anyhow::Result<Scene> {
    let h = 1.0 / cells as f64;
    Ok(Scene::from_toml_str(&format!(
        "name = \"box\"\ndimension = {dimension}\n[mesh]\ncell = {h}\nthickness = 1.0\n\
         boxes = [{{ min = [0.0, 0.0], max = [1.0, 1.0] }}]\n[particles]\nper_element = 4\n\
         [time]\nend = 1.0e6\n[[water]]\nmin = [0.0, 0.0]\nmax = [1.0, 1.0]\n"
    ))?)
}

fn measure<const D: usize>(scene: &Scene, threads: usize, work: f64, reps: usize) -> anyhow::Result<Row> {
    let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
    pool.install(|| {
        let mut sim = Simulation::<D>::from_scene(scene)?;
        let n = sim.particles().len();
        let steps = ((work / n as f64).round() as u64).max(3);
        for _ in 0..2 {
            sim.step()?;
        }
        let mut rates = Vec::new();
        for _ in 0..reps {
            let t = Instant::now();
            for _ in 0..steps {
                sim.step()?;
            }
            rates.push((n as f64 * steps as f64) / t.elapsed().as_secs_f64());
        }
        rates.sort_by(f64::total_cmp);
        sim.time_stages(true);
        for _ in 0..steps {
            sim.step()?;
        }
        let st = sim.stage_times().expect("timing on");
        let stages = Stage::ALL.iter().map(|s| (s.name().to_string(), st.share(*s))).collect();
        Ok(Row { dimension: D, points: n, threads, particle_steps_per_second: rates[rates.len() / 2], steps, stages })
    })
}

/// Runs the study.
pub fn run(args: Args) -> anyhow::Result<()> {
    let mut rows = Vec::new();
    println!("| D | points | threads | Mpart-steps/s | {} |", Stage::ALL.map(|s| s.name()).join(" | "));
    println!("|---|---|---|---|{}", "---|".repeat(Stage::ALL.len()));
    for &d in &args.dimensions {
        for &p in &args.points {
            let per_cell = if d == 2 { 8.0 } else { 24.0 };
            let cells = (p / per_cell).powf(1.0 / d as f64).round().max(2.0) as usize;
            let scene = box_scene(d, cells)?;
            for &t in &args.threads {
                let row = match d {
                    2 => measure::<2>(&scene, t, args.work, args.reps)?,
                    _ => measure::<3>(&scene, t, args.work, args.reps)?,
                };
                println!(
                    "| {} | {} | {} | {:.2} | {} |",
                    row.dimension,
                    row.points,
                    row.threads,
                    row.particle_steps_per_second / 1e6,
                    row.stages.iter().map(|s| format!("{:.0} %", s.1 * 100.0)).collect::<Vec<_>>().join(" | ")
                );
                rows.push(row);
            }
        }
    }
    if let Some(p) = &args.report {
        super::write(p, &serde_json::to_string_pretty(&rows)?)?;
    }
    Ok(())
}
