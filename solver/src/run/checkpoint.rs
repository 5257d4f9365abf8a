//! Checkpoints: the whole state of a run as bytes, so that a run stopped
//! anywhere (a crash, a cancel, a server that died) can go on where it was
//! and end exactly as it would have without the stop.
//!
//! A checkpoint holds the simulation's state ([`crate::core::state`]), the
//! recorder (extremes, series, metric windows, section samples, the
//! steady-state history), the start of the run's frame and the wall time
//! spent so far, and the scene it was taken from, so that it cannot be
//! resumed with another. Nothing derived is stored: the mesh, geometry and
//! boundaries are rebuilt from the scene on resume, and the observer's
//! schedule (section and snapshot times) is recomputed from the time.
//!
//! The bytes: `MPFLOWCK`, the format version and a CRC-32 of the body
//! (little-endian `u32`s), then the body in postcard (serde, varint
//! integers, floats as their 8 raw bytes, so every number comes back bit
//! for bit). A truncated or altered checkpoint is refused as
//! [`CheckpointError::Corrupt`], never half read.

use serde::{Deserialize, Serialize};

use crate::core::state::SimState;
use crate::core::Simulation;
use crate::error::{CheckpointError, SolverError};
use crate::run::measure::Frame;
use crate::run::recorder::Recorder;
use crate::spec::Scene;

/// The first bytes of every checkpoint.
const MAGIC: &[u8; 8] = b"MPFLOWCK";
/// The format this solver writes and reads; bumped whenever the body changes.
pub const VERSION: u32 = 1;
/// Magic, version and checksum.
const HEADER: usize = 16;

/// What the driver keeps besides the simulation.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct DriverState {
    pub(crate) recorder: Recorder,
    /// Centroid of the water at t = 0 and the start time (the frame's start).
    pub(crate) start: ([f64; 3], f64),
    /// Wall seconds of stepping before the checkpoint.
    pub(crate) wall: f64,
}

/// The body of a checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct Body {
    /// The scene as JSON.
    pub(crate) scene: String,
    pub(crate) sim: SimState,
    pub(crate) driver: DriverState,
}

/// What a checkpoint holds, for a caller deciding what to do with it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CheckpointInfo {
    /// Steps taken before it.
    pub step: u64,
    /// Simulated time (s).
    pub time: f64,
    /// Points at that time.
    pub points: usize,
}

/// The scene as the checkpoint stores it (JSON keeps every `f64` exactly).
pub(crate) fn scene_json(scene: &Scene) -> String {
    serde_json::to_string(scene).expect("a scene serialises")
}

/// The bytes of a checkpoint of `sim` and the driver state, for the scene
/// whose JSON is `scene`.
pub(crate) fn encode<const D: usize>(
    scene: &str,
    sim: &Simulation<D>,
    recorder: &Recorder,
    frame: &Frame,
    wall: f64,
) -> Vec<u8> {
    let c = &frame.start.0;
    let driver = DriverState { recorder: recorder.clone(), start: ([c[0], c[1], c[2]], frame.start.1), wall };
    let body = Body { scene: scene.to_string(), sim: sim.save_state(), driver };
    let mut out = Vec::with_capacity(HEADER + 64 * sim.particles().len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&VERSION.to_le_bytes());
    out.extend_from_slice(&[0; 4]);
    let out = postcard::to_extend(&body, out).expect("a checkpoint serialises");
    finish_header(out)
}

fn finish_header(mut out: Vec<u8>) -> Vec<u8> {
    let crc = crc32fast::hash(&out[HEADER..]);
    out[12..16].copy_from_slice(&crc.to_le_bytes());
    out
}

