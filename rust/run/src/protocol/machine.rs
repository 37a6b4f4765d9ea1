//! The state machine of a run: settle → transient → recording → done, stepping the engine,
//! writing frames and stats rows, closing parts and checkpointing; [`run`] starts or resumes it.

use std::fs;
use std::path::{Path, PathBuf};
use std::time::Instant;

use super::checkpoint::{
    decode_checkpoint, decode_checkpoint_under, encode_checkpoint, identity, Identity,
};
use super::cleanup::clean_run_files;
use super::plan::{run_metadata, Phase, Plan, RunSpec};
use super::position::{Position, RowAcc};
use super::summary::{
    summary, BranchPoint, PhaseTotals, RunOutcome, RunSummary, SettleSummary, TableTotals, Timings,
};
use crate::error::{Error, Result};
use crate::packing::{build_world, SettleCriterion};
use crate::records::{write_atomic, ContactColumns, GrainColumns, ParquetSink, StatsRow, Table};
use drumrheo_engine::{ContactRecords, GrainRecords, World};

/// A progress report; the callback answers whether to go on.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    pub phase: Phase,
    /// Steps done in this run (settling included).
    pub step: u64,
    /// Steps the run will take: exact once settled; before, the settling bound is assumed.
    pub total_steps: u64,
    pub frames: u32,
    pub n_frames: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Control {
    Continue,
    Stop,
}

/// The open part files of the recording.
struct Sinks {
    grains: ParquetSink,
    contacts: Option<ParquetSink>,
    rows: u64,
    contact_rows: u64,
}

/// One run: everything a step loop needs, borrowed from nothing.
struct Runner<'a> {
    spec: &'a RunSpec,
    plan: Plan,
    pos: Position,
    world: World,
    metadata: String,
    ckpt_path: PathBuf,
    sinks: Option<Sinks>,
    grain_buf: GrainRecords,
    contact_buf: ContactRecords,
    n_grains: f64,
}

