//! `World`: the grains, the walls and the Moreau–Jean θ-step (docs/physics.md §2.1).
//!
//! `World::step` reads like the specification, one stage per call, in order:
//! keep v_k → free velocities → predicted configuration q̃ → detection at q̃ → local frames,
//! gaps and warm start → NLGS → v_{k+1} → q_{k+1} → store impulses → statistics and health.
//! Stage timings are kept in [`StageTimes`] so benchmarks can tell where a step goes. The
//! contact stages (sweep order, local frames and warm start, storing the impulses) are in
//! `contacts`; the spatial domains that let one step's sweep run on several threads in
//! `domains`.
//!
//! Slots vs ids: the arrays are indexed by slot, re-sorted spatially every `resort_every`
//! steps; the impulse cache is keyed by slot pairs and remapped when slots move. Everything a
//! caller reads (records, contacts) is given by stable grain id.

mod contacts;
mod domains;

use std::time::Instant;

use crate::broad_phase::{CellGrid, NeighbourList, SKIN_DIAMETERS};
use crate::grains::GrainSet;
use crate::solver::{self, BodyVel, Criteria, Schedule, SolverContact};
use crate::walls::{Drum, Partner, Segment};

pub use crate::contact_set::ContactSet;
pub use crate::settings::{Activation, EngineParams, SolverPath, SweepOptions, SweepOrder};
pub use crate::step_report::{EngineError, StageTimes, StepStats};
pub use domains::{GRAINS_PER_DOMAIN, MAX_DOMAINS};

pub struct World {
    pub params: EngineParams,
    pub grains: GrainSet,
    pub drum: Option<Drum>,
    pub segments: Vec<Segment>,
    pub(crate) step: u64,
    pub(crate) unconverged_steps: u64,
    /// Impulses of the last step by (slot_i << 32 | partner code), sorted: the warm start.
    pub(crate) cache: Vec<(u64, f64, f64)>,
    stats: StepStats,
    times: StageTimes,
    pub(crate) contacts: ContactSet,
    solver_contacts: Vec<SolverContact>,
    schedule: Schedule,
    solver_workspace: solver::Workspace,
    solver_path: SolverPath,
    sweep: SweepOptions,
    bodies: Vec<BodyVel>,
    grid: CellGrid,
    neighbours: NeighbourList,
    /// Σ ω dt over the steps: the drum's turn, for `neighbours`.
    drum_turned: f64,
    pairs: Vec<(u32, u32)>,
    pair_scratch: Vec<(u32, u32)>,
    pub(crate) x_pred: Vec<f64>,
    pub(crate) y_pred: Vec<f64>,
    v_begin: Vec<BodyVel>,
    new_cache: Vec<(u64, f64, f64)>,
    /// Grain i's entries of `cache` are `cache[cache_start[i]..cache_start[i + 1]]`: made by
    /// `store_impulses` with the cache, emptied when the cache is remapped, and rebuilt before
    /// a use if it does not fit the grains (`index_cache`).
    cache_start: Vec<u32>,
    cache_scratch: Vec<u32>,
    /// The domain of each slot (`Domains::slot_table`).
    slot_domain: Vec<u32>,
    /// Candidate pairs per task, in the order of `pairs` (`split_pairs_by_task`).
    task_pairs: Vec<usize>,
    /// What each thread makes in `prepare_contacts`; kept so the step loop does not allocate.
    batches: Vec<contacts::ContactBatch>,
    pool: Option<rayon::ThreadPool>,
}

/// The pool of a run on `threads` threads (none for one).
fn thread_pool(threads: u32) -> Option<rayon::ThreadPool> {
    (threads > 1).then(|| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads as usize)
            .build()
            .expect("a rayon pool of a validated size")
    })
}

fn key(slot_i: u32, partner: Partner) -> u64 {
    ((slot_i as u64) << 32) | partner.code() as u64
}

