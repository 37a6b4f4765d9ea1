//! The thin pyo3 layer: `drumrheo._core`. Arguments are converted, errors mapped to the
//! exception classes of `drumrheo.errors` (one conversion point), long loops run with the GIL
//! released and check for Ctrl-C between chunks. Docstrings and argument handling live in the
//! Python wrappers (`drumrheo.engine`, `drumrheo.config`).

use numpy::{IntoPyArray, PyArray1};
use pyo3::exceptions::PyRuntimeError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use crate::config::{run_seed, ConfigError, DrumConfig};
use crate::packing::{build_world, settle};
use crate::snapshot;
use crate::world::{ContactRecords, EngineError, GrainRecords, World};

fn error_of(py: Python<'_>, class: &str, message: String) -> PyErr {
    match py
        .import("drumrheo.errors")
        .and_then(|m| m.getattr(class))
        .and_then(|c| c.call1((message.clone(),)))
    {
        Ok(value) => PyErr::from_value(value),
        Err(_) => PyRuntimeError::new_err(message),
    }
}

fn config_err(py: Python<'_>, e: ConfigError) -> PyErr {
    error_of(py, "ConfigError", e.0)
}

fn engine_err(py: Python<'_>, e: EngineError) -> PyErr {
    error_of(py, "SimulationError", e.to_string())
}

/// Parses and validates a config given as JSON (from a dict) and returns it resolved, as JSON.
#[pyfunction]
fn resolve_config_json(py: Python<'_>, text: &str) -> PyResult<String> {
    DrumConfig::from_json(text)
        .map(|c| c.to_json())
        .map_err(|e| config_err(py, e))
}

#[pyfunction]
fn resolve_config_toml(py: Python<'_>, text: &str) -> PyResult<String> {
    DrumConfig::from_toml(text)
        .map(|c| c.to_json())
        .map_err(|e| config_err(py, e))
}

#[pyfunction]
fn preset_json(py: Python<'_>, name: &str) -> PyResult<String> {
    DrumConfig::preset(name)
        .map(|c| c.to_json())
        .map_err(|e| config_err(py, e))
}

#[pyfunction]
fn preset_names() -> Vec<&'static str> {
    crate::config::PRESETS.iter().map(|(n, _)| *n).collect()
}

#[pyfunction]
fn config_to_toml(py: Python<'_>, json: &str) -> PyResult<String> {
    DrumConfig::from_json(json)
        .map(|c| c.to_toml())
        .map_err(|e| config_err(py, e))
}

/// Steps between frames at `rpm` (error if one turn is not a whole number of them).
#[pyfunction]
fn steps_per_frame(py: Python<'_>, json: &str, rpm: f64) -> PyResult<u64> {
    let c = DrumConfig::from_json(json).map_err(|e| config_err(py, e))?;
    c.steps_per_frame(rpm).map_err(|e| config_err(py, e))
}

#[pyfunction(name = "run_seed")]
fn run_seed_py(base: u64, rpm: f64, run: u32) -> u64 {
    run_seed(base, rpm, run)
}

/// One simulated drum.
#[pyclass(module = "drumrheo._core", name = "World")]
struct PyWorld {
    world: World,
    config: Option<DrumConfig>,
    grains: GrainRecords,
}

fn array<'py, T: numpy::Element>(py: Python<'py>, v: Vec<T>) -> Bound<'py, PyArray1<T>> {
    v.into_pyarray(py)
}

#[pymethods]
impl PyWorld {
    /// A packed drum at rest from a resolved config (JSON) and a seed.
    #[staticmethod]
    fn from_config(py: Python<'_>, json: &str, seed: u64) -> PyResult<Self> {
        let config = DrumConfig::from_json(json).map_err(|e| config_err(py, e))?;
        let world = build_world(&config, seed).map_err(|e| config_err(py, e))?;
        Ok(Self {
            world,
            config: Some(config),
            grains: GrainRecords::default(),
        })
    }

    #[staticmethod]
    fn restore(py: Python<'_>, data: &[u8], config_json: Option<&str>) -> PyResult<Self> {
        let world =
            snapshot::restore(data).map_err(|e| error_of(py, "DatasetError", e.to_string()))?;
        let config = match config_json {
            Some(j) => Some(DrumConfig::from_json(j).map_err(|e| config_err(py, e))?),
            None => None,
        };
        Ok(Self {
            world,
            config,
            grains: GrainRecords::default(),
        })
    }