impl Runner<'_> {
    fn write_checkpoint(&mut self, with_state: bool) -> Result<()> {
        let t0 = Instant::now();
        let bytes = encode_checkpoint(&self.pos, with_state.then_some(&self.world));
        if let Some(dir) = self.ckpt_path.parent() {
            fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
        }
        write_atomic(&self.ckpt_path, &bytes).map_err(|e| Error::io(&self.ckpt_path, e))?;
        self.pos.timings.checkpoint_s += t0.elapsed().as_secs_f64();
        Ok(())
    }

    /// Pushes a stats row of the current step and resets the accumulators.
    fn stats_row(&mut self, frame: i32, phase: Phase) {
        let s = *self.world.stats();
        let acc = std::mem::take(&mut self.pos.acc);
        self.pos.pending_stats.push(StatsRow {
            frame,
            step: self.world.step_count(),
            t: self.world.time(),
            phase,
            kinetic_energy: s.kinetic_energy,
            active_contacts: s.active_contacts,
            candidate_contacts: s.candidate_contacts,
            sweeps_mean: if acc.steps > 0 {
                acc.sweeps_sum as f64 / acc.steps as f64
            } else {
                0.0
            },
            sweeps_max: acc.sweeps_max,
            unconverged_steps: acc.unconverged,
            max_overlap_d: acc.max_overlap / self.plan.mean_diameter,
            wall_torque: s.wall_torque,
            wall_power: s.wall_power,
            surface_angle_deg: self.world.surface_angle_deg(),
        });
    }

    fn step(&mut self) -> Result<()> {
        let stats = *self.world.step()?;
        self.pos.acc.add(&stats);
        let d = self.plan.mean_diameter;
        match self.pos.phase {
            Phase::Settling => self.pos.settling.add(&stats, d),
            Phase::Transient => self.pos.transient.add(&stats, d),
            _ => self.pos.recording.add(&stats, d),
        }
        Ok(())
    }

    fn open_sinks(&mut self) -> Result<()> {
        let (paths, part) = (&self.spec.paths, self.pos.part);
        let rg = self.plan.frames_per_row_group;
        let grains = ParquetSink::create(
            &paths.part(Table::Grains, part),
            Table::Grains,
            &self.metadata,
            rg,
        )?;
        let contacts = if self.spec.contacts {
            Some(ParquetSink::create(
                &paths.part(Table::Contacts, part),
                Table::Contacts,
                &self.metadata,
                rg,
            )?)
        } else {
            None
        };
        self.sinks = Some(Sinks {
            grains,
            contacts,
            rows: 0,
            contact_rows: 0,
        });
        Ok(())
    }

    fn write_frame(&mut self, frame: u32) -> Result<()> {
        if self.sinks.is_none() {
            self.open_sinks()?;
        }
        let t = self.world.time();
        self.world.grain_records(&mut self.grain_buf);
        let g = &self.grain_buf;
        let cols = GrainColumns {
            radius: &g.radius,
            x: &g.x,
            y: &g.y,
            vx: &g.vx,
            vy: &g.vy,
            omega: &g.omega,
            sxx: &g.sxx,
            sxy: &g.sxy,
            syx: &g.syx,
            syy: &g.syy,
            n_contacts: &g.n_contacts,
        };
        let sinks = self.sinks.as_mut().expect("opened above");
        let result = sinks.grains.write_grains(frame, t, &cols);
        sinks.rows += g.radius.len() as u64;
        result?;
        if self.spec.contacts {
            self.world.contact_records(&mut self.contact_buf);
            let c = &self.contact_buf;
            let cols = ContactColumns {
                i: &c.i,
                j: &c.j,
                cx: &c.cx,
                cy: &c.cy,
                nx: &c.nx,
                ny: &c.ny,
                gap: &c.gap,
                rn: &c.f_n,
                rt: &c.f_t,
                status: &c.status,
            };
            let sinks = self.sinks.as_mut().expect("opened above");
            sinks.contact_rows += c.i.len() as u64;
            let sink = sinks.contacts.as_mut().expect("contacts sink when asked");
            sink.write_contacts(frame, &cols)?;
        }
        Ok(())
    }

    /// Closes the open part of every table, then checkpoints (phase `done` after the last).
    fn close_part(&mut self) -> Result<()> {
        let part = self.pos.part;
        if let Some(sinks) = self.sinks.take() {
            let bytes = sinks.grains.finish()?;
            self.pos.grains.parts += 1;
            self.pos.grains.rows += sinks.rows;
            self.pos.grains.bytes += bytes;
            if let Some(c) = sinks.contacts {
                let bytes = c.finish()?;
                self.pos.contacts.parts += 1;
                self.pos.contacts.rows += sinks.contact_rows;
                self.pos.contacts.bytes += bytes;
            }
        }
        let rows = self.pos.pending_stats.len();
        let mut stats = ParquetSink::create(
            &self.spec.paths.part(Table::Stats, part),
            Table::Stats,
            &self.metadata,
            rows.max(1),
        )?;
        for rec in &self.pos.pending_stats {
            stats.write_stats(rec)?;
        }
        let bytes = stats.finish()?;
        self.pos.stats.parts += 1;
        self.pos.stats.rows += rows as u64;
        self.pos.stats.bytes += bytes;
        self.pos.pending_stats.clear();
        self.pos.part += 1;
        if self.pos.frames >= self.plan.n_frames {
            self.pos.phase = Phase::Done;
            self.write_checkpoint(false)
        } else {
            self.write_checkpoint(true)
        }
    }

    fn summary(&self, already_done: bool) -> RunSummary {
        summary(
            self.spec,
            &self.plan,
            &self.pos,
            self.n_grains as u32,
            already_done,
        )
    }

    fn progress(&self) -> Progress {
        Progress {
            phase: self.pos.phase,
            step: self.world.step_count(),
            total_steps: self.plan.total_steps(&self.pos),
            frames: self.pos.frames,
            n_frames: self.plan.n_frames,
        }
    }

    /// Steps until the run is done or the callback says stop.
    fn drive(&mut self, on_progress: &mut dyn FnMut(&Progress) -> Control) -> Result<bool> {
        let mut last_report = Instant::now();
        let mut last_ckpt = Instant::now();
        let mut phase_start = Instant::now();
        if on_progress(&self.progress()) == Control::Stop {
            return Ok(false);
        }
        while self.pos.phase != Phase::Done {
            match self.pos.phase {
                Phase::Settling => {
                    self.step()?;
                    let k = self.world.step_count();
                    let ke = self.world.stats().kinetic_energy / self.n_grains;
                    let settled = k >= self.plan.settle_min_steps && ke < self.pos.settle_threshold;
                    let done = settled || k >= self.plan.settle_max_steps;
                    if done || k.is_multiple_of(self.plan.steps_per_frame) {
                        self.stats_row(-1, Phase::Settling);
                    }
                    if done {
                        self.pos.settle = SettleSummary {
                            steps: k,
                            time: self.world.time(),
                            mean_kinetic_energy: ke,
                            settled,
                        };
                        self.pos.timings.settling_s += phase_start.elapsed().as_secs_f64();
                        phase_start = Instant::now();
                        self.pos.phase = Phase::Transient;
                        self.pos.transient_start = k;
                        self.world.set_drum_omega(self.plan.omega);
                    }
                }
                Phase::Transient => {
                    if self.world.step_count() - self.pos.transient_start
                        < self.plan.transient_steps
                    {
                        self.step()?;
                        let j = self.world.step_count() - self.pos.transient_start;
                        if j == self.plan.transient_steps
                            || j.is_multiple_of(self.plan.steps_per_frame)
                        {
                            self.stats_row(-1, Phase::Transient);
                        }
                    }
                    if self.world.step_count() - self.pos.transient_start
                        >= self.plan.transient_steps
                    {
                        self.pos.timings.transient_s += phase_start.elapsed().as_secs_f64();
                        phase_start = Instant::now();
                        self.pos.phase = Phase::Recording;
                        self.pos.recording_start = self.world.step_count();
                        self.write_checkpoint(true)?;
                        last_ckpt = Instant::now();
                    }
                }
                Phase::Recording => {
                    self.step()?;
                    let j = self.world.step_count() - self.pos.recording_start;
                    if j.is_multiple_of(self.plan.steps_per_frame) {
                        let frame = (j / self.plan.steps_per_frame - 1) as u32;
                        let t0 = Instant::now();
                        self.write_frame(frame)?;
                        self.stats_row(frame as i32, Phase::Recording);
                        self.pos.frames = frame + 1;
                        let f = self.pos.frames;
                        if f.is_multiple_of(self.plan.frames_per_part) || f == self.plan.n_frames {
                            if f == self.plan.n_frames {
                                self.pos.timings.recording_s += phase_start.elapsed().as_secs_f64();
                                phase_start = Instant::now();
                            }
                            self.close_part()?;
                        }
                        self.pos.timings.writing_s += t0.elapsed().as_secs_f64();
                    }
                }
                Phase::Done => unreachable!("loop condition"),
            }
            let pre_recording = matches!(self.pos.phase, Phase::Settling | Phase::Transient);
            if pre_recording && last_ckpt.elapsed() >= self.plan.checkpoint_every {
                self.add_phase_time(&mut phase_start);
                self.write_checkpoint(true)?;
                last_ckpt = Instant::now();
            }
            if self.pos.phase != Phase::Done && last_report.elapsed() >= self.spec.progress_interval
            {
                last_report = Instant::now();
                if on_progress(&self.progress()) == Control::Stop {
                    self.add_phase_time(&mut phase_start);
                    return Ok(false);
                }
            }
        }
        on_progress(&self.progress());
        Ok(true)
    }

    /// Books the wall time since `since` to the current phase (before a checkpoint or a stop).
    fn add_phase_time(&mut self, since: &mut Instant) {
        let dt = since.elapsed().as_secs_f64();
        *since = Instant::now();
        match self.pos.phase {
            Phase::Settling => self.pos.timings.settling_s += dt,
            Phase::Transient => self.pos.timings.transient_s += dt,
            Phase::Recording => self.pos.timings.recording_s += dt,
            Phase::Done => {}
        }
    }
}

