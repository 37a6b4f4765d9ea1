//! Engine benchmark: the paper drum after settling, at 6 rpm, at LMGC90-comparable settings
//! (dt = 1e-3 s, Quad tol 1e-4, check every 10, up to 1000 sweeps) and at the paper preset;
//! `lmgc1000` is LMGC90's reference drum (1000 disks, R = 0.08395 m, 4 rpm) at the same settings.
//!
//! `cargo bench --bench engine [-- quick|quickp|lmgc|lmgc1000|paper] [--seconds S | --steps N]
//! [--spinup S]`
//! Prints wall seconds per simulated second, sweeps per step, active contacts, ns per
//! active-contact update, overlaps (mean / p99 / max, % of d), peak RSS, and ratios against
//! the LMGC90 figures measured on this machine (docs/physics.md §7). The settled and spun-up state
//! is cached under benchmarks/out/ so repeated runs skip the set-up.

use std::path::PathBuf;
use std::time::Instant;

use drumrheo_engine::broad_phase::CellGrid;
use drumrheo_engine::solver::QuadDefinition;
use drumrheo_engine::world::{Activation, SweepOptions, SweepOrder};
use drumrheo_engine::World;
use drumrheo_run::packing::{build_world, settle};
use drumrheo_run::{state_file, DrumConfig};

const LMGC90_SWEEPS_PER_STEP: f64 = 680.0;
const LMGC90_WALL_S_PER_SIM_S: f64 = 1160.0;
const LMGC90_NS_PER_CONTACT_SWEEP: f64 = 100.0;