    fn save<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        PyBytes::new(py, &snapshot::save(&self.world))
    }

    /// Settles under gravity with the drum at rest; returns (steps, time, mean KE, settled).
    fn settle(&mut self, py: Python<'_>) -> PyResult<(u64, f64, f64, bool)> {
        let config = self
            .config
            .clone()
            .ok_or_else(|| error_of(py, "ConfigError", "settle needs the world's config".into()))?;
        let world = &mut self.world;
        let mut interrupted = false;
        let mut checked = std::time::Instant::now();
        let report = py.detach(|| {
            settle(world, &config, |_| {
                if checked.elapsed().as_millis() > 200 {
                    checked = std::time::Instant::now();
                    interrupted = Python::attach(|py| py.check_signals().is_err());
                }
                !interrupted
            })
        });
        if interrupted {
            return Err(pyo3::exceptions::PyKeyboardInterrupt::new_err(
                "interrupted while settling",
            ));
        }
        let r = report.map_err(|e| engine_err(py, e))?;
        Ok((r.steps, r.time, r.mean_kinetic_energy, r.settled))
    }

    /// Advances `n` steps with the GIL released, checking for Ctrl-C every `chunk` steps.
    #[pyo3(signature = (n, chunk = 200))]
    fn advance(&mut self, py: Python<'_>, n: u64, chunk: u64) -> PyResult<()> {
        let mut left = n;
        while left > 0 {
            let k = left.min(chunk.max(1));
            let world = &mut self.world;
            py.detach(|| world.advance(k))
                .map_err(|e| engine_err(py, e))?;
            left -= k;
            py.check_signals()?;
        }
        Ok(())
    }

    fn set_rpm(&mut self, rpm: f64) {
        self.world.set_drum_omega(DrumConfig::omega(rpm));
    }

    #[getter]
    fn drum_omega(&self) -> f64 {
        self.world.drum.map_or(0.0, |d| d.omega)
    }

    #[getter]
    fn step(&self) -> u64 {
        self.world.step_count()
    }

    #[getter]
    fn time(&self) -> f64 {
        self.world.time()
    }

    #[getter]
    fn n_grains(&self) -> usize {
        self.world.grains.len()
    }

    #[getter]
    fn unconverged_steps(&self) -> u64 {
        self.world.unconverged_steps()
    }

    fn surface_angle_deg(&self) -> f64 {
        self.world.surface_angle_deg()
    }

    /// Statistics of the last step.
    fn stats<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let s = self.world.stats();
        let d = PyDict::new(py);
        d.set_item("step", s.step)?;
        d.set_item("time", s.time)?;
        d.set_item("candidate_contacts", s.candidate_contacts)?;
        d.set_item("active_contacts", s.active_contacts)?;
        d.set_item("sweeps", s.sweeps)?;
        d.set_item("converged", s.converged)?;
        d.set_item("mean_dv_or", s.mean_dv_or)?;
        d.set_item("quad_dv", s.quad_dv)?;
        d.set_item("quad_dvr", s.quad_dvr)?;
        d.set_item("max_overlap", s.max_overlap)?;
        d.set_item("kinetic_energy", s.kinetic_energy)?;
        d.set_item("wall_torque", s.wall_torque)?;
        d.set_item("wall_power", s.wall_power)?;
        d.set_item("wall_force", (s.wall_force[0], s.wall_force[1]))?;
        d.set_item("unconverged_steps", self.world.unconverged_steps())?;
        Ok(d)
    }

    /// Per-grain state and contact moments by grain id, as numpy arrays.
    fn grains<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        self.world.grain_records(&mut self.grains);
        let g = self.grains.clone();
        let d = PyDict::new(py);
        d.set_item("radius", array(py, g.radius))?;
        d.set_item("x", array(py, g.x))?;
        d.set_item("y", array(py, g.y))?;
        d.set_item("vx", array(py, g.vx))?;
        d.set_item("vy", array(py, g.vy))?;
        d.set_item("omega", array(py, g.omega))?;
        d.set_item("sxx", array(py, g.sxx))?;
        d.set_item("sxy", array(py, g.sxy))?;
        d.set_item("syx", array(py, g.syx))?;
        d.set_item("syy", array(py, g.syy))?;
        d.set_item("n_contacts", array(py, g.n_contacts))?;
        Ok(d)
    }

    /// Active contacts of the last step by grain id (j = -1 drum), forces in N per m.
    fn contacts<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let mut c = ContactRecords::default();
        self.world.contact_records(&mut c);
        let d = PyDict::new(py);
        d.set_item("i", array(py, c.i))?;
        d.set_item("j", array(py, c.j))?;
        d.set_item("cx", array(py, c.cx))?;
        d.set_item("cy", array(py, c.cy))?;
        d.set_item("nx", array(py, c.nx))?;
        d.set_item("ny", array(py, c.ny))?;
        d.set_item("gap", array(py, c.gap))?;
        d.set_item("rn", array(py, c.f_n))?;
        d.set_item("rt", array(py, c.f_t))?;
        d.set_item("status", array(py, c.status))?;
        Ok(d)
    }
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", crate::VERSION)?;
    m.add_function(wrap_pyfunction!(resolve_config_json, m)?)?;
    m.add_function(wrap_pyfunction!(resolve_config_toml, m)?)?;
    m.add_function(wrap_pyfunction!(preset_json, m)?)?;
    m.add_function(wrap_pyfunction!(preset_names, m)?)?;
    m.add_function(wrap_pyfunction!(config_to_toml, m)?)?;
    m.add_function(wrap_pyfunction!(steps_per_frame, m)?)?;
    m.add_function(wrap_pyfunction!(run_seed_py, m)?)?;
    m.add_class::<PyWorld>()?;
    add_protocol(m)?;
    add_field_sums(m)?;
    Ok(())
}