/// The position and world a run branched from `source` starts with: the source's transient
/// state continued under this run's contact law and solver, stamped with this run's identity and
/// file metadata (its records say what solved them). Refused, naming the source: a checkpoint
/// outside the transient (the recording must be made by one solver), of another drum, protocol,
/// speed, run or seed, or of another time step (the step counts of the plan would not match).
fn branch(spec: &RunSpec, source: &Path, wanted: &Identity) -> Result<(Position, Option<World>)> {
    let bytes = fs::read(source).map_err(|e| Error::io(source, e))?;
    let (mut pos, world) = decode_checkpoint_under(&bytes, source, &spec.config)?;
    let refuse = |message: String| Error::Checkpoint {
        path: source.to_path_buf(),
        message: format!("cannot branch from it: {message}"),
    };
    let world = match world {
        Some(world) if pos.phase == Phase::Transient => world,
        _ => {
            return Err(refuse(format!(
                "taken in phase {}, a branch starts from the transient",
                pos.phase.as_str()
            )))
        }
    };
    if !pos.identity.same_run_but_solver(wanted) {
        return Err(refuse(
            "it belongs to another drum, grains, contact law, protocol, speed, run or seed \
             (a branch may change [solver] only)"
                .into(),
        ));
    }
    let source_dt = pos.identity.config["solver"]["dt"].as_f64();
    if source_dt != Some(spec.config.solver.dt) {
        return Err(Error::bad_field(
            "solver.dt",
            spec.config.solver.dt,
            &format!(
                "{}, the time step of the checkpoint branched from ({})",
                source_dt.map_or("unknown".into(), |dt| dt.to_string()),
                source.display()
            ),
        ));
    }
    pos.branched_from = Some(BranchPoint {
        checkpoint: source.display().to_string(),
        step: world.step_count(),
        solver: pos.identity.config["solver"].clone(),
    });
    pos.identity = wanted.clone();
    pos.metadata = run_metadata(spec, &world)?;
    Ok((pos, Some(world)))
}