/// Reads a checkpoint and checks that it was taken from a run of `scene`.
pub(crate) fn decode(scene: &Scene, bytes: &[u8]) -> Result<Body, CheckpointError> {
    let corrupt = |what: &str| CheckpointError::Corrupt(what.into());
    if bytes.len() < HEADER || &bytes[..8] != MAGIC {
        return Err(corrupt("no checkpoint header"));
    }
    let word = |i: usize| u32::from_le_bytes(bytes[i..i + 4].try_into().expect("four bytes"));
    if word(8) != VERSION {
        return Err(CheckpointError::Version { found: word(8), expected: VERSION });
    }
    if word(12) != crc32fast::hash(&bytes[HEADER..]) {
        return Err(corrupt("checksum mismatch (truncated or altered)"));
    }
    let body: Body = postcard::from_bytes(&bytes[HEADER..]).map_err(|e| CheckpointError::Corrupt(e.to_string()))?;
    let ours = scene_json(scene);
    if body.scene != ours {
        return Err(CheckpointError::SceneMismatch { fields: differing_keys(&body.scene, &ours) });
    }
    Ok(body)
}

/// The top-level keys in which two scenes' JSON differ, for the error.
fn differing_keys(a: &str, b: &str) -> String {
    let (a, b): (serde_json::Value, serde_json::Value) =
        (serde_json::from_str(a).unwrap_or_default(), serde_json::from_str(b).unwrap_or_default());
    let (Some(a), Some(b)) = (a.as_object(), b.as_object()) else { return "the whole scene".into() };
    let mut keys: Vec<&str> = a.keys().chain(b.keys()).map(String::as_str).collect();
    keys.sort_unstable();
    keys.dedup();
    let differ: Vec<&str> = keys.into_iter().filter(|k| a.get(*k) != b.get(*k)).collect();
    if differ.is_empty() {
        "the whole scene".into()
    } else {
        differ.join(", ")
    }
}

/// Checks that `bytes` is a checkpoint of a run of `scene` and says where
/// that run was; the state itself is checked against the mesh when it is
/// resumed.
pub fn inspect(scene: &Scene, bytes: &[u8]) -> Result<CheckpointInfo, CheckpointError> {
    let body = decode(scene, bytes)?;
    Ok(CheckpointInfo { step: body.sim.steps(), time: body.sim.time(), points: body.sim.points() })
}

/// The simulation a checkpoint of a run of `scene` holds: built from the
/// scene with the saved state put back, to look at (or step) the state a
/// run had without resuming the whole run.
pub fn simulation<const D: usize>(scene: &Scene, bytes: &[u8]) -> Result<Simulation<D>, SolverError> {
    let body = decode(scene, bytes)?;
    let mut sim = Simulation::<D>::from_scene(scene)?;
    sim.restore_state(&body.sim)?;
    Ok(sim)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scene() -> Scene {
        Scene::from_toml_str(&std::fs::read_to_string("../cases/dam-break.toml").unwrap())
            .unwrap()
            .with_overrides(&["mesh.cell=0.05".to_string()])
            .unwrap()
    }

    #[test]
    fn altered_truncated_and_foreign_bytes_are_refused() {
        let scene = scene();
        let mut sim = Simulation::<2>::from_scene(&scene).unwrap();
        sim.step().unwrap();
        let frame = Frame::of::<2>(&scene).starting_from(&sim);
        let rec = Recorder::new(&scene, &sim);
        let bytes = encode(&scene_json(&scene), &sim, &rec, &frame, 0.0);
        let info = inspect(&scene, &bytes).unwrap();
        assert_eq!((info.step, info.time, info.points), (1, sim.time(), sim.particles().len()));

        let mut flipped = bytes.clone();
        let k = flipped.len() / 2;
        flipped[k] ^= 1;
        assert!(matches!(inspect(&scene, &flipped), Err(CheckpointError::Corrupt(_))));
        assert!(matches!(inspect(&scene, &bytes[..bytes.len() - 3]), Err(CheckpointError::Corrupt(_))));
        assert!(matches!(inspect(&scene, b"{\"not\": 1}"), Err(CheckpointError::Corrupt(_))));
        let mut future = bytes.clone();
        future[8] = 99;
        assert_eq!(inspect(&scene, &future), Err(CheckpointError::Version { found: 99, expected: VERSION }));
    }
}
