//! What a step is told: the physical and numerical parameters ([`EngineParams`]) and the solver
//! choices that change the bits of a run but not the law or the tolerance ([`SweepOptions`],
//! [`SolverPath`]).

use serde::{Deserialize, Serialize};

use crate::solver::{QuadDefinition, SolverSettings};

/// Numbers the step needs, resolved from a `DrumConfig` by `drumrheo-run` (or set directly by
/// tests).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EngineParams {
    pub dt: f64,
    pub theta: f64,
    /// Magnitude of gravity, m/s², along −y.
    pub gravity: f64,
    pub e_n: f64,
    pub e_n_wall: f64,
    pub e_t: f64,
    pub mu: f64,
    pub mu_wall: f64,
    pub tol: f64,
    pub check_every: u32,
    pub max_checks: u32,
    pub relaxation: f64,
    /// Alert distance of the broad phase, m.
    pub alert: f64,
    pub resort_every: u32,
    pub threads: u32,
    pub max_speed: f64,
    /// Mean diameter, m: the unit of overlaps in the statistics.
    pub mean_diameter: f64,
    /// Which candidates the solver sees (docs/physics.md §2.4). State files written before
    /// this option existed restore with the default.
    #[serde(default)]
    pub activation: Activation,
    /// Chebyshev acceleration of the sweeps with this Gauss–Seidel spectral radius, 0 for plain
    /// NLGS (docs/physics.md §2.5). State files written before it existed restore with 0.
    #[serde(default)]
    pub chebyshev_rho: f64,
}

impl EngineParams {
    pub(crate) fn solver_settings(&self) -> SolverSettings {
        SolverSettings {
            tol: self.tol,
            check_every: self.check_every,
            max_checks: self.max_checks,
            relaxation: self.relaxation,
            quad: QuadDefinition::default(),
            chebyshev: (self.chebyshev_rho > 0.0).then_some(self.chebyshev_rho),
        }
    }
}

/// Which candidate contacts enter the contact problem of a step (docs/physics.md §2.4).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// Only contacts closed at the predicted configuration, g(q̃) ≤ 0, with Newton restitution
    /// (LMGC90's RST_CLB): an open contact is ignored for the whole step, so a grain can move
    /// up to |u_n| h into its neighbour before it is seen.
    #[default]
    PredictedGap,
    /// Also every candidate within the alert distance that is open at q̃ (g̃ > 0), with the
    /// condition u_n + g̃/(θh) ≥ 0 ⟂ r_n ≥ 0 and no restitution: a contact that would close
    /// during the step is stopped at contact (g(q_{k+1}) ≥ 0 to first order). Closed contacts
    /// are treated as by `PredictedGap`.
    GapTerm,
    /// `GapTerm` for the open candidates that close within the step at twice their velocity at
    /// the start of the step, g̃ + 2θh u⁻_n < 0: the impacts, without a local solve per sweep for
    /// every open neighbour within the alert distance (most of which are at rest relative to
    /// the grain or moving apart).
    ClosingGap,
}

impl Activation {
    /// The config spelling (`solver.activation`).
    pub fn name(self) -> &'static str {
        match self {
            Activation::PredictedGap => "predicted_gap",
            Activation::GapTerm => "gap_term",
            Activation::ClosingGap => "closing_gap",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        [
            Activation::PredictedGap,
            Activation::GapTerm,
            Activation::ClosingGap,
        ]
        .into_iter()
        .find(|a| a.name() == name)
    }
}

/// Direction of the sweep through the spatial slot order (docs/physics.md §2.7).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum SweepOrder {
    /// Pairs in (i, j) slot order: slots follow the broad-phase cells, rows bottom-up.
    #[default]
    BottomUp,
    /// The reverse: top row first.
    TopDown,
    /// A fresh permutation every step, from a hash of the step number.
    Shuffled,
}

/// Solver choices that change the bits of a run (not the law or the tolerance).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SweepOptions {
    pub order: SweepOrder,
    /// Interleaved streams the ordered pair list is dealt into (1 = none).
    pub streams: u32,
    /// Wall contacts after the grain pairs instead of before.
    pub walls_last: bool,
    /// Start each step from the impulses the same contacts had at the end of the last one.
    pub warm_start: bool,
    pub quad: QuadDefinition,
    /// Spatial domains of the sweep (docs/physics.md §2.7); `None`: one per
    /// `GRAINS_PER_DOMAIN` grains, at most `MAX_DOMAINS`.
    pub domains: Option<u32>,
}

impl Default for SweepOptions {
    fn default() -> Self {
        Self {
            order: SweepOrder::BottomUp,
            streams: 16,
            walls_last: false,
            warm_start: true,
            quad: QuadDefinition::AfterSolve,
            domains: None,
        }
    }
}

/// Which NLGS sweep [`World::step`] runs. Both give the same bits (docs/physics.md §2.5); the
/// choice exists so tests can pin that on whole runs.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub enum SolverPath {
    /// The blocked 4-lane sweep where the CPU has AVX2, else the scalar one.
    #[default]
    Fastest,
    /// The scalar sweep, one contact at a time.
    Scalar,
}
