//! Running a scene: the driver that steps a simulation to its end time, with
//! its schedule of sampling times, the [`Observer`] that watches it, and the
//! recorder that builds the report.
//!
//! | module | what |
//! |---|---|
//! | this one | [`run`], [`run_simulation`]: the loop, and when to sample |
//! | [`observer`] | progress, section samples and snapshots handed out as they happen |
//! | [`recorder`] | running extremes, series, metric windows, sections; the report |
//! | [`measure`] | a scene's series, metrics and sections measured on a simulation now |
//! | [`probe`] | measurements over the points (depths, section integrals, fronts) |
//! | [`report`] | the report's types |

pub mod measure;
pub mod observer;
pub mod probe;
pub mod recorder;
pub mod report;

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use crate::core::Simulation;
use crate::error::{SceneError, SolverError};
use crate::spec::Scene;
use measure::{Frame, Measure};
pub use observer::{Observer, Progress, Silent, Snapshot};
use recorder::Recorder;
pub use report::{FailureReport, Metric, Report, SectionSample, SteadyReport};

/// A run that did not produce a full report: the solver's error, and the
/// report of what was measured up to the failure when the run had started
/// (a scene refused before the first step has none).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{error}")]
pub struct RunError {
    /// Why the run stopped.
    pub error: SolverError,
    /// Everything measured up to then, with [`Report::failure`] set.
    pub report: Option<Box<Report>>,
}

impl From<SolverError> for RunError {
    fn from(error: SolverError) -> Self {
        RunError { error, report: None }
    }
}

impl From<crate::error::SceneError> for RunError {
    fn from(e: crate::error::SceneError) -> Self {
        SolverError::from(e).into()
    }
}

/// Runs a scene to its end time in the dimension it asks for.
///
/// `observer` receives progress, section samples and snapshots as they
/// happen; `cancel` is checked every step. Runs on the current rayon pool.
/// A run that goes unstable or is cancelled returns the report of what it
/// measured up to then inside the error.
pub fn run(scene: &Scene, observer: &mut dyn Observer, cancel: &AtomicBool) -> Result<Report, RunError> {
    match scene.dimension {
        2 => run_simulation(scene, &mut Simulation::<2>::from_scene(scene)?, observer, cancel),
        3 => run_simulation(scene, &mut Simulation::<3>::from_scene(scene)?, observer, cancel),
        d => {
            Err(SceneError::Invalid { field: "dimension".into(), value: d.to_string(), allowed: "2 or 3".into() }
                .into())
        }
    }
}

/// What is sampled at a scheduled time.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Event {
    /// Section `k` of the scene.
    Section(usize),
    /// A particle snapshot.
    Snapshot,
}

/// Runs `sim`, built from `scene`, to the scene's end time (or its step
/// cap), and reports what the scene asks for.
pub fn run_simulation<const D: usize>(
    scene: &Scene,
    sim: &mut Simulation<D>,
    observer: &mut dyn Observer,
    cancel: &AtomicBool,
) -> Result<Report, RunError> {
    let end = scene.time.end;
    let eps = 1e-9 * end;
    let frame = Frame::of::<D>(scene).starting_from(sim);
    // The sampling times the steps land on exactly.
    let mut events: Vec<(f64, Event)> = Vec::new();
    for (k, s) in scene.sections.iter().enumerate() {
        events.extend(s.times.iter().map(|&t| (t, Event::Section(k))));
    }
    if observer.wants_snapshots() {
        events.extend(scene.output.snapshot_times.iter().map(|&t| (t, Event::Snapshot)));
    }
    events.retain(|e| e.0 <= end + eps);
    events.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut next_event = 0;
    let mut snapshots = 0usize;
    let mut recorder = Recorder::new(scene, sim);

    let start = Instant::now();
    let mut last_progress = 0.0;
    let max_steps = scene.time.max_steps.unwrap_or(u64::MAX);
    let mut stopped_early = false;
    loop {
        let measure = Measure::new(scene, sim, &frame);
        while next_event < events.len() && events[next_event].0 <= sim.time() + eps {
            match events[next_event].1 {
                Event::Section(k) => {
                    let s = measure.section(k);
                    observer.section(&s);
                    recorder.section(s);
                }
                Event::Snapshot => {
                    observer.snapshot(&Snapshot::of(sim, snapshots));
                    snapshots += 1;
                }
            }
            next_event += 1;
        }
        recorder.sample(&measure);
        if sim.time() >= end - eps || recorder.steady_at().is_some() {
            break;
        }
        if sim.steps() >= max_steps {
            stopped_early = true;
            break;
        }
        let stop_at = events.get(next_event).map_or(end, |e| e.0.min(end));
        let stepped = if cancel.load(Ordering::Relaxed) {
            Err(SolverError::Cancelled { step: sim.steps(), time: sim.time() })
        } else {
            sim.step_by(landing_step(sim.stable_dt().0, stop_at - sim.time()))
        };
        if let Err(error) = stepped {
            let wall = start.elapsed().as_secs_f64();
            observer.progress(&Progress::of(sim, end, wall));
            let mut report = recorder.report(&Measure::new(scene, sim, &frame), wall, false);
            report.failure = Some(FailureReport {
                kind: match error {
                    SolverError::Cancelled { .. } => "cancelled",
                    _ => "unstable",
                }
                .into(),
                error: error.to_string(),
                step: sim.steps(),
                time: sim.time(),
            });
            return Err(RunError { error, report: Some(Box::new(report)) });
        }
        recorder.record_step(sim);
        let wall = start.elapsed().as_secs_f64();
        if wall - last_progress >= 0.2 {
            last_progress = wall;
            observer.progress(&Progress::of(sim, end, wall));
        }
    }
    let wall = start.elapsed().as_secs_f64();
    observer.progress(&Progress::of(sim, end, wall));
    Ok(recorder.report(&Measure::new(scene, sim, &frame), wall, stopped_early))
}

/// The step to take when the next sampling time is `remaining` seconds
/// away and the stable step is `dt`: land on it exactly without leaving a
/// sliver of a step (within two steps of it, split what remains evenly).
fn landing_step(dt: f64, remaining: f64) -> f64 {
    if remaining > 0.0 {
        if remaining <= dt {
            return remaining;
        } else if remaining < 2.0 * dt {
            return 0.5 * remaining;
        }
    }
    dt
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_land_on_sampling_times_without_slivers() {
        assert_eq!(landing_step(1.0, 10.0), 1.0);
        assert_eq!(landing_step(1.0, 0.25), 0.25);
        assert_eq!(landing_step(1.0, 1.5), 0.75, "two even steps, not 1 + 0.5");
        assert_eq!(landing_step(1.0, 0.0), 1.0, "nothing scheduled ahead");
    }
}
