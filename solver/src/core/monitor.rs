//! The stability monitor: stops a run whose state has left its physical
//! bounds, before anything reports garbage.
//!
//! The point pass keeps only extremes and counts ([`PassStats`]); the
//! offending point is looked up here, in the step that fails.

use crate::core::particles::Particles;
use crate::core::point_pass::{PassStats, FLAG_ESCAPED};
use crate::core::water::Water;
use crate::error::SolverError;

/// Bounds of a physically sane state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Largest point speed as a multiple of the wave speed c = √(K/ρ0).
    pub max_mach: f64,
    /// Allowed density range as multiples of ρ0: [low, high].
    pub density_band: [f64; 2],
}

/// Checks the state a step left, in order: non-finite values, speed,
/// density, points that left the mesh where no outflow is.
pub fn check<const D: usize>(
    limits: &Limits,
    water: &Water,
    p: &Particles<D>,
    flags: &[u8],
    st: &PassStats,
    step: u64,
    time: f64,
) -> Result<(), SolverError> {
    let fail = |i: usize, what: String| {
        let position =
            p.x.get(i)
                .map(|x| format!("({})", x.iter().map(|c| format!("{c:.4}")).collect::<Vec<_>>().join(", ")))
                .unwrap_or_default();
        Err(SolverError::Unstable { step, time, point: i, position, what })
    };
    // First point for which `pred` holds.
    let first = |pred: &dyn Fn(usize) -> bool| (0..p.len()).find(|&i| pred(i)).unwrap_or(0);
    if st.non_finite > 0 {
        let i = first(&|i| !(p.v[i].norm_squared() + p.density[i] + p.x[i].sum()).is_finite());
        return fail(i, "non-finite position, velocity or density (NaN or infinity)".into());
    }
    let c = water.wave_speed();
    let limit = limits.max_mach * c;
    let speed = st.max_speed2.sqrt();
    if speed > limit {
        return fail(
            first(&|i| p.v[i].norm_squared() == st.max_speed2),
            format!("speed {speed:.3} m/s exceeds stability.max_mach × c = {:.3} × {c:.3} m/s", limits.max_mach),
        );
    }
    let band = &limits.density_band;
    let rho0 = water.rho0;
    if st.max_density > band[1] * rho0 {
        return fail(
            first(&|i| p.density[i] == st.max_density),
            format!("density {:.3} kg/m³ above stability.density_band {:.3} × ρ0", st.max_density, band[1]),
        );
    }
    if st.min_density < band[0] * rho0 {
        return fail(
            first(&|i| p.density[i] == st.min_density),
            format!("density {:.3} kg/m³ below stability.density_band {:.3} × ρ0", st.min_density, band[0]),
        );
    }
    if st.escaped > 0 {
        return fail(first(&|i| flags[i] == FLAG_ESCAPED), "left the mesh where there is no outflow".into());
    }
    Ok(())
}