// --- one run of the protocol (issue 3) ------------------------------------------------------

fn run_error(py: Python<'_>, e: crate::protocol::RunError) -> PyErr {
    use crate::protocol::RunErrorKind;
    let class = match e.kind {
        RunErrorKind::Config => "ConfigError",
        RunErrorKind::Engine => "SimulationError",
        RunErrorKind::Io | RunErrorKind::Checkpoint => "DatasetError",
    };
    error_of(py, class, e.message)
}

/// One run of the protocol (settle, transient, recording) into `out_dir`, resuming from its
/// checkpoint if there is one. Returns the run summary as a dict (`"complete": True`) or, when
/// the progress callable returned `"stop"`, `{"complete": False, "interrupted": True, …}`.
/// `progress(dict)` is called under the GIL every `progress_s` seconds; Ctrl-C is checked at the
/// same time (at least every second) and raises KeyboardInterrupt after a clean stop.
#[pyfunction]
#[pyo3(signature = (config_json, out_dir, rpm, run, seed, threads=1, contacts=false,
                    progress=None, progress_s=0.25))]
#[allow(clippy::too_many_arguments)]
fn run_protocol<'py>(
    py: Python<'py>,
    config_json: &str,
    out_dir: std::path::PathBuf,
    rpm: f64,
    run: u32,
    seed: u64,
    threads: u32,
    contacts: bool,
    progress: Option<Py<PyAny>>,
    progress_s: f64,
) -> PyResult<Bound<'py, PyAny>> {
    use crate::protocol::{self, Control, RunOutcome, RunSpec};
    let config = DrumConfig::from_json(config_json).map_err(|e| config_err(py, e))?;
    if !(1..=256).contains(&threads) {
        return Err(config_err(
            py,
            ConfigError(format!("threads = {threads}: allowed 1 to 256")),
        ));
    }
    let interval = if progress_s.is_finite() {
        progress_s.clamp(0.0, 1.0)
    } else {
        0.25
    };
    let spec = RunSpec {
        config,
        out_dir,
        rpm,
        run,
        seed,
        threads,
        contacts,
        progress_interval: std::time::Duration::from_secs_f64(interval),
    };
    // What stopped the run, if Python did: a KeyboardInterrupt or the callback's own exception.
    let mut raised: Option<PyErr> = None;
    let result = py.detach(|| {
        protocol::run(&spec, |p| {
            Python::attach(|py| {
                if let Err(e) = py.check_signals() {
                    raised = Some(e);
                    return Control::Stop;
                }
                let Some(cb) = progress.as_ref() else {
                    return Control::Continue;
                };
                let report = PyDict::new(py);
                let filled = (|| -> PyResult<()> {
                    report.set_item("rpm", rpm)?;
                    report.set_item("run", run)?;
                    report.set_item("phase", p.phase.as_str())?;
                    report.set_item("step", p.step)?;
                    report.set_item("total_steps", p.total_steps)?;
                    report.set_item("frames", p.frames)?;
                    report.set_item("n_frames", p.n_frames)?;
                    Ok(())
                })();
                match filled.and_then(|_| cb.call1(py, (report,))) {
                    Ok(answer) => {
                        let stop = answer.extract::<String>(py).is_ok_and(|s| s == "stop");
                        if stop {
                            Control::Stop
                        } else {
                            Control::Continue
                        }
                    }
                    Err(e) => {
                        raised = Some(e);
                        Control::Stop
                    }
                }
            })
        })
    });
    let outcome = result.map_err(|e| run_error(py, e))?;
    if let Some(e) = raised {
        return Err(e);
    }
    let json = match outcome {
        RunOutcome::Completed(summary) => {
            let mut v = serde_json::to_value(&*summary).expect("a summary always serialises");
            v["complete"] = true.into();
            v["interrupted"] = false.into();
            v
        }
        RunOutcome::Interrupted {
            phase,
            step,
            frames,
            summary,
        } => {
            let mut v = serde_json::to_value(&*summary).expect("a summary always serialises");
            v["complete"] = false.into();
            v["interrupted"] = true.into();
            v["phase"] = phase.as_str().into();
            v["step"] = step.into();
            v["frames"] = frames.into();
            v
        }
    };
    py.import("json")?
        .call_method1("loads", (json.to_string(),))
}