impl World {
    pub fn new(params: EngineParams, grains: GrainSet) -> Self {
        let pool = thread_pool(params.threads);
        Self {
            params,
            grains,
            drum: None,
            segments: Vec::new(),
            step: 0,
            unconverged_steps: 0,
            cache: Vec::new(),
            stats: StepStats::default(),
            times: StageTimes::default(),
            contacts: ContactSet::default(),
            solver_contacts: Vec::new(),
            schedule: Schedule::default(),
            solver_workspace: solver::Workspace::default(),
            solver_path: SolverPath::default(),
            sweep: SweepOptions::default(),
            bodies: Vec::new(),
            grid: CellGrid::default(),
            neighbours: NeighbourList::default(),
            drum_turned: 0.0,
            pairs: Vec::new(),
            pair_scratch: Vec::new(),
            x_pred: Vec::new(),
            y_pred: Vec::new(),
            v_begin: Vec::new(),
            new_cache: Vec::new(),
            cache_start: Vec::new(),
            cache_scratch: Vec::new(),
            slot_domain: Vec::new(),
            task_pairs: Vec::new(),
            batches: Vec::new(),
            pool,
        }
    }

    pub fn with_drum(mut self, radius: f64, omega: f64) -> Self {
        self.drum = Some(Drum { radius, omega });
        self
    }

    pub fn with_segment(mut self, a: [f64; 2], b: [f64; 2]) -> Self {
        self.segments.push(Segment { a, b });
        self
    }

    pub fn set_drum_omega(&mut self, omega: f64) {
        if let Some(d) = self.drum.as_mut() {
            d.omega = omega;
        }
    }

    /// Runs the next steps on `threads` threads: a setting, not state (the bits do not change).
    pub fn set_threads(&mut self, threads: u32) {
        if threads != self.params.threads {
            self.params.threads = threads;
            self.pool = thread_pool(threads);
        }
    }

    pub fn set_solver_path(&mut self, path: SolverPath) {
        self.solver_path = path;
    }

    pub fn set_sweep_options(&mut self, options: SweepOptions) {
        self.sweep = options;
    }

    pub fn sweep_options(&self) -> SweepOptions {
        self.sweep
    }

    pub fn step_count(&self) -> u64 {
        self.step
    }

    /// Simulated time, s: step count × h (never accumulated, so it stays exact).
    pub fn time(&self) -> f64 {
        self.step as f64 * self.params.dt
    }

    pub fn stats(&self) -> &StepStats {
        &self.stats
    }

    pub fn stage_times(&self) -> &StageTimes {
        &self.times
    }

    /// Steps whose candidate pairs came from a grid search rather than the neighbour list.
    pub fn neighbour_searches(&self) -> u64 {
        self.neighbours.rebuilds()
    }

    pub fn unconverged_steps(&self) -> u64 {
        self.unconverged_steps
    }

    pub fn contacts(&self) -> &ContactSet {
        &self.contacts
    }

    /// The last step's sweep schedule (tasks and phases over `contacts()`).
    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    /// Advances `n` steps; stops at the first failure.
    pub fn advance(&mut self, n: u64) -> Result<(), EngineError> {
        for _ in 0..n {
            self.step()?;
        }
        Ok(())
    }

    pub fn step(&mut self) -> Result<&StepStats, EngineError> {
        let t0 = Instant::now();
        self.keep_begin_velocities();
        self.integrate_free_velocities();
        self.predict_configuration();
        self.detect();
        let t1 = Instant::now();
        self.prepare_contacts();
        self.warm_start();
        let t2 = Instant::now();
        let mut settings = self.params.solver_settings();
        settings.quad = self.sweep.quad;
        let report = match self.solver_path {
            SolverPath::Fastest => solver::solve(
                &mut self.solver_contacts,
                &mut self.bodies,
                &self.schedule,
                &settings,
                &mut self.solver_workspace,
                self.pool.as_ref(),
            ),
            SolverPath::Scalar => solver::solve_scalar(
                &mut self.solver_contacts,
                &mut self.bodies,
                &self.schedule,
                &settings,
            ),
        };
        let t3 = Instant::now();
        self.update_velocities();
        self.integrate_positions();
        self.store_impulses();
        self.step += 1;
        self.collect_stats(report.sweeps, report.converged, report.criteria);
        self.check_health()?;
        self.resort_if_due();
        let t4 = Instant::now();
        self.times.detect += (t1 - t0).as_secs_f64();
        self.times.prepare += (t2 - t1).as_secs_f64();
        self.times.solve += (t3 - t2).as_secs_f64();
        self.times.integrate += (t4 - t3).as_secs_f64();
        Ok(&self.stats)
    }

