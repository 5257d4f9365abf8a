//! Physical checks of the solver core (issue 2): each can fail.

use std::sync::atomic::AtomicBool;

use mpflow_solver::{Scene, Silent, Simulation, SolverError};

const G: f64 = 9.81;

fn column(dimension: usize, cell: f64, stress: &str, end: f64) -> Scene {
    Scene::from_toml_str(&format!(
        r#"
        name = "column"
        dimension = {dimension}
        [mesh]
        cell = {cell}
        boxes = [{{ min = [0.0, 0.0], max = [0.2, 0.12] }}]
        [time]
        end = {end}
        [[water]]
        min = [0.0, 0.0]
        max = [0.2, 0.1]
        stress = "{stress}"
        [output]
        series = ["bottom_pressure"]
        "#
    ))
    .unwrap()
}

/// Runs to the end and returns the simulation for inspection.
fn run_to_end<const D: usize>(scene: &Scene) -> (Simulation<D>, mpflow_solver::Report) {
    let mut sim = Simulation::<D>::from_scene(scene).unwrap();
    let report = mpflow_solver::run_simulation(scene, &mut sim, &mut Silent, &AtomicBool::new(false)).unwrap();
    (sim, report)
}

/// Worst relative pressure error over points deeper than a quarter of the
/// column, and the largest speed.
///
/// With pressure smoothing on, pressure is constant over an element (P0, the
/// finite element pressure of a linear simplex), so it is compared where it
/// lives: each element's mean point pressure against ρ g (h − ȳ) at the mean
/// height ȳ of its points. With pressure smoothing off every point keeps its
/// own pressure and is compared at its own height.
fn interior_pressure_error<const D: usize>(sim: &Simulation<D>, h: f64, per_element: bool) -> (f64, f64) {
    let rho0 = sim.water().rho0;
    let p = sim.particles();
    let mut groups: std::collections::HashMap<usize, (f64, f64, f64)> = Default::default();
    let mut vmax = 0.0f64;
    for i in 0..p.len() {
        vmax = vmax.max(p.v[i].norm());
        let key = if per_element { sim.mesh().locate(&p.x[i]).unwrap().elem } else { i };
        let g = groups.entry(key).or_default();
        let v = p.volume(i);
        g.0 += v;
        g.1 += v * p.x[i][1];
        g.2 += v * sim.pressure(i);
    }
    let mut worst = 0.0f64;
    for (v, vy, vp) in groups.values() {
        let y = vy / v;
        if h - y < 0.25 * h {
            continue;
        }
        let exact = rho0 * G * (h - y);
        worst = worst.max((vp / v - exact).abs() / exact);
    }
    (worst, vmax)
}

#[test]
fn hydrostatic_column_at_rest_2d() {
    let scene = column(2, 0.01, "hydrostatic", 0.2);
    // Force-pressure smoothing blends piezometric pressures, uniform at rest: it keeps the column still.
    // Without pressure smoothing each point keeps the linear profile (checked per point).
    let variants = [
        ("2D", None, true),
        ("2D, force smoothing 0.5", Some("integration.force_smoothing=0.5"), true),
        ("2D, no pressure smoothing", Some("integration.pressure_smoothing=false"), false),
    ];
    for (label, set, per_element) in variants {
        let scene = match set {
            Some(set) => scene.with_overrides(&[set]).unwrap(),
            None => scene.clone(),
        };
        let (sim, report) = run_to_end::<2>(&scene);
        let (err, vmax) = interior_pressure_error(&sim, 0.1, per_element);
        let of = if per_element { "element" } else { "point" };
        println!("{label}: worst interior {of} pressure error {:.3} %, max speed {vmax:.2e} m/s", err * 100.0);
        assert!(err < 0.01, "{label}: interior pressure off by {:.3} %", err * 100.0);
        assert!(vmax < 1e-3, "{label}: speed {vmax}");
        assert_mass_conserved(&report);
    }
}