/// `f"{rpm:g}"`, as the engine spells it in paths.
#[pyfunction]
fn rpm_label(rpm: f64) -> String {
    crate::protocol::rpm_label(rpm)
}

/// Where the checkpoint of a run lives.
#[pyfunction]
fn checkpoint_path(out_dir: std::path::PathBuf, rpm: f64, run: u32) -> std::path::PathBuf {
    crate::protocol::checkpoint_path(&out_dir, rpm, run)
}

pub(crate) fn add_protocol(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(run_protocol, m)?)?;
    m.add_function(wrap_pyfunction!(rpm_label, m)?)?;
    m.add_function(wrap_pyfunction!(checkpoint_path, m)?)?;
    m.add("SCHEMA_VERSION", crate::protocol::SCHEMA_VERSION)?;
    Ok(())
}

// --- the analysis' accumulate kernel (rust/field_sums.rs) -----------------------------------

fn grains_files(
    py: Python<'_>,
    paths: Vec<std::path::PathBuf>,
    runs: Vec<i64>,
) -> PyResult<Vec<crate::field_sums::GrainsFile>> {
    if paths.len() != runs.len() {
        return Err(error_of(
            py,
            "DatasetError",
            format!("{} paths but {} runs", paths.len(), runs.len()),
        ));
    }
    Ok(paths
        .into_iter()
        .zip(runs)
        .map(|(path, run)| crate::field_sums::GrainsFile { path, run })
        .collect())
}

/// Runs `f` without the GIL; Ctrl-C is checked between windows of work items.
fn detached<T: Send>(
    py: Python<'_>,
    f: impl FnOnce(&mut dyn FnMut() -> bool) -> Result<T, crate::field_sums::KernelError> + Send,
) -> PyResult<T> {
    let mut raised: Option<PyErr> = None;
    let result = py.detach(|| {
        let mut keep_going = || {
            Python::attach(|py| match py.check_signals() {
                Ok(()) => true,
                Err(e) => {
                    raised = Some(e);
                    false
                }
            })
        };
        f(&mut keep_going)
    });
    if let Some(e) = raised {
        return Err(e);
    }
    result.map_err(|e| error_of(py, "DatasetError", e.0))
}

/// The surface pass of one speed over grains files (`runs[k]` is the run of `paths[k]`):
/// a dict of numpy arrays, `frames_run`/`frames` (distinct frames per run) and the lab grid of
/// side `mean_diameter`: `jx`, `jy`, `rows`, `r2`, `ax`, `ay`, `r_max` (SI units).
#[pyfunction]
#[pyo3(signature = (paths, runs, mean_diameter, threads=0, decoder="auto"))]
fn surface_sums<'py>(
    py: Python<'py>,
    paths: Vec<std::path::PathBuf>,
    runs: Vec<i64>,
    mean_diameter: f64,
    threads: usize,
    decoder: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let files = grains_files(py, paths, runs)?;
    let choice = decoder_choice(decoder)?;
    let s = detached(py, |keep_going| {
        crate::field_sums::surface_sums(&files, mean_diameter, threads, choice, keep_going)
    })?;
    let d = PyDict::new(py);
    d.set_item("frames_run", array(py, s.frames.keys().copied().collect()))?;
    d.set_item(
        "frames",
        array(py, s.frames.values().map(|&n| n as u64).collect()),
    )?;
    let cells: Vec<_> = s.grid.touched().collect();
    d.set_item("jx", array(py, cells.iter().map(|c| c.0).collect()))?;
    d.set_item("jy", array(py, cells.iter().map(|c| c.1).collect()))?;
    let names = ["rows", "r2", "ax", "ay", "r_max"];
    for (k, name) in names.iter().enumerate() {
        d.set_item(*name, array(py, cells.iter().map(|c| c.2[k]).collect()))?;
    }
    d.set_item("timing", timing_dict(py, &s.timing)?)?;
    Ok(d)
}

