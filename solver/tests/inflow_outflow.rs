//! Inflow and outflow boundaries, sections and the paper's two cases (issue 3).
//!
//! The default run has short, coarse variants with real assertions; the full
//! validation runs are `#[ignore]`d (`cargo test --release -- --ignored`) and
//! documented in docs/VALIDATION.md.

use std::sync::atomic::AtomicBool;

use mpflow_solver::{Report, Scene, Silent, Simulation};

const G: f64 = 9.81;

fn case(name: &str, overrides: &[&str]) -> Scene {
    let path = format!("{}/../cases/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    Scene::from_toml_str(&std::fs::read_to_string(path).unwrap()).unwrap().with_overrides(overrides).unwrap()
}

fn run(scene: &Scene) -> Report {
    mpflow_solver::run(scene, &mut Silent, &AtomicBool::new(false)).unwrap()
}

fn metric(r: &Report, name: &str) -> (f64, f64) {
    let m = r.metrics.iter().find(|m| m.name == name).unwrap_or_else(|| panic!("no metric {name}"));
    (m.value, m.relative_error.unwrap_or(m.value.abs()))
}

#[test]
fn uniform_channel_coarse_reaches_uniform_flow() {
    let r = run(&case("uniform-channel", &["mesh.cell=0.01"]));
    // The shipped case runs to steady state, well before its time.end.
    let at = r.steady_at.expect("steady");
    println!("steady at {at:.3} s");
    assert!(at < 2.0 && r.end_time == at);
    for (name, tol) in [("depth", 0.02), ("mean_velocity", 0.02), ("bed_pressure", 0.03), ("outflow_rate", 0.02)] {
        let (v, e) = metric(&r, name);
        println!("{name} = {v:.5} (error {:.2} %)", e * 100.0);
        assert!(e < tol, "{name} = {v} off by {:.2} %", e * 100.0);
    }
    assert!(r.mass.balance_error < 1e-9, "mass balance {}", r.mass.balance_error);
    assert!(r.mass.outflow > 0.5 * r.mass.inflow, "water leaves the channel");
    assert!(r.features.iter().any(|f| f == "inflow") && r.features.iter().any(|f| f == "outflow_pressure"));
}

#[test]
fn inflow_rate_is_exact_and_follows_a_hydrograph() {
    // Steady: 1.0 m/s over 0.12 m for 0.3 s (the channel has not filled yet).
    let r = run(&case("uniform-channel", &["mesh.cell=0.01", "time.end=0.3", "metrics=[]", "sections=[]"]));
    let batch = 0.12 * 0.01 * 1000.0; // one cell column of the opening, kg per metre
    let expected = 1000.0 * 1.0 * 0.12 * 0.3;
    println!("inflow mass {:.4} kg/m, ρ v h t = {expected:.4}", r.mass.inflow);
    assert!((r.mass.inflow - expected).abs() <= 1.001 * batch, "{} vs {expected}", r.mass.inflow);
    // A hydrograph 0.5 → 1.5 m/s over 0.3 s: ∫v dt = 0.3 m of travel.
    let r = run(&case(
        "uniform-channel",
        &[
            "mesh.cell=0.01",
            "time.end=0.3",
            "metrics=[]",
            "sections=[]",
            "inflow.0.hydrograph=[[0.0, 0.5], [0.3, 1.5]]",
        ],
    ));
    let expected = 1000.0 * 0.12 * 0.3;
    println!("hydrograph inflow mass {:.4} kg/m, ρ h ∫v dt = {expected:.4}", r.mass.inflow);
    assert!((r.mass.inflow - expected).abs() <= 1.001 * batch, "{} vs {expected}", r.mass.inflow);
    assert!(r.mass.balance_error < 1e-9);
}

#[test]
fn scene_without_inflow_has_no_inflow_feature() {
    let r = run(&case("dam-break", &["mesh.cell=0.01", "time.end=0.01"]));
    assert!(!r.features.iter().any(|f| f == "inflow" || f == "outflow" || f == "sections"), "{:?}", r.features);
    assert!(r.sections.is_empty());
}

/// Checks of the brink section from the last A-A sample: zero pressure at the
/// free surface, positive inside, speeds under the Bernoulli bound.
fn check_brink(r: &Report) {
    let yc = 0.15;
    let gamma = 1000.0 * G;
    let a = r.sections.iter().rev().find(|s| s.name == "A-A").expect("A-A sampled");
    assert!(a.points.len() >= 5, "A-A slab holds {} points", a.points.len());
    let top = a.top;
    let near_surface: Vec<_> = a.points.iter().filter(|p| p[0] > top - 0.2 * yc).collect();
    let inside: Vec<_> = a.points.iter().filter(|p| p[0] < top - 0.3 * yc).collect();
    let p_surface = near_surface.iter().map(|p| p[1]).sum::<f64>() / near_surface.len() as f64;
    let p_inside = inside.iter().map(|p| p[1]).sum::<f64>() / inside.len().max(1) as f64;
    println!("A-A: p near surface {:.3} γy_c, inside {:.3} γy_c", p_surface / (gamma * yc), p_inside / (gamma * yc));
    assert!(p_surface.abs() < 0.05 * gamma * yc, "surface pressure {p_surface}");
    assert!(p_inside > 0.0, "interior pressure {p_inside}");
    let vc = (G * yc).sqrt();
    let mut worst: f64 = 0.0;
    for p in &a.points {
        let bound = (3.0 - 2.0 * (p[0] / yc).clamp(0.0, 1.5)).sqrt();
        worst = worst.max(p[2].hypot(p[3]) / vc / bound);
    }
    println!("A-A: largest speed / Bernoulli bound = {worst:.3}");
    assert!(worst < 1.05, "speed exceeds the bound by {:.1} %", (worst - 1.0) * 100.0);
}

#[test]
fn free_overfall_coarse() {
    // The paper's protocol: read at t = 2 s.
    let r = run(&case("free-overfall", &["mesh.cell=0.03", "time.end=2.0"]));
    let (yb, e) = metric(&r, "brink_depth");
    let (res, _) = metric(&r, "momentum_residual");
    println!("cell 0.03: brink depth {yb:.5} m (error {:.2} %), momentum residual {res:.4}", e * 100.0);
    assert!(e < 0.04, "brink depth {yb} off by {:.2} %", e * 100.0);
    assert!(r.mass.balance_error < 1e-9);
    assert!(res.abs() < 0.15, "momentum residual {res}");
    check_brink(&r);
}

#[test]
#[ignore = "full validation run (about 1 min at 2 threads); see docs/VALIDATION.md"]
fn free_overfall_cell_001_within_2_percent_at_two_seconds() {
    let r = run(&case("free-overfall", &["time.end=2.0"]));
    let (yb, e) = metric(&r, "brink_depth");
    println!("cell 0.01, t = 2 s: brink depth {yb:.5} m (error {:.2} %), wall {:.1} s", e * 100.0, r.wall_seconds);
    assert!(e < 0.02, "brink depth {yb} off by {:.2} %", e * 100.0);
    check_brink(&r);
}

/// The shipped case as it runs: to steady state. Measured +2.3 % at this
/// cell (docs/VALIDATION.md): above the 2 % of the paper's protocol at
/// t = 2 s, which reads the brink while the outflow still lags the inflow.
#[test]
#[ignore = "full validation run (about 2 min at 2 threads); see docs/VALIDATION.md"]
fn free_overfall_cell_001_at_steady_state() {
    let r = run(&case("free-overfall", &[]));
    let at = r.steady_at.expect("steady before time.end");
    let (yb, e) = metric(&r, "brink_depth");
    println!("cell 0.01, steady at {at:.2} s: brink depth {yb:.5} m (error {:.2} %)", e * 100.0);
    assert!((r.steady.as_ref().unwrap().outflow_ratio.unwrap() - 1.0).abs() <= 0.005);
    assert!(e < 0.025, "brink depth {yb} off by {:.2} %", e * 100.0);
    check_brink(&r);
}

#[test]
#[ignore = "full validation run; see docs/VALIDATION.md"]
fn free_overfall_3d_matches_2d_at_cell_002() {
    let r2 = run(&case("free-overfall", &["mesh.cell=0.02", "time.end=2.0"]));
    let r3 = run(&case("free-overfall", &["mesh.cell=0.02", "dimension=3", "time.end=2.0"]));
    let (y2, _) = metric(&r2, "brink_depth");
    let (y3, _) = metric(&r3, "brink_depth");
    println!("cell 0.02: 2D {y2:.5} m, 3D {y3:.5} m ({:.2} %)", (y3 - y2).abs() / y2 * 100.0);
    assert!((y3 - y2).abs() / y2 < 0.02);
}

#[test]
fn section_profiles_are_sampled_when_asked() {
    let scene = case("free-overfall", &["mesh.cell=0.03", "time.end=0.6", "metrics=[]"]);
    let mut sim = Simulation::<2>::from_scene(&scene).unwrap();
    let r = mpflow_solver::run_simulation(&scene, &mut sim, &mut Silent, &AtomicBool::new(false)).unwrap();
    let names: Vec<_> = r.sections.iter().map(|s| (s.name.as_str(), s.t)).collect();
    assert_eq!(names, vec![("A-A", 0.5), ("B-B", 0.5)]);
    let a = &r.sections[0];
    let nd = a.nondimensional.as_ref().expect("y_c given");
    assert_eq!(nd.points.len(), a.points.len());
    assert!((nd.depth - a.depth / 0.15).abs() < 1e-12);
    assert_eq!(a.bins.iter().map(|b| b.count).sum::<usize>(), a.points.len());
}

/// `time.steady` ends a run once the outflow matches the inflow and the
/// windowed metrics stop drifting, and says when; a run that cannot get
/// there in time ends at `time.end` and says it was not steady.
#[test]
fn a_run_can_end_at_steady_state() {
    let scene = case(
        "free-overfall",
        // The channel surges with a period of about 1.5 s: the window spans one.
        &[
            "mesh.cell=0.03",
            "particles.per_element=4",
            "time.end=10.0",
            "time.steady={ window = 1.5, tolerance = 0.01 }",
        ],
    );
    let r = run(&scene);
    let st = r.steady.as_ref().expect("judged");
    let at = r.steady_at.expect("the coarse overfall gets steady well before 10 s");
    assert_eq!((at, r.end_time), (at, at), "the run ends when steady");
    let ratio = st.outflow_ratio.unwrap();
    assert!((ratio - 1.0).abs() <= 0.01, "outflow / inflow {ratio}");
    assert!(!st.drifts.is_empty() && st.drifts.iter().all(|d| d.1 <= 0.01), "{:?}", st.drifts);
    let brink = r.metrics.iter().find(|m| m.name == "brink_depth").unwrap();
    assert!(brink.samples.unwrap() >= 20 && brink.slope.is_some(), "{brink:?}");
    // Not enough time to get there: the report says so.
    let short = run(&case("free-overfall", &["mesh.cell=0.03", "time.end=0.8", "time.steady={ window = 0.5 }"]));
    assert_eq!(short.steady_at, None);
    assert!((short.end_time - 0.8).abs() < 1e-9);
}

/// A hydraulic jump at F1 = 2 (y1 = 0.04 m, Bélanger's y2 = 0.0949 m
/// downstream), coarse (y1 two cells) and short: the supercritical stream
/// and the subcritical one stay apart by a jump that holds its place (its
/// drift judged over the last 2 s of 4 s: before about 2 s the roller is
/// still forming and its toe moving upstream; over the last second alone
/// the toe's oscillation reads up to 0.07 m/s), the
/// sequent depth is Bélanger's, and spray thrown against the open top does
/// not stop the run. The full runs (cell 0.01 m, 10 s, F1 = 2, 3, 4) are in
/// docs/VALIDATION.md.
#[test]
fn a_hydraulic_jump_keeps_its_place_and_sequent_depth() {
    let r = run(&case("hydraulic-jump", &["mesh.cell=0.02", "time.end=4.0", "metrics.2.window=2.0"]));
    let toe = r.metrics.iter().find(|m| m.name == "jump_toe").unwrap();
    let y2 = r.metrics.iter().filter(|m| m.name == "depth").nth(1).unwrap();
    println!(
        "cell 0.02, t = 4 s: toe {:.3} m (drift {:+.3} m/s), y2 {:.5} m ({:+.2} %)",
        toe.value,
        toe.slope.unwrap_or(f64::NAN),
        y2.value,
        (y2.value / 0.094891 - 1.0) * 100.0
    );
    assert!(r.failure.is_none() && (r.end_time - 4.0).abs() < 1e-9);
    assert!(toe.value > 0.6 && toe.value < 1.8, "the jump left its place (formed at 1.2 m): toe at {}", toe.value);
    assert!(toe.slope.is_some_and(|v| v.abs() < 0.05), "toe drifts at {:?} m/s", toe.slope);
    assert!(y2.relative_error.unwrap() < 0.05, "sequent depth {} vs 0.0949", y2.value);
    assert!(r.mass.balance_error < 1e-9);
}

/// Still water against a hydrostatic outflow at its own level stays still:
/// the prescribed pressure balances the water's own, node by node, so
/// nothing drains and no wave starts at the outlet. (With the traction
/// integrated along the face from the nodes' own depths, as before, the 2D
/// channel lost 0.45 % of its water in 2 s and the level next to the outlet
/// swung by 4 mm.)
#[test]
fn still_water_at_a_hydrostatic_outflow_stays_still() {
    for dimension in [2, 3] {
        let toml = format!(
            r#"
            name = "still-outlet"
            dimension = {dimension}
            gravity = [0.0, -9.81]
            [mesh]
            cell = 0.02
            boxes = [{{ min = [0.0, 0.0], max = [2.0, 0.2] }}]
            [time]
            end = 2.0
            [[water]]
            min = [0.0, 0.0]
            max = [2.0, 0.1]
            [[outflow]]
            face = "right"
            min = [2.0, 0.0]
            max = [2.0, 0.2]
            pressure = "hydrostatic"
            level = 0.1
            [output]
            series = ["section_depth"]
            series_interval = 0.05
            [[sections]]
            name = "outlet"
            x = 1.95
            "#
        );
        let r = run(&Scene::from_toml_str(&toml).unwrap());
        let drained = r.mass.outflow / r.mass.initial;
        let level = r.series["section_depth.outlet"].iter().map(|p| (p[1] - 0.1).abs()).fold(0.0, f64::max);
        println!(
            "{dimension}D: drained {:.4} % of the water, level next to the outlet within {:.3} mm",
            drained * 100.0,
            level * 1e3
        );
        assert!(r.failure.is_none() && r.mass.balance_error < 1e-9);
        assert!(drained < 1e-4, "{dimension}D: the outlet drained {:.3} % of still water", drained * 100.0);
        assert!(level < 0.2e-3, "{dimension}D: the level next to the outlet moved by {:.3} mm", level * 1e3);
    }
}

/// A long wave (a 1 s velocity pulse at the far end, 4 kg of water per metre
/// of width) runs through still water 0.1 m deep and out through a
/// hydrostatic outflow at the still level. A fixed level reflects it as a
/// trough (shallow-water theory: reflection coefficient −1), so by the time
/// the wave has passed the outlet has let out about twice the pulse's water.
/// The absorbing level (the still water's mean velocity, 0, given) rides the
/// wave; ideally it lets out the pulse and no more. Measured (cell 0.02 m,
/// 6 s): fixed 2.78 pulses, absorbing 1.50; the rest is the noise the point
/// removal sends back while a wave leaves (docs/VALIDATION.md, "Absorbing
/// outflow").
#[test]
fn an_absorbing_outflow_lets_a_long_wave_leave() {
    let scene = |pressure: &str, extra: &str| {
        let toml = format!(
            r#"
            name = "pulse-out"
            dimension = 2
            gravity = [0.0, -9.81]
            [mesh]
            cell = 0.02
            boxes = [{{ min = [0.0, 0.0], max = [4.0, 0.2] }}]
            [time]
            end = 6.0
            [[water]]
            min = [0.0, 0.0]
            max = [4.0, 0.1]
            [[inflow]]
            face = "left"
            min = [0.0, 0.0]
            max = [0.0, 0.1]
            hydrograph = [[0.0, 0.0], [0.5, 0.1], [1.0, 0.0], [100.0, 0.0]]
            [[outflow]]
            face = "right"
            min = [4.0, 0.0]
            max = [4.0, 0.2]
            pressure = "{pressure}"
            level = 0.1
            {extra}
            "#
        );
        Scene::from_toml_str(&toml).unwrap()
    };
    // √(g h) ≈ 1 m/s: the wave reaches the outlet at about 4 s and has
    // passed it by 6 s.
    let out_per_pulse = |r: &Report| r.mass.outflow / r.mass.inflow;
    let fixed = run(&scene("hydrostatic", ""));
    let absorbing = run(&scene("hydrostatic_absorbing", "mean_velocity = 0.0"));
    for r in [&fixed, &absorbing] {
        assert!(r.failure.is_none() && r.mass.balance_error < 1e-9);
        assert!((r.mass.inflow - 4.0).abs() < 0.1, "the pulse carries {} kg", r.mass.inflow);
    }
    let (f, a) = (out_per_pulse(&fixed), out_per_pulse(&absorbing));
    println!("water let out per water of the pulse by 6 s: fixed level {f:.3}, absorbing {a:.3}");
    assert!(f > 1.8, "the fixed level should reflect the wave as a trough: {f}");
    assert!(a > 0.9 && a < 1.7 && a < 0.6 * f, "the absorbing outflow let out {a} pulses (fixed level: {f})");
}