#[test]
fn hydrostatic_column_at_rest_3d_matches_2d() {
    let (sim2, r2) = run_to_end::<2>(&column(2, 0.01, "hydrostatic", 0.2));
    let (sim3, r3) = run_to_end::<3>(&column(3, 0.01, "hydrostatic", 0.2));
    let (err, vmax) = interior_pressure_error(&sim3, 0.1, true);
    println!("3D: worst interior element pressure error {:.3} %, max speed {vmax:.2e} m/s", err * 100.0);
    assert!(err < 0.01, "interior pressure off by {:.3} %", err * 100.0);
    assert!(vmax < 1e-3);
    assert_mass_conserved(&r3);
    // Same bottom pressure in 3D (one element thick, slip front and back) as in 2D.
    let p2 = r2.series["bottom_pressure"].last().unwrap()[1];
    let p3 = r3.series["bottom_pressure"].last().unwrap()[1];
    println!("bottom pressure 2D {p2:.3} Pa, 3D {p3:.3} Pa");
    assert!((p3 - p2).abs() / p2 < 0.01);
    let _ = sim2;
}

#[test]
fn released_column_oscillates_about_hydrostatic() {
    let scene = column(2, 0.01, "zero", 0.2);
    let (_, report) = run_to_end::<2>(&scene);
    let s = &report.series["bottom_pressure"];
    let rgh = 1000.0 * G * 0.1;
    // Linear acoustics: the bottom pressure first rises as ρ g c t.
    let c = (2.0e7f64 / 1000.0).sqrt();
    let t_peak = 2.0 * 0.1 / c;
    let early: Vec<_> = s.iter().filter(|p| p[0] > 0.2 * t_peak && p[0] < 0.6 * t_peak).collect();
    for p in &early {
        let linear = 1000.0 * G * c * p[0];
        assert!((p[1] - linear).abs() < 0.25 * linear, "t = {}: {} vs {}", p[0], p[1], linear);
    }
    let half: Vec<f64> = s.iter().filter(|p| p[0] >= 0.1).map(|p| p[1]).collect();
    let mean = half.iter().sum::<f64>() / half.len() as f64;
    let max = half.iter().cloned().fold(f64::MIN, f64::max);
    println!("released: mean bottom pressure over last half {mean:.2} Pa vs {rgh:.2} (max {max:.1})");
    assert!((mean - rgh).abs() / rgh < 0.02, "mean {mean} vs {rgh}");
    assert!(max > 1.05 * rgh, "it does oscillate");
}

fn dam_break(dimension: usize, cell: f64, end: f64) -> Scene {
    Scene::from_toml_str(&format!(
        r#"
        name = "dam-break"
        dimension = {dimension}
        [mesh]
        cell = {cell}
        boxes = [{{ min = [0.0, 0.0], max = [0.4, 0.13] }}]
        [time]
        end = {end}
        [[water]]
        min = [0.0, 0.0]
        max = [0.05715, 0.1143]
        [output]
        series = ["front_x", "mass"]
        series_interval = 0.001
        "#
    ))
    .unwrap()
}

