//! The explicit time step (docs/METHOD.md, "Time step").
//!
//! * Acoustic (CFL) bound: `Δt = α l_e / (c + |v|max)`, with `l_e` the shortest
//!   element edge (the paper's "minimum length of the element"; the cell size h
//!   for the grid's triangles and tetrahedra) and `c = √(K/ρ0)`. The flow speed
//!   is added so a fast flow cannot outrun the bound. Measured on a column
//!   released from rest (2D and 3D, smoothing on and off): α = 0.98 and 1.2
//!   stay stable, α = 2 blows up within a few dozen steps.
//! * Viscous bound: `Δt = α ρ0 l_e² / (2 D η)`, with η the largest modal
//!   viscosity (see [`crate::core::water::Water::max_modal_viscosity`]). On the
//!   Kuhn grid the P1 Laplacian is the (2D+1)-point stencil whose largest
//!   eigenvalue is 4D/h²; forward Euler diffusion is stable below
//!   2/(ν λmax), which is this bound at α = 1.
//!
//! The step is the smaller of the two, recomputed every step from the current
//! maximum speed. The scene may lower α; values above 1 are accepted so that
//! instability can be studied, and the monitor catches what follows.

use crate::core::water::Water;

/// Which bound set the step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepLimit {
    /// Compression waves (CFL).
    Acoustic,
    /// Viscous diffusion.
    Viscous,
    /// The scene's `time.max_dt`.
    Cap,
}

/// Computes Δt from the current state.
#[derive(Debug, Clone, Copy)]
pub struct TimeStepper {
    courant: f64,
    l_e: f64,
    c: f64,
    viscous_dt: f64,
    max_dt: f64,
}

impl TimeStepper {
    /// Bounds for elements of smallest altitude `l_e` in `d` dimensions.
    pub fn new(water: &Water, d: usize, l_e: f64, courant: f64, max_dt: Option<f64>) -> Self {
        let eta = water.max_modal_viscosity(d);
        let viscous_dt =
            if eta > 0.0 { courant * water.rho0 * l_e * l_e / (2.0 * d as f64 * eta) } else { f64::INFINITY };
        TimeStepper { courant, l_e, c: water.wave_speed(), viscous_dt, max_dt: max_dt.unwrap_or(f64::INFINITY) }
    }

    /// The step for a state whose fastest point moves at `vmax`, and its limit.
    pub fn dt(&self, vmax: f64) -> (f64, StepLimit) {
        let acoustic = self.courant * self.l_e / (self.c + vmax);
        let mut best = (acoustic, StepLimit::Acoustic);
        if self.viscous_dt < best.0 {
            best = (self.viscous_dt, StepLimit::Viscous);
        }
        if self.max_dt < best.0 {
            best = (self.max_dt, StepLimit::Cap);
        }
        best
    }

    /// The viscous bound alone (s), infinite for an inviscid fluid.
    pub fn viscous_dt(&self) -> f64 {
        self.viscous_dt
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn acoustic_bound_for_paper_water() {
        let w = Water::new(1000.0, 2.0e7, 1.0e-3, 0.0);
        let h = 0.01;
        let ts = TimeStepper::new(&w, 2, h, 0.98, None);
        let (dt, lim) = ts.dt(0.0);
        assert_eq!(lim, StepLimit::Acoustic);
        assert!((dt - 0.98 * 0.01 / 141.421356).abs() < 1e-9);
        assert!(ts.dt(10.0).0 < dt);
    }

    #[test]
    fn viscous_bound_takes_over_for_thick_fluid() {
        let w = Water::new(1000.0, 2.0e7, 100.0, 0.0);
        let h = 0.001;
        let ts = TimeStepper::new(&w, 2, h, 0.98, None);
        assert_eq!(ts.dt(0.0).1, StepLimit::Viscous);
    }
}