    fn keep_begin_velocities(&mut self) {
        let g = &self.grains;
        self.v_begin.clear();
        self.v_begin
            .extend((0..g.len()).map(|i| [g.vx[i], g.vy[i], g.omega[i], 0.0]));
        self.v_begin.push([0.0; 4]);
    }

    fn integrate_free_velocities(&mut self) {
        // Gravity is the only external force: v_free = v_k + h g.
        let dv = -self.params.dt * self.params.gravity;
        self.bodies.clear();
        self.bodies
            .extend(self.v_begin.iter().map(|v| [v[0], v[1] + dv, v[2], 0.0]));
        let wall = self.bodies.len() - 1;
        self.bodies[wall] = [0.0; 4];
    }

    fn predict_configuration(&mut self) {
        let a = (1.0 - self.params.theta) * self.params.dt;
        let g = &self.grains;
        self.x_pred.clear();
        self.y_pred.clear();
        self.x_pred
            .extend((0..g.len()).map(|i| g.x[i] + a * g.vx[i]));
        self.y_pred
            .extend((0..g.len()).map(|i| g.y[i] + a * g.vy[i]));
    }

    fn detect(&mut self) {
        let max_radius = self.grains.max_radius();
        // The grid of this step's positions orders the slots at a re-sort (`resort_if_due`);
        // the pairs come from the neighbour list, the same pairs a search of it would give.
        let cell = 2.0 * max_radius + self.params.alert;
        self.grid.build(&self.x_pred, &self.y_pred, cell);
        let skin = SKIN_DIAMETERS * 2.0 * max_radius;
        // The angle the drum has turned through, as far as the list needs it (any will do).
        self.drum_turned += self.drum.map_or(0.0, |d| d.omega) * self.params.dt;
        let turned = self.drum_turned;
        let (list, grid, x, y, r, alert, pairs) = (
            &mut self.neighbours,
            &self.grid,
            &self.x_pred,
            &self.y_pred,
            &self.grains.radius,
            self.params.alert,
            &mut self.pairs,
        );
        match &self.pool {
            Some(pool) => pool.install(|| {
                list.candidate_pairs(grid, x, y, r, max_radius, alert, skin, turned, true, pairs)
            }),
            None => {
                list.candidate_pairs(grid, x, y, r, max_radius, alert, skin, turned, false, pairs)
            }
        }
        self.order_pairs();
        self.split_pairs_by_task();
    }

    fn update_velocities(&mut self) {
        let g = &mut self.grains;
        for i in 0..g.len() {
            let b = self.bodies[i];
            g.vx[i] = b[0];
            g.vy[i] = b[1];
            g.omega[i] = b[2];
        }
    }

    fn integrate_positions(&mut self) {
        let h = self.params.dt;
        let (a, b) = ((1.0 - self.params.theta) * h, self.params.theta * h);
        let g = &mut self.grains;
        for i in 0..g.len() {
            let v0 = self.v_begin[i];
            g.x[i] += a * v0[0] + b * g.vx[i];
            g.y[i] += a * v0[1] + b * g.vy[i];
            g.angle[i] += a * v0[2] + b * g.omega[i];
        }
    }

    fn collect_stats(&mut self, sweeps: u32, converged: bool, criteria: Criteria) {
        if !converged {
            self.unconverged_steps += 1;
        }
        let h = self.params.dt;
        let mut torque = 0.0;
        let mut force = [0.0, 0.0];
        let mut max_overlap: f64 = 0.0;
        for k in 0..self.contacts.len() {
            max_overlap = max_overlap.max(-self.contacts.gap[k]);
            let partner = self.contacts.partner[k];
            if partner.is_wall() {
                let (nx, ny) = (self.contacts.nx[k], self.contacts.ny[k]);
                let (r_n, r_t) = (self.contacts.r_n[k], self.contacts.r_t[k]);
                let f = [(r_n * nx - r_t * ny) / h, (r_n * ny + r_t * nx) / h];
                force[0] += f[0];
                force[1] += f[1];
                if partner == Partner::Drum {
                    torque += self.contacts.cx[k] * f[1] - self.contacts.cy[k] * f[0];
                }
            }
        }
        let omega = self.drum.map_or(0.0, |d| d.omega);
        self.stats = StepStats {
            step: self.step,
            time: self.time(),
            candidate_contacts: self.stats.candidate_contacts,
            active_contacts: self.contacts.len() as u32,
            sweeps,
            converged,
            mean_dv_or: criteria.mean_dv_or,
            quad_dv: criteria.quad_dv,
            quad_dvr: criteria.quad_dvr,
            max_overlap,
            kinetic_energy: self.grains.kinetic_energy(),
            wall_torque: torque,
            wall_power: torque * omega,
            wall_force: force,
        };
    }

