//! The `World` class: one simulated drum, built from a config or a state file, stepped with the
//! GIL released, and read back as numpy arrays by grain id.

use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};

use drumrheo_engine::{ContactRecords, GrainRecords, World};
use drumrheo_run::packing::{build_world, settle};
use drumrheo_run::{state_file, DrumConfig};

use crate::columns::{array, array_of};
use crate::Result;

/// One simulated drum.
#[pyclass(module = "drumrheo._core", name = "World")]
pub(crate) struct PyWorld {
    world: World,
    config: Option<DrumConfig>,
    grains: GrainRecords,
}

#[pymethods]
impl PyWorld {
    /// A packed drum at rest from a resolved config (JSON) and a seed.
    #[staticmethod]
    fn from_config(json: &str, seed: u64) -> Result<Self> {
        let config = DrumConfig::from_json(json)?;
        let world = build_world(&config, seed)?;
        Ok(Self {
            world,
            config: Some(config),
            grains: GrainRecords::default(),
        })
    }

    /// The saved state; with a config, that config's contact law and solver from here on
    /// (`state_file::restore_under`).
    #[staticmethod]
    fn restore(data: &[u8], config_json: Option<&str>) -> Result<Self> {
        let config = config_json.map(DrumConfig::from_json).transpose()?;
        let world = match &config {
            Some(c) => state_file::restore_under(data, c)?,
            None => state_file::restore(data)?,
        };
        Ok(Self {
            world,
            config,
            grains: GrainRecords::default(),
        })
    }

    fn save<'py>(&self, py: Python<'py>) -> Bound<'py, PyBytes> {
        PyBytes::new(py, &state_file::save(&self.world))
    }

    /// Settles under gravity with the drum at rest; returns (steps, time, mean KE, settled).
    fn settle(&mut self, py: Python<'_>) -> Result<(u64, f64, f64, bool)> {
        let config = self.config.clone().ok_or_else(|| {
            drumrheo_run::Error::config("config", "settle needs the world's config")
        })?;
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
            )
            .into());
        }
        let r = report?;
        Ok((r.steps, r.time, r.mean_kinetic_energy, r.settled))
    }

    /// Advances `n` steps with the GIL released, checking for Ctrl-C every `chunk` steps.
    #[pyo3(signature = (n, chunk = 200))]
    fn advance(&mut self, py: Python<'_>, n: u64, chunk: u64) -> Result<()> {
        let mut left = n;
        while left > 0 {
            let k = left.min(chunk.max(1));
            let world = &mut self.world;
            py.detach(|| world.advance(k))?;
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
        let g = &self.grains;
        let d = PyDict::new(py);
        d.set_item("radius", array_of(&g.radius))?;
        d.set_item("x", array_of(&g.x))?;
        d.set_item("y", array_of(&g.y))?;
        d.set_item("vx", array_of(&g.vx))?;
        d.set_item("vy", array_of(&g.vy))?;
        d.set_item("omega", array_of(&g.omega))?;
        d.set_item("sxx", array_of(&g.sxx))?;
        d.set_item("sxy", array_of(&g.sxy))?;
        d.set_item("syx", array_of(&g.syx))?;
        d.set_item("syy", array_of(&g.syy))?;
        d.set_item("n_contacts", array_of(&g.n_contacts))?;
        Ok(d)
    }

    /// Active contacts of the last step by grain id (j = -1 drum), forces in N per m.
    fn contacts<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let mut c = ContactRecords::default();
        self.world.contact_records(&mut c);
        let d = PyDict::new(py);
        d.set_item("i", array(c.i))?;
        d.set_item("j", array(c.j))?;
        d.set_item("cx", array(c.cx))?;
        d.set_item("cy", array(c.cy))?;
        d.set_item("nx", array(c.nx))?;
        d.set_item("ny", array(c.ny))?;
        d.set_item("gap", array(c.gap))?;
        d.set_item("rn", array(c.f_n))?;
        d.set_item("rt", array(c.f_t))?;
        d.set_item("status", array(c.status))?;
        Ok(d)
    }
}
