//! Weakly compressible Newtonian water: the physical rules of the fluid, each
//! written once and called by the hot loops.
//!
//! * **Stress** `σ = −p I + 2 μ dev(ε̇)` with the tensor (not engineering)
//!   shear rate `ε̇ = ½ (∇v + ∇vᵀ)`: this is the one place the convention
//!   lives ([`viscous_stress`]).
//! * **Equation of state** `p = K (ρ/ρ0 − 1)` ([`Water::pressure`]) rather
//!   than accumulating `Δp = −K Δε_vol`. With `ρ ← ρ / (1 + Δε_vol)` the two
//!   agree to first order, but the equation of state makes pressure a
//!   function of the state: resetting a free-surface point, smoothing an
//!   element or clamping at cavitation changes the density, and pressure and
//!   volume can never drift apart.
//! * **No tension** ([`Water::compress`]): density is clamped at
//!   `ρ_cav = ρ0 (1 + p_cav/K)`, so pressure never drops below the cavitation
//!   pressure `p_cav` (0 by default). Water that the flow pulls apart opens a
//!   gap instead of stretching.
//! * **Free surface** ([`Water::free_surface`], [`at_free_surface`]): a point
//!   of a partly filled element whose nodal fill ratio is below the scene's
//!   threshold carries no pressure: a compressed density is reset to ρ0, an
//!   expanded one is kept.
//! * **Spray** ([`Water::detached`]): a point of a detached element (every
//!   node nearly empty) has no bulk around it and no pressure: density ρ0.

use nalgebra::SMatrix;

/// Material constants in the form the step uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Water {
    /// Reference density ρ0 (kg/m³).
    pub rho0: f64,
    /// Bulk modulus K (Pa).
    pub bulk: f64,
    /// Dynamic viscosity μ (Pa·s).
    pub mu: f64,
    /// Smallest density a point may have (the cavitation limit).
    pub rho_min: f64,
    /// `K / ρ0`: the equation of state as `p = (K/ρ0) ρ − K`, one product and
    /// one difference.
    k_over_rho0: f64,
}

impl Water {
    /// Water of reference density `rho0`, bulk modulus `bulk`, viscosity `mu`
    /// and cavitation pressure `cavitation_pressure` (≤ 0).
    pub fn new(rho0: f64, bulk: f64, mu: f64, cavitation_pressure: f64) -> Self {
        Water { rho0, bulk, mu, rho_min: rho0 * (1.0 + cavitation_pressure / bulk), k_over_rho0: bulk / rho0 }
    }

    /// The same water with another viscosity.
    pub fn with_viscosity(self, mu: f64) -> Self {
        Water { mu, ..self }
    }

    /// Compression wave speed c = √(K/ρ0).
    pub fn wave_speed(&self) -> f64 {
        (self.bulk / self.rho0).sqrt()
    }

    /// The equation of state: pressure of density `rho`.
    #[inline(always)]
    pub fn pressure(&self, rho: f64) -> f64 {
        self.k_over_rho0 * rho - self.bulk
    }

    /// Density that carries pressure `p` (the inverse of [`Water::pressure`]).
    #[inline]
    pub fn density_for(&self, p: f64) -> f64 {
        self.rho0 * (1.0 + p / self.bulk)
    }

    /// New density of a point of density `rho` whose element changed volume
    /// by the factor `1 / (1 + Δε_vol)` = `factor`, clamped at cavitation
    /// (a NaN stays NaN, for the stability monitor).
    #[inline(always)]
    pub fn compress(&self, rho: f64, factor: f64) -> f64 {
        self.cavitation_clamp(rho * factor)
    }

    /// `rho`, or the cavitation limit if it is below (NaN stays NaN).
    #[inline(always)]
    pub fn cavitation_clamp(&self, rho: f64) -> f64 {
        if rho < self.rho_min {
            self.rho_min
        } else {
            rho
        }
    }

    /// Density of a point on the free surface: no pressure, so a compression
    /// is dropped and an expansion kept.
    #[inline(always)]
    pub fn free_surface(&self, rho: f64) -> f64 {
        if rho > self.rho0 {
            self.rho0
        } else {
            rho
        }
    }