    fn check_health(&self) -> Result<(), EngineError> {
        let g = &self.grains;
        let fail = |message: String| {
            Err(EngineError {
                step: self.step,
                message,
            })
        };
        let vmax2 = self.params.max_speed * self.params.max_speed;
        for i in 0..g.len() {
            let id = g.id[i];
            let values = [g.x[i], g.y[i], g.vx[i], g.vy[i], g.omega[i]];
            if values.iter().any(|v| !v.is_finite()) {
                return fail(format!(
                    "grain {id} has a non-finite state (x={}, y={}, vx={}, vy={}, omega={}): \
                     solver breakdown",
                    values[0], values[1], values[2], values[3], values[4]
                ));
            }
            let v2 = g.vx[i] * g.vx[i] + g.vy[i] * g.vy[i];
            if v2 > vmax2 {
                return fail(format!(
                    "grain {id} moves at {:.3} m/s, beyond solver.max_speed = {} m/s",
                    v2.sqrt(),
                    self.params.max_speed
                ));
            }
            if let Some(drum) = &self.drum {
                let dist = (g.x[i] * g.x[i] + g.y[i] * g.y[i]).sqrt();
                if dist > drum.radius {
                    return fail(format!(
                        "grain {id} left the drum: its centre is {dist:.6} m from the axis, \
                         radius {} m",
                        drum.radius
                    ));
                }
            }
        }
        Ok(())
    }

    fn resort_if_due(&mut self) {
        let every = self.params.resort_every as u64;
        if every == 0 || !self.step.is_multiple_of(every) || self.grains.len() < 2 {
            return;
        }
        let cells = self.grid.cell_of();
        if cells.len() != self.grains.len() {
            return;
        }
        let mut order: Vec<u32> = (0..self.grains.len() as u32).collect();
        order.sort_by_key(|&s| (cells[s as usize], s));
        self.apply_order(&order);
    }

    /// Moves slot `order[k]` to slot `k` and remaps the warm-start cache.
    pub(crate) fn apply_order(&mut self, order: &[u32]) {
        let mut new_slot = vec![0u32; order.len()];
        for (k, &old) in order.iter().enumerate() {
            new_slot[old as usize] = k as u32;
        }
        self.grains.permute(order);
        let n_seg = self.segments.len() as u32;
        for e in self.cache.iter_mut() {
            let i = new_slot[(e.0 >> 32) as usize];
            let partner = match Partner::from_code(e.0 as u32, n_seg) {
                Partner::Grain(j) => Partner::Grain(new_slot[j as usize]),
                wall => wall,
            };
            // A pair keeps (R_n, R_t) when its two ends swap: n and t both flip sign.
            e.0 = match partner {
                Partner::Grain(j) if j < i => key(j, Partner::Grain(i)),
                _ => key(i, partner),
            };
        }
        self.cache.sort_unstable_by_key(|e| e.0);
        self.cache_start.clear();
        // The last step's contacts now refer to old slots: remap them too.
        for k in 0..self.contacts.len() {
            self.contacts.slot_i[k] = new_slot[self.contacts.slot_i[k] as usize];
            if let Partner::Grain(j) = self.contacts.partner[k] {
                self.contacts.partner[k] = Partner::Grain(new_slot[j as usize]);
            }
        }
        let xp: Vec<f64> = order.iter().map(|&s| self.x_pred[s as usize]).collect();
        let yp: Vec<f64> = order.iter().map(|&s| self.y_pred[s as usize]).collect();
        self.x_pred = xp;
        self.y_pred = yp;
    }
}
