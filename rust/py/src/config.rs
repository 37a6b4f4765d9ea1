//! Configs and seeds: parsing, validation and presets, all resolved to JSON for Python.

use pyo3::prelude::*;

use drumrheo_run::config::PRESETS;
use drumrheo_run::seeds::run_seed;
use drumrheo_run::DrumConfig;

use crate::Result;

/// Parses and validates a config given as JSON (from a dict) and returns it resolved, as JSON.
#[pyfunction]
fn resolve_config_json(text: &str) -> Result<String> {
    Ok(DrumConfig::from_json(text).map(|c| c.to_json())?)
}

#[pyfunction]
fn resolve_config_toml(text: &str) -> Result<String> {
    Ok(DrumConfig::from_toml(text).map(|c| c.to_json())?)
}

#[pyfunction]
fn preset_json(name: &str) -> Result<String> {
    Ok(DrumConfig::preset(name).map(|c| c.to_json())?)
}

#[pyfunction]
fn preset_names() -> Vec<&'static str> {
    PRESETS.iter().map(|(n, _)| *n).collect()
}

#[pyfunction]
fn config_to_toml(json: &str) -> Result<String> {
    Ok(DrumConfig::from_json(json).map(|c| c.to_toml())?)
}

/// Steps between frames at `rpm` (error if one turn is not a whole number of them).
#[pyfunction]
fn steps_per_frame(json: &str, rpm: f64) -> Result<u64> {
    let c = DrumConfig::from_json(json)?;
    Ok(c.steps_per_frame(rpm)?)
}

/// The campaign identity of a config given as JSON (`drumrheo_run::config::campaign_identity`,
/// the one definition), as JSON. Not validated: stored configs are compared as they are.
#[pyfunction]
fn campaign_identity(json: &str) -> Result<String> {
    let value: serde_json::Value = serde_json::from_str(json).map_err(|e| {
        drumrheo_run::Error::config("config", format!("config: not valid JSON ({e})"))
    })?;
    Ok(drumrheo_run::config::campaign_identity(&value).to_string())
}

#[pyfunction(name = "run_seed")]
fn run_seed_py(base: u64, rpm: f64, run: u32) -> u64 {
    run_seed(base, rpm, run)
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(resolve_config_json, m)?)?;
    m.add_function(wrap_pyfunction!(resolve_config_toml, m)?)?;
    m.add_function(wrap_pyfunction!(preset_json, m)?)?;
    m.add_function(wrap_pyfunction!(preset_names, m)?)?;
    m.add_function(wrap_pyfunction!(config_to_toml, m)?)?;
    m.add_function(wrap_pyfunction!(steps_per_frame, m)?)?;
    m.add_function(wrap_pyfunction!(run_seed_py, m)?)?;
    m.add_function(wrap_pyfunction!(campaign_identity, m)?)?;
    Ok(())
}