fn peak_rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find(|l| l.starts_with("VmHWM:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// Overlaps at the end of the step, % of d: every overlapping grain pair and grain–drum pair at
/// q_{k+1} (the positions a record holds), whatever the solver saw at q̃.
fn end_of_step_overlaps(w: &World, grid: &mut CellGrid, pairs: &mut Vec<(u32, u32)>) -> Vec<f64> {
    let g = &w.grains;
    let d = w.params.mean_diameter;
    grid.build(&g.x, &g.y, 2.0 * g.max_radius());
    grid.candidate_pairs(&g.x, &g.y, &g.radius, 0.0, false, pairs);
    let mut out: Vec<f64> = pairs
        .iter()
        .map(|&(i, j)| {
            let (i, j) = (i as usize, j as usize);
            let dist = ((g.x[i] - g.x[j]).powi(2) + (g.y[i] - g.y[j]).powi(2)).sqrt();
            (g.radius[i] + g.radius[j] - dist) / d * 100.0
        })
        .filter(|&o| o > 0.0)
        .collect();
    if let Some(drum) = &w.drum {
        out.extend((0..g.len()).filter_map(|i| {
            let o = (g.x[i].hypot(g.y[i]) + g.radius[i] - drum.radius) / d * 100.0;
            (o > 0.0).then_some(o)
        }));
    }
    out
}

/// Mean, p99 and max of a sample, sorting it.
fn spread(v: &mut [f64]) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
    let p99 = v.get(v.len() * 99 / 100).copied().unwrap_or(0.0);
    (mean, p99, v.last().copied().unwrap_or(0.0))
}

fn config_for(mode: &str) -> DrumConfig {
    let small = mode.starts_with("quick");
    let mut c = DrumConfig::preset(if small { "quick" } else { "paper" }).unwrap();
    c.drum.rpm = vec![6.0];
    if mode == "lmgc1000" {
        // The LMGC90 reference run (/work/shared/reference): same fill, 1000 disks, 4 rpm.
        c.grains.n = Some(1000);
        c.drum.radius = 0.08395;
        c.drum.rpm = vec![4.0];
    }
    if mode == "quickp" {
        c.solver.tol = 1.666e-4;
        c.solver.check_every = 10;
        c.solver.max_checks = 1000;
    } else if mode != "paper" {
        c.solver.dt = 1e-3;
        c.solver.tol = 1e-4;
        c.solver.check_every = 10;
        c.solver.max_checks = 100;
    }
    c.protocol.n_frames = 10;
    c.validated().unwrap()
}

/// The settled and spun-up world, from the cache if there. `prep_checks` (0: the mode's own) caps
/// the solver during settling and spin-up, so a state can be prepared with converged steps.
/// `activation` is in force from the deposit on (the default's files keep their names).
fn prepared(
    mode: &str,
    config: &DrumConfig,
    spinup: f64,
    prep_checks: u32,
    activation: Activation,
) -> World {
    let dir = PathBuf::from("benchmarks/out");
    std::fs::create_dir_all(&dir).unwrap();
    let tag = match activation {
        Activation::PredictedGap => String::new(),
        other => format!("-{}", other.name()),
    };
    let name = match prep_checks {
        0 => format!("engine-{mode}-spinup{spinup}{tag}.state"),
        m => format!("engine-{mode}-spinup{spinup}-prepchecks{m}{tag}.state"),
    };
    let path = dir.join(name);
    if let Ok(bytes) = std::fs::read(&path) {
        if let Ok(w) = state_file::restore(&bytes) {
            // A state cached before the mode's drum changed (a preset edited since) is made
            // again, not measured.
            let same_drum = w.grains.len() == config.n_grains() as usize
                && w.drum.as_ref().map(|d| d.radius) == Some(config.drum.radius);
            if same_drum {
                eprintln!("restored {}", path.display());
                return w;
            }
            eprintln!(
                "{} holds another drum ({} grains): made again",
                path.display(),
                w.grains.len()
            );
        }
    }
    let t0 = Instant::now();
    let mut w = build_world(config, 1).unwrap();
    w.params.activation = activation;
    if prep_checks > 0 {
        w.params.max_checks = prep_checks;
    }
    let s = settle(&mut w, config, |_| true).unwrap();
    eprintln!(
        "settled {} grains in {:.2} s simulated ({:.0} s wall), settled = {}",
        w.grains.len(),
        s.time,
        t0.elapsed().as_secs_f64(),
        s.settled
    );
    w.set_drum_omega(DrumConfig::omega(config.drum.rpm[0]));
    let steps = (spinup / config.solver.dt).round() as u64;
    let t1 = Instant::now();
    for k in 0..steps {
        w.step().unwrap();
        if k % 200 == 0 {
            eprintln!(
                "  spin-up t = {:.2} s: sweeps {} active {} angle {:.1}°",
                k as f64 * config.solver.dt,
                w.stats().sweeps,
                w.stats().active_contacts,
                w.surface_angle_deg()
            );
        }
    }
    eprintln!(
        "spun up {spinup} s in {:.0} s wall",
        t1.elapsed().as_secs_f64()
    );
    w.params.max_checks = config.solver.max_checks;
    std::fs::write(&path, state_file::save(&w)).unwrap();
    w
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    if args.iter().any(|a| a == "--help" || a == "-h") {
        println!(
            "cargo bench --bench engine -- [quick|quickp|lmgc|lmgc1000|paper]... \
             [--seconds S (0.5) | --steps N] [--spinup S (1)] \
             [--order bottomup|topdown|shuffled] [--streams K] [--walls-last] [--cold] \
             [--quad after|lmgc90] [--max-checks M] [--relax W] [--trace] \
             [--prep-max-checks M] [--e-n E] [--activation predicted|gap|closing] \
             [--prep-activation predicted|gap|closing] [--state FILE] [--threads T (1)] \
             [--domains D (the engine's choice)] [--chebyshev RHO] [--check-every K]"
        );
        return;
    }
    let text = |flag: &str| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|k| args.get(k + 1))
            .map(String::as_str)
    };
    let has = |flag: &str| args.iter().any(|a| a == flag);
    let value = |flag: &str, default: f64| {
        args.iter()
            .position(|a| a == flag)
            .and_then(|k| args.get(k + 1))
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    let modes: Vec<&str> = {
        let named: Vec<&str> = args
            .iter()
            .map(String::as_str)
            .filter(|a| ["quick", "quickp", "lmgc", "lmgc1000", "paper"].contains(a))
            .collect();
        if named.is_empty() {
            vec!["lmgc", "paper"]
        } else {
            named
        }
    };
    let seconds = value("--seconds", 0.5);
    let spinup = value("--spinup", 1.0);
    for mode in modes {
        let config = config_for(mode);
        let prep_checks = value("--prep-max-checks", 0.0) as u32;
        let activation_of = |flag: &str| {
            text(flag).map(|name| match name {
                "predicted" => Activation::PredictedGap,
                "gap" => Activation::GapTerm,
                "closing" => Activation::ClosingGap,
                other => panic!("{flag} {other}: predicted, gap or closing"),
            })
        };
        let activation = activation_of("--activation").unwrap_or_default();
        // --prep-activation: the activation of the deposit and spin-up, if not --activation's.
        let prep_activation = activation_of("--prep-activation").unwrap_or(activation);
        let mut w = match text("--state") {
            Some(path) => {
                let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("--state {path}: {e}"));
                eprintln!("restored {path}");
                state_file::restore(&bytes).unwrap()
            }
            None => prepared(mode, &config, spinup, prep_checks, prep_activation),
        };
        w.params.activation = activation;
        let defaults = SweepOptions::default();
        let options = SweepOptions {
            order: match text("--order") {
                Some("topdown") => SweepOrder::TopDown,
                Some("shuffled") => SweepOrder::Shuffled,
                Some("bottomup") | None => SweepOrder::BottomUp,
                Some(other) => panic!("--order {other}: bottomup, topdown or shuffled"),
            },
            streams: value("--streams", defaults.streams as f64) as u32,
            walls_last: has("--walls-last"),
            warm_start: !has("--cold"),
            quad: match text("--quad") {
                Some("lmgc90") => QuadDefinition::Lmgc90,
                Some("after") | None => QuadDefinition::AfterSolve,
                Some(other) => panic!("--quad {other}: after or lmgc90"),
            },
            domains: text("--domains").map(|d| d.parse().expect("--domains D: a count")),
        };
        w.set_sweep_options(options);
        w.set_threads(value("--threads", 1.0) as u32);
        w.params.max_checks = value("--max-checks", w.params.max_checks as f64) as u32;
        w.params.relaxation = value("--relax", w.params.relaxation);
        w.params.check_every = value("--check-every", w.params.check_every as f64) as u32;
        w.params.chebyshev_rho = value("--chebyshev", w.params.chebyshev_rho);
        // Restitution override, for diagnosis only (the presets' e_n is the physics).
        w.params.e_n = value("--e-n", w.params.e_n);
        w.params.e_n_wall = value("--e-n", w.params.e_n_wall);
        let trace = has("--trace");
        eprintln!(
            "{options:?}, {} threads, {:?}, max_checks {}, relaxation {}, e_n {} / wall {}",
            w.params.threads,
            w.params.activation,
            w.params.max_checks,
            w.params.relaxation,
            w.params.e_n,
            w.params.e_n_wall
        );
        let steps = match value("--steps", 0.0) {
            n if n > 0.0 => n as u64,
            _ => (seconds / w.params.dt).round() as u64,
        };
        // The world's own settings: a --state keeps those it was saved with.
        let seconds = steps as f64 * w.params.dt;
        let (mut sweeps, mut active, mut updates, mut unconverged) = (0u64, 0u64, 0f64, 0u64);
        let mut overlaps: Vec<f64> = Vec::new();
        let mut end_overlaps: Vec<f64> = Vec::new();
        let (mut grid, mut end_pairs) = (CellGrid::default(), Vec::new());
        let mut step_sweeps: Vec<f64> = Vec::new();
        let (mut closed, mut carrying) = (0u64, 0u64);
        let mut no_impulse = 0u64;
        let times_before = *w.stage_times();
        let solve_before = times_before.solve;
        let searches_before = w.neighbour_searches();
        // Contacts per phase of the schedule, summed over the steps.
        let mut phase_contacts: Vec<f64> = Vec::new();
        let mut t0 = Instant::now();
        for k in 0..steps {
            let s = *w.step().unwrap();
            sweeps += s.sweeps as u64;
            active += s.active_contacts as u64;
            updates += s.sweeps as f64 * s.active_contacts as f64;
            unconverged += u64::from(!s.converged);
            step_sweeps.push(s.sweeps as f64);
            let schedule = w.schedule();
            phase_contacts.resize(phase_contacts.len().max(schedule.phases()), 0.0);
            for (p, sum) in phase_contacts
                .iter_mut()
                .enumerate()
                .take(schedule.phases())
            {
                *sum += schedule
                    .phase(p)
                    .map(|t| schedule.task(t).len())
                    .sum::<usize>() as f64;
            }
            closed += w.contacts().gap.iter().filter(|&&g| g <= 0.0).count() as u64;
            carrying += w.contacts().r_n.iter().filter(|&&r| r > 0.0).count() as u64;
            if trace {
                eprintln!(
                    "step {k}: sweeps {} converged {} QuadDV {:.3} QuadDVR {:.3} MeanDVoR {:.3}",
                    s.sweeps, s.converged, s.quad_dv, s.quad_dvr, s.mean_dv_or
                );
            }
            // Every 10th step is plenty for the distribution and keeps RSS the engine's own.
            if k % 10 != 0 {
                continue;
            }
            // Contacts closed at q̃ (all the active ones with the default activation).
            let c = w.contacts();
            let d = w.params.mean_diameter;
            for (g, r) in c.gap.iter().zip(&c.r_n) {
                if *g <= 0.0 {
                    no_impulse += u64::from(*r == 0.0);
                    overlaps.push(-g / d * 100.0);
                }
            }
            let t_overlaps = Instant::now();
            end_overlaps.extend(end_of_step_overlaps(&w, &mut grid, &mut end_pairs));
            // Not the engine's time: keep it out of the wall clock.
            t0 -= t_overlaps.elapsed();
        }
        let wall = t0.elapsed().as_secs_f64();
        let solve = w.stage_times().solve - solve_before;
        let (mean_ov, p99, max_ov) = spread(&mut overlaps);
        let (end_mean, end_p99, end_max) = spread(&mut end_overlaps);
        step_sweeps.sort_by(f64::total_cmp);
        let median_sweeps = step_sweeps
            .get(step_sweeps.len() / 2)
            .copied()
            .unwrap_or(0.0);
        let per_sim_s = wall / seconds;
        let ns_update = solve * 1e9 / updates.max(1.0);
        let sweeps_step = sweeps as f64 / steps as f64;
        println!(
            "== {mode}: {} grains, {:.3} rpm, dt = {} s, tol = {}, check every {}, \
                  <= {} sweeps, {} steps measured from {}, {:?}, {} threads, {} domains",
            w.grains.len(),
            w.drum
                .map_or(0.0, |d| d.omega * 30.0 / std::f64::consts::PI),
            w.params.dt,
            w.params.tol,
            w.params.check_every,
            w.params.check_every * w.params.max_checks,
            steps,
            text("--state").map_or(format!("{spinup} s of rotation"), str::to_string),
            w.params.activation,
            w.params.threads,
            w.sweep_domains()
        );
        println!("wall seconds per simulated second : {per_sim_s:.1}");
        println!("sweeps per step mean / median     : {sweeps_step:.1} / {median_sweeps:.0}");
        println!(
            "active contacts (mean)            : {:.0} ({:.2} per grain)",
            active as f64 / steps as f64,
            active as f64 / steps as f64 / w.grains.len() as f64
        );
        println!(
            "closed at q~ / carrying r_n > 0   : {:.0} / {:.0}",
            closed as f64 / steps as f64,
            carrying as f64 / steps as f64
        );
        println!("ns per active-contact update      : {ns_update:.2} (solver stage only)");
        println!(
            "solver share of step time         : {:.0} %",
            100.0 * solve / wall
        );
        let times = w.stage_times();
        let per_step = |now: f64, before: f64| (now - before) * 1e3 / steps as f64;
        println!(
            "ms per step detect / prepare / solve / integrate : {:.2} / {:.2} / {:.2} / {:.2}",
            per_step(times.detect, times_before.detect),
            per_step(times.prepare, times_before.prepare),
            per_step(times.solve, times_before.solve),
            per_step(times.integrate, times_before.integrate)
        );
        let all: f64 = phase_contacts.iter().sum();
        let shares: Vec<String> = phase_contacts
            .iter()
            .map(|c| format!("{:.1}", 100.0 * c / all.max(1.0)))
            .collect();
        println!(
            "contacts per phase, %             : {} (domains, even boundaries, odd, rest)",
            shares.join(" / ")
        );
        println!("unconverged steps                 : {unconverged} of {steps}");
        println!(
            "steps with a grid search          : {} of {steps} (the others filter the neighbour list)",
            w.neighbour_searches() - searches_before
        );
        println!("overlap % d mean / p99 / max      : {mean_ov:.3} / {p99:.3} / {max_ov:.3}");
        println!(
            "  at end of step, every pair      : {end_mean:.3} / {end_p99:.3} / {end_max:.3} \
             ({:.0} overlapping pairs per sampled step)",
            end_overlaps.len() as f64 / steps.div_ceil(10) as f64
        );
        println!(
            "closed contacts without impulse   : {:.1} %",
            100.0 * no_impulse as f64 / overlaps.len().max(1) as f64
        );
        println!(
            "surface angle                     : {:.1}°",
            w.surface_angle_deg()
        );
        println!(
            "peak RSS                          : {:.1} MiB",
            peak_rss_mib()
        );
        if mode == "lmgc" {
            println!(
                "vs LMGC90 (same settings, this machine): sweeps/step {:.2}x, wall s/sim s \
                      {:.1}x faster, ns per contact sweep {:.1}x faster",
                sweeps_step / LMGC90_SWEEPS_PER_STEP,
                LMGC90_WALL_S_PER_SIM_S / per_sim_s,
                LMGC90_NS_PER_CONTACT_SWEEP / ns_update
            );
        }
    }
}
