//! `cargo bench --bench throughput`: particle-steps per second of one full
//! step, and the share of the step each stage takes.
//!
//! * **Box**: a water block filling a square (2D) or cube (3D) box, at rest
//!   under gravity, at about 1e4, 1e5 and 1e6 points, on 1 and 2 threads.
//!   The simulation is built once per row; after two warm-up steps each
//!   repetition times a fixed number of steps, and the figure is the median
//!   over the repetitions (wall-clock figures on a shared machine are noisy;
//!   the median of several runs in one process is the robust one). A last
//!   repetition runs with [`Simulation::time_stages`] on for the stage shares.
//! * **Dam break**: the shipped case (about 8.4k points in 2D, 6.6k in 3D) as
//!   whole runs of 400 steps, median of five, as the first benchmark did, so
//!   figures stay comparable across versions.
//!
//! Memory per point is the heap the simulation holds once built (counted by
//! a wrapper around the system allocator), divided by its points.
//!
//! `cargo bench --bench throughput -- --quick` is a smoke check (a few
//! seconds): the small box only, one repetition of a few steps.
//! `-- --no-dam-break` skips the dam break rows.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Instant;

use mpflow_solver::{Scene, Silent, Simulation, Stage};

/// Edge of the box (m).
const SIDE: f64 = 1.0;

/// A water block filling a `SIDE` box split into `cells` cells per side.
fn box_scene(dimension: usize, cells: usize) -> Scene {
    let h = SIDE / cells as f64;
    let text = format!(
        r#"
name = "box"
dimension = {dimension}
gravity = [0.0, -9.81]

[mesh]
cell = {h}
thickness = {SIDE}
boxes = [{{ min = [0.0, 0.0], max = [{SIDE}, {SIDE}] }}]

[material]
density = 1000.0
viscosity = 1.0e-3
bulk_modulus = 2.0e7

[particles]
per_element = 4

[time]
end = 1.0e6

[[water]]
min = [0.0, 0.0]
max = [{SIDE}, {SIDE}]
stress = "hydrostatic"
"#
    );
    Scene::from_toml_str(&text).expect("box scene")
}

/// Cells per side for about `points` points: 8 points per square (2 triangles
/// × 4), 24 per cube (6 tetrahedra × 4).
fn cells_for(dimension: usize, points: f64) -> usize {
    let per_cell = if dimension == 2 { 8.0 } else { 24.0 };
    (points / per_cell).powf(1.0 / dimension as f64).round().max(2.0) as usize
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The system allocator, counting the bytes currently allocated.
struct Counting;

static LIVE_BYTES: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call is forwarded unchanged to the system allocator; the
// counter is only bookkeeping.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        LIVE_BYTES.fetch_add(layout.size(), Ordering::Relaxed);
        System.alloc(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE_BYTES.fetch_sub(layout.size(), Ordering::Relaxed);
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LIVE_BYTES.fetch_add(new_size, Ordering::Relaxed);
        LIVE_BYTES.fetch_sub(layout.size(), Ordering::Relaxed);
        System.realloc(ptr, layout, new_size)
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Heap bytes allocated now.
fn heap_bytes() -> f64 {
    LIVE_BYTES.load(Ordering::Relaxed) as f64
}

/// One timed row of the box benchmark.
struct Row {
    points: usize,
    steps: usize,
    rate: f64,
    bytes_per_point: f64,
    shares: Vec<f64>,
}

fn run_box<const D: usize>(cells: usize, reps: usize, quick: bool) -> Row {
    let scene = box_scene(D, cells);
    let before = heap_bytes();
    let mut sim = Simulation::<D>::from_scene(&scene).expect("box simulation");
    let points = sim.particles().len();
    // About 0.3 s of work per repetition at 3 M particle-steps/s.
    let steps = if quick { 5 } else { (1e6 / points as f64).clamp(3.0, 200.0) as usize };
    let step = |sim: &mut Simulation<D>| sim.step().expect("box step");
    for _ in 0..2 {
        step(&mut sim);
    }
    // After the warm-up steps: scratch buffers that grow on first use are in.
    let bytes_per_point = (heap_bytes() - before) / points as f64;
    let mut rates = Vec::new();
    for _ in 0..reps {
        let t = Instant::now();
        for _ in 0..steps {
            step(&mut sim);
        }
        rates.push((points * steps) as f64 / t.elapsed().as_secs_f64());
    }
    sim.time_stages(true);
    for _ in 0..steps {
        step(&mut sim);
    }
    let times = sim.stage_times().expect("timing is on");
    let shares = Stage::ALL.iter().map(|&s| times.share(s)).collect();
    Row { points, steps, rate: median(rates), bytes_per_point, shares }
}

fn box_rows(quick: bool) {
    let sizes: &[f64] = if quick { &[1e4] } else { &[1e4, 1e5, 1e6] };
    let reps = if quick { 1 } else { 5 };
    println!("water box at rest, one full step, median of {reps} repetitions");
    print!("{:>4} {:>8} {:>8} {:>6} {:>9} {:>7} {:>7}", "dim", "points", "threads", "steps", "Mpst/s", "B/pt", "2t/1t");
    for s in Stage::ALL {
        print!(" {:>8}", &s.name()[..s.name().len().min(8)]);
    }
    println!();
    for dimension in [2, 3] {
        for &size in sizes {
            let cells = cells_for(dimension, size);
            let mut one_thread = 0.0;
            for threads in [1, 2] {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
                let row = pool.install(|| match dimension {
                    2 => run_box::<2>(cells, reps, quick),
                    _ => run_box::<3>(cells, reps, quick),
                });
                if threads == 1 {
                    one_thread = row.rate;
                }
                print!(
                    "{:>4} {:>8} {:>8} {:>6} {:>9.2} {:>7.0} {:>7.2}",
                    dimension,
                    row.points,
                    threads,
                    row.steps,
                    row.rate / 1e6,
                    row.bytes_per_point,
                    row.rate / one_thread
                );
                for s in &row.shares {
                    print!(" {:>7.1}%", 100.0 * s);
                }
                println!();
            }
        }
    }
}

fn dam_break_scene(dimension: usize, steps: u64) -> Scene {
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

fn dam_break_rows() {
    let (reps, steps) = (5, 400);
    println!("dam break, {steps} steps per run, median of {reps} runs");
    println!("{:>4} {:>8} {:>8} {:>12} {:>14}", "dim", "threads", "points", "wall s", "Mpart-steps/s");
    for dimension in [2, 3] {
        for threads in [1, 2] {
            let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build().unwrap();
            let scene = dam_break_scene(dimension, steps);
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
            println!(
                "{:>4} {:>8} {:>8} {:>12.3} {:>14.2}",
                dimension,
                threads,
                points,
                median(walls),
                median(rates) / 1e6
            );
        }
    }
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let dam_break = !quick && !std::env::args().any(|a| a == "--no-dam-break");
    box_rows(quick);
    if dam_break {
        dam_break_rows();
    }
}
