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
//! | [`checkpoint`] | the state of a run as bytes, to resume it ([`run_with_checkpoints`]) |

pub mod checkpoint;
pub mod measure;
pub mod observer;
pub mod probe;
pub mod recorder;
pub mod report;

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::core::Simulation;
use crate::error::{SceneError, SolverError};
use crate::spec::Scene;
pub use checkpoint::{inspect, CheckpointInfo};
use measure::{Frame, Measure};
pub use observer::{Observer, Progress, Silent, Snapshot};
use recorder::Recorder;
pub use report::{FailureReport, Metric, Report, ResumedFrom, SectionSample, SteadyReport};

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
    run_with_checkpoints(scene, observer, cancel, None, None)
}

/// Where and how often a run hands out checkpoints.
pub struct Checkpointing<'a> {
    /// Wall time between two checkpoints.
    pub every: Duration,
    /// Receives each checkpoint's bytes (see [`checkpoint`]), between two
    /// steps; a cancelled run hands one more over before it stops, so that
    /// it can be resumed where it was.
    pub sink: &'a mut (dyn FnMut(Vec<u8>) + Send),
}

/// [`run`], resumed from the checkpoint `resume` when there is one, and
/// handing out checkpoints as `checkpointing` asks.
///
/// A resumed run goes on from the checkpoint's step with everything
/// recorded before it, and its report is that of the whole run (with
/// [`Report::resumed_from`] set): at the same thread count bit for bit the
/// report of a run that never stopped. A checkpoint of another scene, or
/// one that does not read, is refused with [`SolverError::Checkpoint`]
/// before anything runs.
pub fn run_with_checkpoints(
    scene: &Scene,
    observer: &mut dyn Observer,
    cancel: &AtomicBool,
    resume: Option<&[u8]>,
    checkpointing: Option<Checkpointing<'_>>,
) -> Result<Report, RunError> {
    let body = resume.map(|b| checkpoint::decode(scene, b)).transpose().map_err(SolverError::from)?;
    match scene.dimension {
        2 => start::<2>(scene, observer, cancel, body, checkpointing),
        3 => start::<3>(scene, observer, cancel, body, checkpointing),
        d => {
            Err(SceneError::Invalid { field: "dimension".into(), value: d.to_string(), allowed: "2 or 3".into() }
                .into())
        }
    }
}

/// Builds the simulation, puts the checkpoint's state back into it, and drives it.
fn start<const D: usize>(
    scene: &Scene,
    observer: &mut dyn Observer,
    cancel: &AtomicBool,
    body: Option<checkpoint::Body>,
    checkpointing: Option<Checkpointing<'_>>,
) -> Result<Report, RunError> {
    let mut sim = Simulation::<D>::from_scene(scene)?;
    let driver = match body {
        Some(body) => {
            sim.restore_state(&body.sim).map_err(SolverError::from)?;
            Some(body.driver)
        }
        None => None,
    };
    drive(scene, &mut sim, observer, cancel, driver, checkpointing)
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
    drive(scene, sim, observer, cancel, None, None)
}

/// The loop of [`run_simulation`], from the start or from a checkpoint's
/// driver state (`sim` then holds the checkpoint's state), handing out
/// checkpoints at the end of a step, where the loop would begin again.
fn drive<const D: usize>(
    scene: &Scene,
    sim: &mut Simulation<D>,
    observer: &mut dyn Observer,
    cancel: &AtomicBool,
    resumed: Option<checkpoint::DriverState>,
    mut checkpointing: Option<Checkpointing<'_>>,
) -> Result<Report, RunError> {
    let end = scene.time.end;
    let eps = 1e-9 * end;
    let resumed_from = resumed.is_some().then(|| ResumedFrom { step: sim.steps(), time: sim.time() });
    let mut frame = Frame::of::<D>(scene).starting_from(sim);
    let (mut recorder, wall_before) = match resumed {
        Some(d) => {
            frame.start = (d.start.0.into(), d.start.1);
            (d.recorder, d.wall)
        }
        None => (Recorder::new(scene, sim), 0.0),
    };
    // A resumed run hands its observer the samples taken before the
    // checkpoint, so an observer (a service's watchers) sees every sample
    // of the run once, wherever the run started.
    for s in recorder.sections() {
        observer.section(s);
    }
    let scene_json = checkpointing.as_ref().map(|_| checkpoint::scene_json(scene));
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
    // A resumed run took the samples due before its checkpoint's time (a
    // checkpoint is taken at the end of a step: those due at its time are not).
    let mut next_event = events.iter().take_while(|e| e.0 + eps < sim.time()).count();
    let mut snapshots = events[..next_event].iter().filter(|e| e.1 == Event::Snapshot).count();

    let start = Instant::now();
    let elapsed = || wall_before + start.elapsed().as_secs_f64();
    let mut last_progress = 0.0;
    let mut last_checkpoint = Instant::now();
    // The cancel flag as read at the end of the last step: the run stops at
    // the top of the loop on what the checkpoint (if any) was taken with.
    let mut cancelled = cancel.load(Ordering::Relaxed);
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
        let stepped = if cancelled {
            Err(SolverError::Cancelled { step: sim.steps(), time: sim.time() })
        } else {
            sim.step_by(landing_step(sim.stable_dt().0, stop_at - sim.time()))
        };
        if let Err(error) = stepped {
            let wall = elapsed();
            observer.progress(&Progress::of(sim, end, wall));
            let mut report = recorder.report(&Measure::new(scene, sim, &frame), wall, false);
            report.resumed_from = resumed_from;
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
        let wall = elapsed();
        if wall - last_progress >= 0.2 {
            last_progress = wall;
            observer.progress(&Progress::of(sim, end, wall));
        }
        cancelled = cancel.load(Ordering::Relaxed);
        if let (Some(c), Some(json)) = (checkpointing.as_mut(), &scene_json) {
            if last_checkpoint.elapsed() >= c.every || cancelled {
                (c.sink)(checkpoint::encode(json, sim, &recorder, &frame, wall));
                last_checkpoint = Instant::now();
            }
        }
    }
    let wall = elapsed();
    observer.progress(&Progress::of(sim, end, wall));
    let mut report = recorder.report(&Measure::new(scene, sim, &frame), wall, stopped_early);
    report.resumed_from = resumed_from;
    Ok(report)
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
