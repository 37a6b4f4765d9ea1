//! What a step reports: its statistics ([`StepStats`]), where its wall time went
//! ([`StageTimes`]), and why a run stopped ([`EngineError`]).

use serde::{Deserialize, Serialize};

/// Why a run stopped: always names the step and the grain or contact at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("step {step}: {message}")]
pub struct EngineError {
    pub step: u64,
    pub message: String,
}

/// Statistics of the last step.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct StepStats {
    pub step: u64,
    pub time: f64,
    pub candidate_contacts: u32,
    pub active_contacts: u32,
    pub sweeps: u32,
    pub converged: bool,
    pub mean_dv_or: f64,
    pub quad_dv: f64,
    pub quad_dvr: f64,
    /// Largest overlap −g(q̃) among active contacts, m.
    pub max_overlap: f64,
    pub kinetic_energy: f64,
    /// Torque the drum exerts on the grains about its centre, N·m per m, CCW positive.
    pub wall_torque: f64,
    /// Power the drum gives the grains, W per m (Ω × torque).
    pub wall_power: f64,
    /// Sum of the forces all walls exert on the grains, N per m.
    pub wall_force: [f64; 2],
}

/// Wall-clock seconds spent in each stage since the world was made.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    pub detect: f64,
    pub prepare: f64,
    pub solve: f64,
    pub integrate: f64,
}