/// The field pass of one speed: raw sums per (run, ix, iz) as a dict of numpy arrays `run`,
/// `ix`, `iz` and the slots of `field_sums::FIELD_SLOTS` (fields.py `_RAW_COLUMNS` and
/// `OVERLAP_COLUMNS`; `n` as uint64), sorted by run, ix, iz.
#[pyfunction]
#[pyo3(signature = (
    paths, runs, mean_diameter, omega, e_x, e_z, cell, exact=true, threads=0, decoder="auto"
))]
#[allow(clippy::too_many_arguments)]
fn field_sums<'py>(
    py: Python<'py>,
    paths: Vec<std::path::PathBuf>,
    runs: Vec<i64>,
    mean_diameter: f64,
    omega: f64,
    e_x: [f64; 2],
    e_z: [f64; 2],
    cell: f64,
    exact: bool,
    threads: usize,
    decoder: &str,
) -> PyResult<Bound<'py, PyDict>> {
    use crate::field_sums::{FieldParams, FIELD_SLOTS};
    let files = grains_files(py, paths, runs)?;
    let choice = decoder_choice(decoder)?;
    let params = FieldParams {
        mean_diameter,
        omega,
        e_x,
        e_z,
        cell,
        exact,
    };
    let sums = detached(py, |keep_going| {
        crate::field_sums::field_sums(&files, &params, threads, choice, keep_going)
    })?;
    let cells: Vec<(i64, i32, i32, &[f64; crate::field_sums::N_FIELD])> = sums
        .runs
        .iter()
        .flat_map(|(&run, grid)| grid.touched().map(move |(i, j, s)| (run, i, j, s)))
        .collect();
    let d = PyDict::new(py);
    d.set_item("run", array(py, cells.iter().map(|c| c.0).collect()))?;
    d.set_item("ix", array(py, cells.iter().map(|c| c.1).collect()))?;
    d.set_item("iz", array(py, cells.iter().map(|c| c.2).collect()))?;
    d.set_item(
        "n",
        array(py, cells.iter().map(|c| c.3[0] as u64).collect()),
    )?;
    for (k, name) in FIELD_SLOTS.iter().enumerate().skip(1) {
        d.set_item(*name, array(py, cells.iter().map(|c| c.3[k]).collect()))?;
    }
    d.set_item("timing", timing_dict(py, &sums.timing)?)?;
    Ok(d)
}

/// CPU time of a pass: decode and kernel seconds, work items (and those read by arrow-rs).
fn timing_dict<'py>(
    py: Python<'py>,
    t: &crate::field_sums::PassTiming,
) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("decode_s", t.decode_ns as f64 * 1e-9)?;
    d.set_item("kernel_s", t.kernel_ns as f64 * 1e-9)?;
    d.set_item("items", t.items)?;
    d.set_item("arrow_items", t.arrow_items)?;
    Ok(d)
}

/// `decoder`: "auto" (the kernel's page decoder where it applies) or "arrow" (arrow-rs' reader
/// everywhere, the reference the tests compare it with).
fn decoder_choice(decoder: &str) -> PyResult<crate::field_sums::DecoderChoice> {
    use crate::field_sums::DecoderChoice;
    match decoder {
        "auto" => Ok(DecoderChoice::Auto),
        "arrow" => Ok(DecoderChoice::Arrow),
        other => Err(pyo3::exceptions::PyValueError::new_err(format!(
            "decoder: expected 'auto' or 'arrow', got {other:?}"
        ))),
    }
}

fn add_field_sums(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(surface_sums, m)?)?;
    m.add_function(wrap_pyfunction!(field_sums, m)?)?;
    Ok(())
}