    /// Density of a detached point (spray, see
    /// [`crate::core::force::classify`]): no bulk around it, so no pressure.
    #[inline(always)]
    pub fn detached(&self) -> f64 {
        self.rho0
    }

    /// Viscous (deviatoric) stress `2 μ dev(sym L)` of a velocity gradient `L`.
    #[inline(always)]
    pub fn viscous_stress<const D: usize>(&self, l: &SMatrix<f64, D, D>) -> SMatrix<f64, D, D> {
        viscous_stress(self.mu, l)
    }

    /// Largest effective viscosity of any mode, for the viscous time step bound:
    /// shear modes diffuse with μ, compression modes with 2μ(1 − 1/D).
    pub fn max_modal_viscosity(&self, d: usize) -> f64 {
        self.mu * (2.0 - 2.0 / d as f64).max(1.0)
    }
}

/// Viscous stress `2 μ dev(sym L)` of a velocity gradient `L` for viscosity
/// `mu`. The force kernel calls it with `μ` scaled by its integration weight
/// (the stress is linear in μ), which saves multiplying the matrix.
#[inline(always)]
pub fn viscous_stress<const D: usize>(mu: f64, l: &SMatrix<f64, D, D>) -> SMatrix<f64, D, D> {
    let mut s = (l + l.transpose()) * mu;
    let tr = l.trace() * 2.0 * mu / D as f64;
    for d in 0..D {
        s[(d, d)] -= tr;
    }
    s
}

/// The free-surface test: a point whose interpolated nodal fill ratio
/// (mapped point volume over the nodes' full volume shares) is below
/// `threshold` lies on the free surface. Only asked of points of partly
/// filled domain elements: a filled element holds no free-surface point.
#[inline(always)]
pub fn at_free_surface(fill_ratio: f64, threshold: f64) -> bool {
    fill_ratio < threshold
}

#[cfg(test)]
mod tests {
    use super::*;

    fn water() -> Water {
        Water::new(1000.0, 2.0e7, 1.0e-3, 0.0)
    }

    #[test]
    fn eos_round_trips_and_clamps() {
        let w = water();
        assert!((w.pressure(w.density_for(981.0)) - 981.0).abs() < 1e-6);
        assert_eq!(w.compress(1000.0, 1.0 / 1.01), 1000.0, "expansion is clamped at zero pressure");
        assert!(w.pressure(w.compress(1000.0, 1.0 / (1.0 - 1e-4))) > 0.0);
        assert!(w.compress(f64::NAN, 1.0).is_nan(), "a NaN is kept for the monitor");
        assert!((w.wave_speed() - 141.42).abs() < 0.01);
        let tension = Water::new(1000.0, 2.0e7, 0.0, -1.0e4);
        assert!((tension.pressure(tension.compress(1000.0, 0.5)) + 1.0e4).abs() < 1e-6, "p ≥ p_cav");
    }

    #[test]
    fn free_surface_drops_compression_only() {
        let w = water();
        assert_eq!(w.free_surface(1001.0), 1000.0);
        assert_eq!(w.free_surface(999.0), 999.0);
        assert!(at_free_surface(0.5, 0.75) && !at_free_surface(0.75, 0.75));
    }

    #[test]
    fn viscous_stress_is_deviatoric_and_symmetric() {
        let w = water().with_viscosity(2.0);
        let l = SMatrix::<f64, 3, 3>::new(1.0, 2.0, 0.0, 0.0, 3.0, 1.0, 4.0, 0.0, -1.0);
        let s = w.viscous_stress(&l);
        assert!(s.trace().abs() < 1e-12);
        assert!((s - s.transpose()).norm() < 1e-12);
        // Pure shear: σ_xy = μ (∂u/∂y + ∂v/∂x).
        let shear = SMatrix::<f64, 2, 2>::new(0.0, 1.0, 0.0, 0.0);
        assert!((w.viscous_stress(&shear)[(0, 1)] - 2.0).abs() < 1e-12);
    }
}
