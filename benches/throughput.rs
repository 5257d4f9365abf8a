//! `cargo bench`: particle-steps per second of the dam break, 2D and 3D, at 1
//! and 2 threads. Each figure is the median of five runs of a fixed number of
//! steps in one process. Whole runs take seconds, so plain timing with a
//! median is enough; a statistics crate would add nothing here.
//!
//! `cargo bench -- --quick` runs one repetition of fewer steps (a smoke check).

use std::sync::atomic::AtomicBool;
use std::time::Instant;

use mpflow_solver::{Scene, Silent};

fn scene(dimension: usize, steps: u64) -> Scene {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/cases/dam-break.toml")).unwrap();
    Scene::from_toml_str(&text)
        .unwrap()
        .with_overrides(&[
            format!("dimension={dimension}"),
            format!("time.max_steps={steps}"),
            "output.series=[]".to_string(),
            if dimension == 3 { "mesh.cell=0.005".into() } else { "mesh.cell=0.0025".into() },
        ])
        .unwrap()
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let (reps, steps) = if quick { (1, 50) } else { (5, 400) };
    println!("dam break, {steps} steps per run, median of {reps} runs");
    println!("{:>4} {:>8} {:>8} {:>12} {:>14}", "dim", "threads", "points", "wall s", "Mpart-steps/s");
    for dimension in [2, 3] {
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let scene = scene(dimension, steps);
            let mut rates = Vec::new();
            let mut walls = Vec::new();
            let mut points = 0;
            for _ in 0..reps {
                let t = Instant::now();
                let r = pool.install(|| mpflow_solver::run(&scene, &mut Silent, &AtomicBool::new(false))).unwrap();
                walls.push(t.elapsed().as_secs_f64());
                rates.push(r.particle_steps_per_second);
                points = r.particles.initial;
            }
            rates.sort_by(f64::total_cmp);
            walls.sort_by(f64::total_cmp);
            println!(
                "{:>4} {:>8} {:>8} {:>12.3} {:>14.2}",
                dimension,
                threads,
                points,
                walls[reps / 2],
                rates[reps / 2] / 1e6
            );
        }
    }
}
