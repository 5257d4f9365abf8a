//! Weakly compressible Newtonian water.
//!
//! Stress is `σ = −p I + 2 μ dev(ε̇)` with the tensor (not engineering) shear
//! rate `ε̇ = ½ (∇v + ∇vᵀ)`: this is the one place the convention lives.
//!
//! Pressure follows from density by the linear equation of state
//! `p = K (ρ/ρ0 − 1)` rather than by accumulating `Δp = −K Δε_vol`. With
//! `ρ ← ρ / (1 + Δε_vol)` the two agree to first order, but the equation of
//! state makes pressure a function of the state: resetting a free-surface
//! point, smoothing an element or clamping at cavitation changes the density,
//! and pressure and volume can never drift apart.
//!
//! No tension: density is clamped at `ρ_cav = ρ0 (1 + p_cav/K)`, so pressure
//! never drops below the cavitation pressure `p_cav` (0 by default). Water that
//! the flow pulls apart opens a gap instead of stretching.

use nalgebra::SMatrix;

use crate::scene::MaterialSpec;

/// Material constants in the form the step uses.
#[derive(Debug, Clone, Copy)]
pub struct Water {
    /// Reference density ρ0 (kg/m³).
    pub rho0: f64,
    /// Bulk modulus K (Pa).
    pub bulk: f64,
    /// Dynamic viscosity μ (Pa·s).
    pub mu: f64,
    /// Smallest density a point may have (the cavitation limit).
    pub rho_min: f64,
}

impl Water {
    /// Constants from the scene.
    pub fn new(m: &MaterialSpec) -> Self {
        Water {
            rho0: m.density,
            bulk: m.bulk_modulus,
            mu: m.viscosity,
            rho_min: m.density * (1.0 + m.cavitation_pressure / m.bulk_modulus),
        }
    }

    /// Compression wave speed c = √(K/ρ0).
    pub fn wave_speed(&self) -> f64 {
        (self.bulk / self.rho0).sqrt()
    }

    /// Pressure from density.
    #[inline]
    pub fn pressure(&self, rho: f64) -> f64 {
        self.bulk * (rho / self.rho0 - 1.0)
    }

    /// Density that carries pressure `p`.
    #[inline]
    pub fn density_for(&self, p: f64) -> f64 {
        self.rho0 * (1.0 + p / self.bulk)
    }

    /// New density after a volumetric strain increment, clamped at cavitation.
    #[inline]
    pub fn compress(&self, rho: f64, d_eps_vol: f64) -> f64 {
        (rho / (1.0 + d_eps_vol)).max(self.rho_min)
    }

    /// Viscous (deviatoric) stress `2 μ dev(sym L)` of a velocity gradient `L`.
    #[inline]
    pub fn viscous_stress<const D: usize>(&self, l: &SMatrix<f64, D, D>) -> SMatrix<f64, D, D> {
        let mut s = (l + l.transpose()) * self.mu;
        let tr = l.trace() * 2.0 * self.mu / D as f64;
        for d in 0..D {
            s[(d, d)] -= tr;
        }
        s
    }

    /// Largest effective viscosity of any mode, for the viscous time step bound:
    /// shear modes diffuse with μ, compression modes with 2μ(1 − 1/D).
    pub fn max_modal_viscosity(&self, d: usize) -> f64 {
        self.mu * (2.0 - 2.0 / d as f64).max(1.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn water() -> Water {
        Water::new(&MaterialSpec::default())
    }

    #[test]
    fn eos_round_trips_and_clamps() {
        let w = water();
        assert!((w.pressure(w.density_for(981.0)) - 981.0).abs() < 1e-6);
        assert_eq!(w.compress(1000.0, 0.01), 1000.0, "expansion is clamped at zero pressure");
        assert!(w.pressure(w.compress(1000.0, -1e-4)) > 0.0);
        assert!((w.wave_speed() - 141.42).abs() < 0.01);
    }

    #[test]
    fn viscous_stress_is_deviatoric_and_symmetric() {
        let w = Water { mu: 2.0, ..water() };
        let l = SMatrix::<f64, 3, 3>::new(1.0, 2.0, 0.0, 0.0, 3.0, 1.0, 4.0, 0.0, -1.0);
        let s = w.viscous_stress(&l);
        assert!(s.trace().abs() < 1e-12);
        assert!((s - s.transpose()).norm() < 1e-12);
        // Pure shear: σ_xy = μ (∂u/∂y + ∂v/∂x).
        let shear = SMatrix::<f64, 2, 2>::new(0.0, 1.0, 0.0, 0.0);
        assert!((w.viscous_stress(&shear)[(0, 1)] - 2.0).abs() < 1e-12);
    }
}
