//! One run of the protocol (settle, transient, recording) into the files Python names.

use pyo3::prelude::*;
use pyo3::types::PyDict;

use std::path::PathBuf;

use drumrheo_run::protocol::{self, Control, RunOutcome, RunPaths, RunSpec};
use drumrheo_run::DrumConfig;

use crate::Result;

/// One run of the protocol (settle, transient, recording) into the given table directories,
/// resuming from `checkpoint` if there is one (paths from `drumrheo.data.paths.run_paths`;
/// `label`, how messages name the run, from `run_label`). Returns the run summary as a dict (`"complete": True`) or, when
/// the progress callable returned `"stop"`, `{"complete": False, "interrupted": True, …}`.
/// `progress(dict)` is called under the GIL every `progress_s` seconds; Ctrl-C is checked at the
/// same time (at least every second) and raises KeyboardInterrupt after a clean stop.
#[pyfunction]
#[pyo3(signature = (config_json, rpm, run, seed, *, label, grains_dir, contacts_dir, stats_dir,
                    checkpoint, threads=1, contacts=false, progress=None, progress_s=0.25,
                    branch_from=None))]
#[allow(clippy::too_many_arguments)]
fn run_protocol<'py>(
    py: Python<'py>,
    config_json: &str,
    rpm: f64,
    run: u32,
    seed: u64,
    label: String,
    grains_dir: PathBuf,
    contacts_dir: PathBuf,
    stats_dir: PathBuf,
    checkpoint: PathBuf,
    threads: u32,
    contacts: bool,
    progress: Option<Py<PyAny>>,
    progress_s: f64,
    branch_from: Option<PathBuf>,
) -> Result<Bound<'py, PyAny>> {
    let config = DrumConfig::from_json(config_json)?;
    if !(1..=256).contains(&threads) {
        return Err(drumrheo_run::Error::bad_field("threads", threads, "1 to 256").into());
    }
    let interval = if progress_s.is_finite() {
        progress_s.clamp(0.0, 1.0)
    } else {
        0.25
    };
    let spec = RunSpec {
        config,
        paths: RunPaths {
            grains_dir,
            contacts_dir,
            stats_dir,
            checkpoint,
        },
        label,
        rpm,
        run,
        seed,
        threads,
        contacts,
        progress_interval: std::time::Duration::from_secs_f64(interval),
        branch_from,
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
    let outcome = result?;
    if let Some(e) = raised {
        return Err(e.into());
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
    Ok(py
        .import("json")?
        .call_method1("loads", (json.to_string(),))?)
}

/// Where the run of the checkpoint at `path` is, as of that checkpoint (phase, step,
/// steps_total, sim_time_s, frames, n_frames, wall_s, sessions, eta_s), as a dict; a file that
/// is not a readable checkpoint raises DatasetError naming it.
#[pyfunction]
fn checkpoint_progress<'py>(py: Python<'py>, path: PathBuf) -> Result<Bound<'py, PyAny>> {
    let progress = protocol::checkpoint_progress(&path)?;
    let json = serde_json::to_string(&progress).expect("a progress always serialises");
    Ok(py.import("json")?.call_method1("loads", (json,))?)
}

pub(crate) fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_function(wrap_pyfunction!(run_protocol, m)?)?;
    m.add_function(wrap_pyfunction!(checkpoint_progress, m)?)?;
    m.add("SCHEMA_VERSION", protocol::SCHEMA_VERSION)?;
    Ok(())
}
