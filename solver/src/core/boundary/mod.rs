//! Boundary conditions: walls ([`walls`]), the walls of solids of any shape
//! ([`solids`]), wall friction ([`friction`]), inflow openings that add points
//! with a prescribed velocity ([`inflow`]) and outflow openings that remove
//! them under a prescribed pressure ([`outflow`]).

pub mod friction;
pub mod inflow;
pub mod outflow;
pub mod solids;
pub mod walls;

pub use friction::{Friction, WallFriction};
pub use inflow::{Hydrograph, Inflow};
pub use outflow::{Outflow, OutflowInput, OutflowPressure};
pub use solids::SolidWalls;
pub use walls::{Contact, NodeConditions, WallKind, NO_INFLOW};

/// All boundary machinery of a run.
#[derive(Debug, Clone)]
pub struct Boundaries<const D: usize> {
    /// Per-node walls and inflow membership.
    pub nodes: NodeConditions,
    /// Inflow openings, in scene order.
    pub inflows: Vec<Inflow<D>>,
    /// Outflow openings, in scene order.
    pub outflows: Vec<Outflow<D>>,
    /// The walls of the solids (empty without solids).
    pub solids: SolidWalls<D>,
    /// Friction on the walls that have it (empty without friction).
    pub friction: WallFriction<D>,
}

impl<const D: usize> Boundaries<D> {
    /// Mass created by inflows since t = 0, excluding the layer filled at the start.
    pub fn mass_in(&self) -> f64 {
        self.inflows.iter().map(|i| i.mass_in - i.start_mass).sum()
    }

    /// Mass removed by outflows.
    pub fn mass_out(&self) -> f64 {
        self.outflows.iter().map(|o| o.mass_out).sum()
    }
}
