//! The plan's cost estimate against what runs cost (issue 13, hole 5): the
//! planned particle-steps, which the service divides by its measured
//! throughput for `estimated_seconds`, are within 2× of the particle-steps
//! the run takes, for shipped cases with inflow growth, a steady-state end
//! and closed tanks.

use std::sync::atomic::AtomicBool;

use mpflow_solver::{Scene, Silent};

fn case(name: &str, overrides: &[&str]) -> Scene {
    let path = format!("{}/../cases/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    Scene::from_toml_file(std::path::Path::new(&path)).unwrap().with_overrides(overrides).unwrap()
}

#[test]
fn planned_particle_steps_are_within_twice_the_actual() {
    for (name, overrides) in [
        ("free-overfall", &["mesh.cell=0.03", "time.end=2.0"][..]),
        ("free-overfall", &["mesh.cell=0.03", "time.end=0.5"][..]),
        ("uniform-channel", &["mesh.cell=0.01"][..]),
        ("hydraulic-jump", &["mesh.cell=0.02", "time.end=2.0"][..]),
        ("dam-break", &["mesh.cell=0.01"][..]),
        ("hydrostatic-column", &["mesh.cell=0.02"][..]),
    ] {
        let scene = case(name, overrides);
        let plan = mpflow_solver::plan(&scene).unwrap();
        let r = mpflow_solver::run(&scene, &mut Silent, &AtomicBool::new(false)).unwrap();
        let actual = r.particle_steps_per_second * r.wall_seconds;
        let ratio = plan.particle_steps / actual;
        println!(
            "{name} {overrides:?}: planned {:.3e} to t = {:.2} s, ran {actual:.3e} to t = {:.2} s: {ratio:.2}×",
            plan.particle_steps, plan.expected_end, r.end_time
        );
        assert!((0.5..=2.0).contains(&ratio), "{name}: planned {:.3e}, ran {actual:.3e}", plan.particle_steps);
    }
}

#[test]
#[ignore = "prints the plans of the shipped cases, to hold against their full runs (docs/PERFORMANCE.md)"]
fn shipped_plans() {
    for name in ["free-overfall", "uniform-channel", "hydraulic-jump", "dam-break"] {
        let p = mpflow_solver::plan(&case(name, &[])).unwrap();
        println!("{name}: planned {:.4e} particle-steps to t = {:.2} s", p.particle_steps, p.expected_end);
    }
}