/// Point masses never change and no point is created or removed here: the
/// total differs from the start only by the order of summation.
fn assert_mass_conserved(r: &mpflow_solver::Report) {
    assert_eq!(r.particles.r#final, r.particles.initial);
    assert!((r.mass.r#final - r.mass.initial).abs() <= 1e-12 * r.mass.initial, "{:?}", r.mass);
    assert!(r.mass.balance_error <= 1e-12);
}

fn front_at(report: &mpflow_solver::Report, t: f64) -> f64 {
    let s = &report.series["front_x"];
    let k = s.iter().position(|p| p[0] >= t).unwrap();
    s[k][1]
}

#[test]
fn dam_break_front_stays_behind_ritter_and_3d_matches_2d() {
    let a: f64 = 0.05715;
    let t_of = |big_t: f64| big_t / (2.0 * G / a).sqrt();
    let end = t_of(2.0) + 0.002;
    let (_, r2) = run_to_end::<2>(&dam_break(2, 0.005, end));
    let (_, r3) = run_to_end::<3>(&dam_break(3, 0.005, end));
    for r in [&r2, &r3] {
        for p in &r.series["front_x"] {
            let big_t = p[0] * (2.0 * G / a).sqrt();
            assert!(p[1] <= a * (1.0 + 2.0 * big_t) + 1e-9, "front {} ahead of Ritter at T = {big_t}", p[1]);
        }
        let m = &r.series["mass"];
        assert!(m.iter().all(|p| (p[1] - m[0][1]).abs() <= 1e-12 * m[0][1]), "mass conserved");
        assert_mass_conserved(r);
    }
    let (z2, z3) = (front_at(&r2, t_of(2.0)) / a, front_at(&r3, t_of(2.0)) / a);
    println!("front at T = 2: 2D Z = {z2:.3}, 3D Z = {z3:.3}");
    assert!(z2 > 2.0, "the front moved ({z2})");
    assert!((z3 - z2).abs() / z2 < 0.03);
}

#[test]
fn courant_two_is_caught_as_unstable_and_reports_what_it_measured() {
    // Released from zero stress, so every mode is excited.
    let scene = column(2, 0.01, "zero", 0.05).with_overrides(&["time.courant=2.0"]).unwrap();
    let err = mpflow_solver::run(&scene, &mut Silent, &AtomicBool::new(false)).unwrap_err();
    println!("{err}");
    let SolverError::Unstable { step, time, .. } = err.error else { panic!("{err}") };
    // The report of the failed run: the error, where it stopped, the series up to then.
    let r = err.report.expect("a failed run keeps its report");
    let f = r.failure.as_ref().expect("the report says it failed");
    assert_eq!((f.kind.as_str(), f.step, f.time), ("unstable", step, time));
    assert!(f.error.contains("stability.") && f.error == err.error.to_string(), "{}", f.error);
    assert_eq!((r.steps, r.end_time), (step, time));
    let series = &r.series["bottom_pressure"];
    assert!(series.len() > 1 && series.last().unwrap()[0] <= time, "{} samples", series.len());
    assert!(series.windows(2).all(|w| w[0][0] < w[1][0]));
    let text = serde_json::to_string(&*r).unwrap();
    assert!(text.contains("\"failure\""), "the JSON report names the failure");
}

#[test]
fn cancel_flag_stops_the_run() {
    let scene = column(2, 0.01, "hydrostatic", 0.2);
    let err = mpflow_solver::run(&scene, &mut Silent, &AtomicBool::new(true)).unwrap_err();
    assert!(matches!(err.error, SolverError::Cancelled { .. }));
    assert_eq!(err.report.and_then(|r| r.failure).map(|f| f.kind), Some("cancelled".to_string()));
}

/// The report of a run stopped before it filled its channel (empty surface
/// bins, metrics without samples: NaN, written as JSON null) reads back:
/// the service stores it and serves it as the job's result.
#[test]
fn a_stopped_runs_report_reads_back_from_json() {
    let scene = Scene::from_toml_file(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../cases/free-overfall.toml"
    )))
    .unwrap()
    .with_overrides(&["mesh.cell=0.03"])
    .unwrap();
    let err = mpflow_solver::run(&scene, &mut Silent, &AtomicBool::new(true)).unwrap_err();
    let report = err.report.expect("a report of what was measured");
    let json = serde_json::to_string(&report).unwrap();
    assert!(json.contains("null"), "the case should exercise NaN values");
    let back: mpflow_solver::Report = serde_json::from_str(&json).unwrap();
    assert_eq!(serde_json::to_string(&back).unwrap(), json);
}

/// A block of water thrown up at 2.5 m/s in a closed box hits the ceiling
/// (at about 1.8 m/s, t ≈ 0.07 s) and falls back: separable walls let it
/// go. With the bilateral walls of before, the water that reached the
/// ceiling stays on it.
#[test]
fn water_thrown_at_the_ceiling_falls_back() {
    let throw = |contact: &str| {
        let scene = Scene::from_toml_str(&format!(
            r#"
            name = "throw"
            [mesh]
            cell = 0.01
            boxes = [{{ min = [0.0, 0.0], max = [0.2, 0.2] }}]
            [boundary]
            contact = "{contact}"
            [time]
            end = 0.15
            [[water]]
            min = [0.05, 0.02]
            max = [0.15, 0.06]
            stress = "zero"
            velocity = [0.0, 2.5]
            "#
        ))
        .unwrap();
        let (sim, report) = run_to_end::<2>(&scene);
        let p = sim.particles();
        let near_ceiling = p.x.iter().filter(|x| x[1] > 0.19).count() as f64 / p.len() as f64;
        (near_ceiling, report)
    };
    let (stuck, r) = throw("separable");
    let (glued, _) = throw("bilateral");
    println!("within a cell of the ceiling at 0.15 s: separable {stuck:.3}, bilateral {glued:.3} of the water");
    assert!(r.mass.balance_error < 1e-12);
    assert!(stuck < 0.02, "{:.1} % of the water still on the ceiling", stuck * 100.0);
    assert!(glued > 0.03 && glued > 4.0 * stuck, "the bilateral control should hold water on the ceiling ({glued:.3})");
}

/// Spray leaves through a top face given as an outflow and is counted, the
/// rest falls back: a block between y = 0.02 and 0.06 m thrown up at
/// 1.772 m/s (ballistic rise 0.16 m) in free flight (zero stress) keeps its
/// shape, so its upper half, above y = 0.04 m, crosses the open top at
/// y = 0.2 m and the lower half turns below it. The mass balance closes with
/// the outflow's count.
#[test]
fn spray_leaves_through_an_open_top_and_is_counted() {
    let scene = Scene::from_toml_str(
        r#"
        name = "open-top"
        [mesh]
        cell = 0.01
        boxes = [{ min = [0.0, 0.0], max = [0.2, 0.2] }]
        [time]
        end = 0.3
        [[water]]
        min = [0.05, 0.02]
        max = [0.15, 0.06]
        stress = "zero"
        velocity = [0.0, 1.772]
        [[outflow]]
        face = "top"
        min = [0.0, 0.2]
        max = [0.2, 0.2]
        pressure = "zero"
        "#,
    )
    .unwrap();
    let (sim, r) = run_to_end::<2>(&scene);
    let out = r.mass.outflow / r.mass.initial;
    let p = sim.particles();
    let falling = p.v.iter().filter(|v| v[1] < 0.0).count() as f64 / p.len().max(1) as f64;
    println!(
        "left through the top: {:.1} % of the water; {} points remain, {:.0} % falling",
        out * 100.0,
        p.len(),
        falling * 100.0
    );
    assert!((out - 0.5).abs() < 0.05, "{:.1} % left, half expected", out * 100.0);
    assert!(falling > 0.95, "the rest falls back");
    assert!(r.mass.balance_error < 1e-12, "{}", r.mass.balance_error);
}

/// A droplet far from any wall, a few points in one cell: detached, it
/// moves with its own velocity under gravity alone, and its density says no
/// pressure.
#[test]
fn a_lone_droplet_flies_ballistically() {
    let scene = Scene::from_toml_str(
        r#"
        name = "droplet"
        [mesh]
        cell = 0.01
        boxes = [{ min = [0.0, 0.0], max = [0.4, 0.4] }]
        [time]
        end = 0.1
        [[water]]
        min = [0.101, 0.201]
        max = [0.103, 0.203]
        stress = "zero"
        velocity = [1.0, 0.5]
        "#,
    )
    .unwrap();
    let mut sim = Simulation::<2>::from_scene(&scene).unwrap();
    let centroid = |sim: &Simulation<2>| {
        let p = sim.particles();
        p.x.iter().fold(nalgebra::Vector2::zeros(), |s, x| s + x) / p.len() as f64
    };
    let c0 = centroid(&sim);
    mpflow_solver::run_simulation(&scene, &mut sim, &mut Silent, &AtomicBool::new(false)).unwrap();
    let (t, c) = (sim.time(), centroid(&sim));
    let want = c0 + nalgebra::Vector2::new(1.0 * t, 0.5 * t - 0.5 * G * t * t);
    let dt = sim.last_dt().0;
    println!("droplet after {t} s: {c:?}, ballistic {want:?}, {} points", sim.particles().len());
    // Symplectic Euler lags the parabola by g t dt / 2.
    assert!((c - want).norm() < G * t * dt, "off the parabola by {:e} m", (c - want).norm());
    assert!(sim.particles().density.iter().all(|&r| r == 1000.0), "a droplet carries no pressure");
}

/// The shipped dam break run to 2 s: several impacts on both walls and the
/// sloshing after them, spray included. It must not stop, must keep its mass,
/// and must not gain energy: a closed box with frictionless walls only loses
/// it (to viscosity, to impacts). Two minutes on two cores: run with
/// `cargo test --release -p mpflow-solver --test physics -- --ignored`.
#[test]
#[ignore]
fn dam_break_sloshes_to_two_seconds() {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../cases/dam-break.toml")).unwrap();
    let scene = Scene::from_toml_str(&text).unwrap().with_overrides(&["time.end=2.0"]).unwrap();
    let report = mpflow_solver::run(&scene, &mut Silent, &AtomicBool::new(false)).expect("the dam break runs to 2 s");
    let e = &report.series["energy"];
    let (e0, e_end) = (e[0][1], e.last().unwrap()[1]);
    let peak_after_impact = e.iter().filter(|s| s[0] > 0.3).map(|s| s[1]).fold(0.0, f64::max);
    println!("energy {e0:.3} J at 0, {e_end:.3} J at 2 s, at most {peak_after_impact:.3} J after 0.3 s");
    assert!(report.mass.balance_error < 1e-12);
    assert!(peak_after_impact < e0, "energy grew: {peak_after_impact} J against {e0} J at the start");
    assert!(e_end < 0.8 * e0, "the sloshing should have lost energy: {e_end} of {e0} J");
}

/// The dam break of issue 11 in a tank 4a long (a = 0.05715 m, column 2a
/// high, cell a/20, a closed box 12a high), run to T = t √(2g/a) = 10: the
/// surge reaches the far wall at T ≈ 3, runs up it far above the column's
/// height, falls back and runs back along the bed. The run must not stop
/// and must keep its mass; before the impact its front must be the front
/// of the same column in a long tank (within 1 %: the far wall is not felt
/// before the water reaches it, and the separable walls and the spray rule
/// of issue 11 do not change it). Front and run-up ignore spray, as the
/// `front_x` metric does.
#[test]
fn dam_break_in_a_short_tank_runs_up_the_far_wall_and_falls_back() {
    let a: f64 = 0.05715;
    let rate = (2.0 * G / a).sqrt();
    let cell = a / 20.0;
    // Every ΔT = 0.1: (T, front / a, run-up / a), run-up being the highest
    // point of the water body within one cell of the far wall, x = `length`;
    // `keys` are further scene keys.
    let run = |length: f64, end: f64, keys: &str| {
        let scene = Scene::from_toml_str(&format!(
            r#"
            name = "tank"
            {keys}
            [mesh]
            cell = {cell}
            boxes = [{{ min = [0.0, 0.0], max = [{length}, {height}] }}]
            [time]
            end = {end}
            [[water]]
            min = [0.0, 0.0]
            max = [{a}, {h}]
            "#,
            height = 12.0 * a,
            h = 2.0 * a,
        ))
        .unwrap();
        let mut sim = Simulation::<2>::from_scene(&scene).unwrap();
        let mut samples = Vec::new();
        let mut next = 0.0;
        while sim.time() < end {
            sim.step().unwrap_or_else(|e| panic!("the dam break in a tank {:.1} a long stopped: {e}", length / a));
            if sim.time() >= next {
                let detached = sim.detached_points();
                let p = sim.particles();
                let bulk = || (0..p.len()).filter(|&i| !detached[i]);
                let front = bulk().map(|i| p.x[i][0]).fold(0.0, f64::max);
                let runup = bulk().filter(|&i| p.x[i][0] > length - cell).map(|i| p.x[i][1]).fold(0.0, f64::max);
                samples.push((sim.time() * rate, front / a, runup / a));
                next += 0.1 / rate;
            }
        }
        assert_eq!(sim.particles().len(), sim.initial_points());
        assert!(sim.mass_balance_error() < 1e-12, "mass error {:e}", sim.mass_balance_error());
        samples
    };
    let short = run(4.0 * a, 10.0 / rate, "");
    // The control: a long tank with the walls and the water of before issue
    // 11 (bilateral walls, no spray rule).
    let long = run(8.0 * a, 3.0 / rate, "[boundary]\ncontact = \"bilateral\"\n[material]\ndetached_fill = 0.0");
    let history: Vec<String> = short.iter().step_by(5).map(|s| format!("{:.1}:{:.2}", s.0, s.2)).collect();
    println!("run-up (T: height / a): {}", history.join(" "));
    let first = short.iter().find(|s| s.2 > 0.0).map(|s| s.0).unwrap();
    let peak = short.iter().cloned().fold((0.0, 0.0, 0.0), |m, s| if s.2 > m.2 { s } else { m });
    let last = short.last().unwrap();
    println!(
        "short tank: water at the far wall from T = {first:.2}, run-up {:.2} a at T = {:.2}, {:.2} a at T = {:.2}",
        peak.2, peak.0, last.2, last.0
    );
    assert!(first > 1.5 && first < 3.5, "the surge should reach the far wall at T ≈ 3, not {first:.2}");
    assert!(peak.2 > 2.0, "the splash should rise above the column's height 2a, not {:.2} a", peak.2);
    assert!(last.2 < 0.5 * peak.2, "by T = 10 the splash should have fallen back ({:.2} a of {:.2} a)", last.2, peak.2);
    let mut worst = 0.0f64;
    for (s, l) in short.iter().zip(&long).filter(|(s, _)| s.0 < first - 0.2) {
        worst = worst.max((s.1 - l.1).abs() / l.1);
    }
    println!(
        "front before the impact (T < {:.2}): largest difference from the long tank with bilateral walls {:.3} %",
        first - 0.2,
        worst * 100.0
    );
    assert!(worst < 0.01, "the far wall moved the front before the impact by {:.2} %", worst * 100.0);
}

/// A column whose edge falls a hair past a grid line (cell 0.0024333 m, edge
/// at 0.146 m: 0.0008 cells past the 60th line) is snapped onto the line,
/// not seeded with a sliver of near-zero-volume points, says so, and runs.
#[test]
fn water_bodies_are_snapped_so_that_no_sliver_is_seeded() {
    let scene = Scene::from_toml_str(
        r#"
        name = "sliver"
        [mesh]
        cell = 0.0024333
        boxes = [{ min = [0.0, 0.0], max = [0.584, 0.35] }]
        [particles]
        per_element = 4
        [time]
        end = 0.01
        [[water]]
        min = [0.0, 0.0]
        max = [0.146, 0.292]
        [output]
        series = ["front_x"]
        "#,
    )
    .unwrap();
    let mut sim = Simulation::<2>::from_scene(&scene).unwrap();
    let p = sim.particles();
    let full = 0.0024333f64.powi(2) / 2.0 / 4.0;
    let smallest = (0..p.len()).map(|i| p.volume(i)).fold(f64::INFINITY, f64::min);
    assert!(smallest > 0.5 * full, "a point of {:.2e} of a full point's volume was seeded", smallest / full);
    let report = mpflow_solver::run_simulation(&scene, &mut sim, &mut Silent, &AtomicBool::new(false)).unwrap();
    let moved: Vec<_> = report.snapped.iter().map(|s| s.0.as_str()).filter(|f| f.starts_with("water")).collect();
    assert_eq!(moved, ["water[0].max[0]", "water[0].max[1]"], "{:?}", report.snapped);
    let front = report.series["front_x"].last().unwrap()[1];
    assert!(front < 0.146 * 1.1, "the front jumped to {front} m in 0.01 s");
}

/// One stray droplet on the floor far ahead of a column: the front, the
/// section depth and the surface profile are those of the column.
#[test]
fn a_stray_droplet_moves_no_metric() {
    let text = |droplet: bool| {
        format!(
            r#"
            name = "stray"
            [mesh]
            cell = 0.005
            boxes = [{{ min = [0.0, 0.0], max = [0.4, 0.15] }}]
            [time]
            end = 0.002
            [[water]]
            min = [0.0, 0.0]
            max = [0.05, 0.1]
            {}
            [[sections]]
            name = "S"
            x = 0.3
            [output]
            series = ["front_x"]
            surface_profile = true
            [[metrics]]
            name = "front_x"
            [[metrics]]
            name = "brink_depth"
            section = "S"
            "#,
            if droplet { "[[water]]\nmin = [0.3, 0.0005]\nmax = [0.301, 0.0015]" } else { "" }
        )
    };
    let run = |droplet| {
        let scene = Scene::from_toml_str(&text(droplet)).unwrap();
        mpflow_solver::run(&scene, &mut Silent, &AtomicBool::new(false)).unwrap()
    };
    let (clean, stray) = (run(false), run(true));
    assert_eq!(stray.particles.initial, clean.particles.initial + 8, "the droplet is there");
    let front = |r: &mpflow_solver::Report| r.metrics[0].value;
    assert!(
        (front(&stray) - front(&clean)).abs() < 1e-9,
        "front {} with the droplet, {} without",
        front(&stray),
        front(&clean)
    );
    assert!(front(&stray) < 0.06);
    assert_eq!(stray.metrics[1].value, 0.0, "no water body at the section");
    assert!(stray.surface.iter().all(|s| s[0] < 0.1), "the droplet is not the free surface");
}

/// Water at rest fills the space its points' volumes claim: `packing` over
/// the interior cells reads 1. The surface lies mid-cell (9.5 cells deep),
/// so counting the surface row, or the cells along the walls, would read
/// below 1; the metric leaves them out.
#[test]
fn still_water_packs_its_points_at_their_volume() {
    let scene = Scene::from_toml_str(
        r#"
        name = "packing-at-rest"
        dimension = 2
        [mesh]
        cell = 0.01
        boxes = [{ min = [0.0, 0.0], max = [0.2, 0.12] }]
        [time]
        end = 0.2
        [[water]]
        min = [0.0, 0.0]
        max = [0.2, 0.095]
        stress = "hydrostatic"
        [[metrics]]
        name = "packing"
        from = 0.0
        to = 0.2
        "#,
    )
    .unwrap();
    let (_, r) = run_to_end::<2>(&scene);
    let m = r.metrics.iter().find(|m| m.name == "packing").unwrap();
    assert_eq!(m.reference, Some(1.0));
    assert!((m.value - 1.0).abs() < 1e-3, "packing {}", m.value);
    // Run in 3D, one cell through (the quasi-2D set-up): no cell has water
    // on both sides across the thickness, and the block is the cell's layer.
    let (_, r) = run_to_end::<3>(&scene.with_overrides(&["dimension=3"]).unwrap());
    let m = r.metrics.iter().find(|m| m.name == "packing").unwrap();
    assert!((m.value - 1.0).abs() < 1e-3, "packing in 3D {}", m.value);
}
