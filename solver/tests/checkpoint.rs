//! Checkpoints (issue 13): a run stopped at a checkpoint and resumed in a
//! fresh simulation ends bit for bit as the run that never stopped, at the
//! same thread count: every number of the report (metrics with their
//! windows, series, sections, the steady-state judgement) and every
//! point's position, velocity, mass and density. A checkpoint of another
//! scene is refused.

use std::sync::atomic::AtomicBool;
use std::time::Duration;

use mpflow_solver::run::checkpoint;
use mpflow_solver::{
    CheckpointError, Checkpointing, Observer, Report, Scene, SectionSample, Silent, Simulation, SolverError,
};

fn case(name: &str, overrides: &[&str]) -> Scene {
    let path = format!("{}/../cases/{name}.toml", env!("CARGO_MANIFEST_DIR"));
    Scene::from_toml_str(&std::fs::read_to_string(path).unwrap()).unwrap().with_overrides(overrides).unwrap()
}

/// The report as JSON without what depends on the wall clock or on the
/// resume itself; JSON writes every `f64` exactly, so equal text is equal bits.
fn comparable(r: &Report) -> String {
    let mut r = r.clone();
    r.wall_seconds = 0.0;
    r.particle_steps_per_second = 0.0;
    r.resumed_from = None;
    serde_json::to_string_pretty(&r).unwrap()
}

/// An observer that keeps the section samples it is handed.
#[derive(Default)]
struct Sections(Vec<SectionSample>);

impl Observer for Sections {
    fn section(&mut self, s: &SectionSample) {
        self.0.push(s.clone());
    }
}

/// Runs `scene` from `resume` (or t = 0) with a checkpoint after every step;
/// returns the report, the checkpoint after step `keep` (if reached), the
/// last one and the section samples the observer was handed.
fn run_keeping(
    scene: &Scene,
    resume: Option<&[u8]>,
    keep: u64,
) -> (Report, Option<Vec<u8>>, Vec<u8>, Vec<SectionSample>) {
    let (mut kept, mut last, mut step) =
        (None, Vec::new(), resume.map_or(0, |b| checkpoint::inspect(scene, b).unwrap().step));
    let mut sink = |bytes: Vec<u8>| {
        step += 1;
        if step == keep {
            kept = Some(bytes.clone());
        }
        last = bytes;
    };
    let every = Checkpointing { every: Duration::ZERO, sink: &mut sink };
    let mut seen = Sections::default();
    let report =
        mpflow_solver::run_with_checkpoints(scene, &mut seen, &AtomicBool::new(false), resume, Some(every)).unwrap();
    (report, kept, last, seen.0)
}

/// Every point of two simulations, compared on the bits.
fn same_points<const D: usize>(a: &Simulation<D>, b: &Simulation<D>) {
    let (pa, pb) = (a.particles(), b.particles());
    assert_eq!(pa.len(), pb.len());
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    let flat =
        |v: &[nalgebra::SVector<f64, D>]| v.iter().flat_map(|x| x.iter().map(|c| c.to_bits())).collect::<Vec<_>>();
    assert!(flat(&pa.x) == flat(&pb.x), "positions differ");
    assert!(flat(&pa.v) == flat(&pb.v), "velocities differ");
    assert!(bits(&pa.mass) == bits(&pb.mass), "masses differ");
    assert!(bits(&pa.density) == bits(&pb.density), "densities differ");
    assert_eq!((a.time().to_bits(), a.steps()), (b.time().to_bits(), b.steps()));
}