/// Runs (or resumes from its checkpoint) one run of the protocol, writing its parts and
/// checkpoint where `spec.paths` says. The caller writes the run manifest after a completed run
/// and then removes the checkpoint. Every error is named after the run (`spec.label`).
pub fn run(spec: &RunSpec, on_progress: impl FnMut(&Progress) -> Control) -> Result<RunOutcome> {
    start(spec, on_progress).map_err(|e| e.in_run(&spec.label))
}

fn start(spec: &RunSpec, mut on_progress: impl FnMut(&Progress) -> Control) -> Result<RunOutcome> {
    let plan = Plan::new(spec)?;
    let ckpt_path = spec.paths.checkpoint.clone();
    let wanted = identity(spec);
    let resumed = match fs::read(&ckpt_path) {
        Ok(bytes) => {
            let (pos, world) = decode_checkpoint(&bytes, &ckpt_path)?;
            if !pos.identity.same_run(&wanted) {
                let what = if pos.identity.contacts != wanted.contacts {
                    "was recorded with a different --contacts setting"
                } else {
                    "belongs to another config or seed"
                };
                return Err(Error::Checkpoint {
                    path: ckpt_path,
                    message: format!("{what}; rerun with --overwrite to start this run again"),
                });
            }
            Some((pos, world))
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => match &spec.branch_from {
            Some(source) => Some(branch(spec, source, &wanted)?),
            None => None,
        },
        Err(e) => return Err(Error::io(&ckpt_path, e)),
    };
    let (pos, world) = match resumed {
        Some((pos, world)) => {
            clean_run_files(&spec.paths, pos.part)?;
            let world = match world {
                Some(mut w) => {
                    w.set_threads(spec.threads);
                    w
                }
                None => {
                    // Phase `done`: nothing left to step, only the summary to report.
                    let mut c = spec.config.clone();
                    c.solver.threads = 1;
                    build_world(&c, spec.seed)?
                }
            };
            (pos, world)
        }
        None => {
            clean_run_files(&spec.paths, 0)?;
            let mut c = spec.config.clone();
            c.solver.threads = spec.threads;
            let world = build_world(&c, spec.seed)?;
            let settle_threshold = SettleCriterion::new(&world, &spec.config).threshold;
            let pos = Position {
                identity: wanted,
                phase: Phase::Settling,
                settle_threshold,
                settle: SettleSummary::default(),
                transient_start: 0,
                recording_start: 0,
                frames: 0,
                part: 0,
                acc: RowAcc::default(),
                pending_stats: Vec::new(),
                settling: PhaseTotals::default(),
                transient: PhaseTotals::default(),
                recording: PhaseTotals::default(),
                grains: TableTotals::default(),
                contacts: TableTotals::default(),
                stats: TableTotals::default(),
                timings: Timings::default(),
                metadata: run_metadata(spec, &world)?,
                branched_from: None,
            };
            (pos, world)
        }
    };
    let metadata = pos.metadata.clone();
    let n_grains = world.grains.len().max(1) as f64;
    let mut runner = Runner {
        spec,
        plan,
        pos,
        world,
        metadata,
        ckpt_path,
        sinks: None,
        grain_buf: GrainRecords::default(),
        contact_buf: ContactRecords::default(),
        n_grains,
    };
    if runner.pos.phase == Phase::Done {
        return Ok(RunOutcome::Completed(Box::new(runner.summary(true))));
    }
    runner.pos.timings.sessions += 1;
    let finished = runner.drive(&mut on_progress)?;
    if finished {
        return Ok(RunOutcome::Completed(Box::new(runner.summary(false))));
    }
    // Stopped: the open part's `.tmp` files go with their sinks; before the recording the
    // current position is worth a checkpoint (it costs milliseconds), during it the last part
    // close is where a resume starts.
    runner.sinks = None;
    if matches!(runner.pos.phase, Phase::Settling | Phase::Transient) {
        runner.write_checkpoint(true)?;
    }
    Ok(RunOutcome::Interrupted {
        phase: runner.pos.phase,
        step: runner.world.step_count(),
        frames: runner.pos.frames,
        summary: Box::new(runner.summary(false)),
    })
}
