//! Conversions from the solver's and the store's types to the API's messages.
//! Kept in one place so the service code reads as logic, not field copying.

use mpflow_solver::{Plan, Progress, Report, SectionSample};

use super::proto as pb;
use super::store::{JobRecord, State};

/// Stored state → API state.
pub fn state(s: State) -> pb::JobState {
    match s {
        State::Queued => pb::JobState::Queued,
        State::Running => pb::JobState::Running,
        State::Succeeded => pb::JobState::Succeeded,
        State::Failed => pb::JobState::Failed,
        State::Cancelled => pb::JobState::Cancelled,
    }
}

/// API state → stored state (`None` for UNSPECIFIED).
pub fn stored_state(s: pb::JobState) -> Option<State> {
    match s {
        pb::JobState::Unspecified => None,
        pb::JobState::Queued => Some(State::Queued),
        pb::JobState::Running => Some(State::Running),
        pb::JobState::Succeeded => Some(State::Succeeded),
        pb::JobState::Failed => Some(State::Failed),
        pb::JobState::Cancelled => Some(State::Cancelled),
    }
}

fn timestamp(ms: i64) -> prost_types::Timestamp {
    prost_types::Timestamp { seconds: ms.div_euclid(1000), nanos: (ms.rem_euclid(1000) * 1_000_000) as i32 }
}

/// A job, with its live progress when it is running.
pub fn job(r: &JobRecord, progress: Option<&pb::Progress>) -> pb::Job {
    pb::Job {
        id: r.id.to_string(),
        state: state(r.state) as i32,
        case_name: r.case_name.clone(),
        source: r.source.clone(),
        overrides: r.overrides.clone(),
        priority: r.priority,
        idempotency_key: r.idempotency_key.clone().unwrap_or_default(),
        attempts: r.attempts,
        error: r.error.clone().unwrap_or_default(),
        created_at: Some(timestamp(r.created_ms)),
        started_at: r.started_ms.map(timestamp),
        finished_at: r.finished_ms.map(timestamp),
        progress: if r.state == State::Running { progress.copied() } else { None },
        planned_steps: r.planned_steps,
        planned_peak_particles: r.planned_peak,
        cancel_requested: r.cancel_requested && r.state == State::Running,
        server_id: r.owner.clone().unwrap_or_default(),
    }
}

/// Solver progress.
pub fn progress(p: &Progress) -> pb::Progress {
    pb::Progress {
        step: p.step,
        time: p.time,
        end_time: p.end_time,
        dt: p.dt,
        particles: p.particles as u64,
        wall_seconds: p.wall_seconds,
        steps_per_second: p.steps_per_second,
        eta_seconds: p.eta_seconds,
    }
}

/// A section sample.
pub fn profile(s: &SectionSample) -> pb::SectionProfile {
    pb::SectionProfile {
        name: s.name.clone(),
        x: s.x,
        t: s.t,
        bed: s.bed,
        depth: s.depth,
        top: s.top,
        points: s.points.iter().map(|p| pb::ProfilePoint { y: p[0], p: p[1], vx: p[2], vy: p[3] }).collect(),
        bins: s
            .bins
            .iter()
            .map(|b| pb::ProfileBin { y: b.y, count: b.count as u64, p: b.p, vx: b.vx, vy: b.vy })
            .collect(),
        depth_over_critical: s.nondimensional.as_ref().map_or(0.0, |n| n.depth),
    }
}

/// The result of a finished run.
pub fn result(job_id: i64, r: &Report, report_json: String) -> pb::CaseResult {
    pb::CaseResult {
        job_id: job_id.to_string(),
        case_name: r.case.clone(),
        metrics: r
            .metrics
            .iter()
            .map(|m| pb::Metric {
                name: m.name.clone(),
                value: m.value,
                reference: m.reference,
                relative_error: m.relative_error,
            })
            .collect(),
        sections: r.sections.iter().map(profile).collect(),
        mass: Some(pb::MassBalance {
            initial: r.mass.initial,
            r#final: r.mass.r#final,
            inflow: r.mass.inflow,
            outflow: r.mass.outflow,
            balance_error: r.mass.balance_error,
        }),
        wall_seconds: r.wall_seconds,
        particle_steps_per_second: r.particle_steps_per_second,
        steps: r.steps,
        end_time: r.end_time,
        report_json,
        failure: r.failure.as_ref().map(|f| pb::RunFailure {
            kind: f.kind.clone(),
            error: f.error.clone(),
            step: f.step,
            time: f.time,
        }),
    }
}

/// A dry run's plan.
pub fn plan(case_name: &str, scene_toml: String, end_time: f64, p: &Plan, rate: f64) -> pb::CasePlan {
    pb::CasePlan {
        case_name: case_name.to_string(),
        scene_toml,
        dimension: p.dimension as u32,
        elements: p.elements as u64,
        nodes: p.nodes as u64,
        dt: p.dt,
        dt_limit: p.dt_limit.clone(),
        steps: p.steps,
        initial_particles: p.initial_particles as u64,
        peak_particles: p.peak_particles as u64,
        memory_bytes: p.memory_bytes,
        particle_steps: p.particle_steps,
        estimated_seconds: p.particle_steps / rate.max(1.0),
        end_time,
    }
}