/// Stops `scene` at each fraction of its steps and resumes it; the resumed
/// runs end as the one that never stopped.
fn resumes_bit_for_bit<const D: usize>(scene: &Scene, fractions: &[f64]) -> Report {
    let plain = mpflow_solver::run(scene, &mut Silent, &AtomicBool::new(false)).unwrap();
    assert!(plain.steps > 10, "a run of some steps: {}", plain.steps);
    for &f in fractions {
        let at = (plain.steps as f64 * f) as u64;
        let (whole, kept, end_state, _) = run_keeping(scene, None, at);
        assert_eq!(comparable(&whole), comparable(&plain), "checkpointing changed the run");
        let kept = kept.expect("the checkpoint was taken");
        let info = checkpoint::inspect(scene, &kept).unwrap();
        assert_eq!(info.step, at);
        let (resumed, _, resumed_end, seen) = run_keeping(scene, Some(&kept), u64::MAX);
        // The observer of the resumed run is handed every sample once: those
        // the checkpoint holds first, then those taken after it.
        assert_eq!(seen, plain.sections, "sections handed to the resumed run's observer");
        let from = resumed.resumed_from.expect("the report says it was resumed");
        assert_eq!((from.step, from.time), (at, info.time));
        assert!(from.time > 0.0 && from.time < plain.end_time);
        assert_eq!(comparable(&resumed), comparable(&plain), "resumed at step {at} of {}", plain.steps);
        let a = checkpoint::simulation::<D>(scene, &end_state).unwrap();
        let b = checkpoint::simulation::<D>(scene, &resumed_end).unwrap();
        same_points(&a, &b);
        eprintln!(
            "{}: resumed at step {at}/{} (t = {:.4} s, {} points), checkpoint {} bytes: bit-identical",
            scene.name,
            plain.steps,
            info.time,
            info.points,
            kept.len()
        );
    }
    plain
}

#[test]
fn free_overfall_resumes_bit_for_bit_with_windows_and_sections() {
    // Windowed metrics sample over [0.3, 0.8]; sections at 0.5 s. Stopped
    // before the window, inside it before the section, and after it.
    let scene = case("free-overfall", &["mesh.cell=0.03", "time.end=0.8", "output.series=[\"max_speed\"]"]);
    let r = resumes_bit_for_bit::<2>(&scene, &[0.25, 0.55, 0.8]);
    assert!(r.metrics.iter().any(|m| m.samples.unwrap_or(0) > 10), "windowed metrics were sampled");
    assert!(!r.sections.is_empty() && r.mass.outflow > 0.0, "sections taken, water left");
}

#[test]
fn a_steady_state_run_resumes_bit_for_bit() {
    let scene = case(
        "free-overfall",
        &[
            "mesh.cell=0.03",
            "particles.per_element=4",
            "time.end=1.2",
            "time.steady={ window = 0.3, tolerance = 0.05 }",
        ],
    );
    let r = resumes_bit_for_bit::<2>(&scene, &[0.6]);
    assert!(r.steady.is_some(), "judged for steadiness");
}

#[test]
fn a_3d_run_resumes_bit_for_bit() {
    let scene = case("free-overfall", &["mesh.cell=0.05", "dimension=3", "time.end=0.25"]);
    resumes_bit_for_bit::<3>(&scene, &[0.5]);
}

#[test]
fn a_checkpoint_of_another_scene_is_refused() {
    let scene = case("free-overfall", &["mesh.cell=0.03", "time.end=0.05"]);
    let (_, kept, _, _) = run_keeping(&scene, None, 5);
    let kept = kept.unwrap();
    let other = scene.with_overrides(&["time.end=0.06"]).unwrap();
    let e = mpflow_solver::run_with_checkpoints(&other, &mut Silent, &AtomicBool::new(false), Some(&kept), None)
        .unwrap_err();
    match e.error {
        SolverError::Checkpoint(CheckpointError::SceneMismatch { fields }) => assert_eq!(fields, "time"),
        other => panic!("expected a scene mismatch, got {other}"),
    }
    let coarser = scene.with_overrides(&["mesh.cell=0.05"]).unwrap();
    assert!(matches!(checkpoint::inspect(&coarser, &kept), Err(CheckpointError::SceneMismatch { .. })));
}
