//! The Lagrangian pass of the analysis (python/drumrheo/fields/lagrangian.py, docs/physics.md §4
//! "Lagrangian deformation"): per grain and per pair of consecutive frames, the best-fit local
//! affine map of its neighbourhood, the non-affine residual D²_min and the deviatoric
//! Biot-stretch increment, accumulated along the grain's path into δ_L and binned on the
//! analysis grid. The numpy/cKDTree version (python/drumrheo/fields/lagrangian_reference.py)
//! stays the reference: the same neighbours, formulas and rules, so the two agree to the
//! round-off of the summation order (tests/test_lagrangian.py).
//!
//! * [`neighbours`]: cell-list search of the pairs within the cutoff (the pair rule is
//!   cKDTree's: `dx² + dy² ≤ cutoff²`, a pair exactly at the cutoff is in);
//! * [`affine`]: the per-grain fit, rayon-parallel over the grains of a frame pair;
//! * [`pass`]: a run's files streamed frame by frame, δ_L accumulated and reset, the binning.
//!
//! Why compiled: the numpy formulation pays a tree build and query (~0.9 µs a grain-row) and some
//! twenty passes over the pair arrays with `bincount` (~1 µs) per frame pair; here a grain's fit
//! is one loop over its ~23 candidates in cache, and the files are read here too, so no frame
//! crosses into Python (benchmarks/README.md, Lagrangian: ~4× less CPU per row).
//!
//! Runs are computed in parallel (rayon) and each run's frames in order, so the result does not
//! depend on the number of threads.

pub mod affine;
pub mod neighbours;
pub mod pass;

use std::sync::atomic::{AtomicBool, Ordering};

use rayon::prelude::*;

use crate::field_sums::KernelError;
pub use affine::{affine_step, AffineScratch, GrainFit};
pub use pass::{check_params, run_sums, LagrangianParams, RunJob, RunSums, LAGRANGIAN_SLOTS};

/// The fits of every grain between two frames of positions (in d; same grains, same order),
/// checked: equal lengths and finite positions, a positive finite cutoff.
pub fn affine_fits(
    p0: &[[f64; 2]],
    p1: &[[f64; 2]],
    cutoff: f64,
    min_neighbours: u32,
    threads: usize,
) -> Result<Vec<GrainFit>, KernelError> {
    if p0.len() != p1.len() {
        return Err(KernelError(format!(
            "p0 has {} grains but p1 {}: expected the same grains in both frames",
            p0.len(),
            p1.len()
        )));
    }
    if !(cutoff > 0.0 && cutoff.is_finite()) {
        return Err(KernelError(format!(
            "cutoff = {cutoff}: expected a finite value > 0"
        )));
    }
    for (name, p) in [("p0", p0), ("p1", p1)] {
        if let Some(k) = p
            .iter()
            .position(|q| !(q[0].is_finite() && q[1].is_finite()))
        {
            return Err(KernelError(format!(
                "{name}[{k}] = {:?}: expected finite positions",
                p[k]
            )));
        }
    }
    let mut out = Vec::new();
    pool(threads)?.install(|| {
        affine_step(
            p0,
            p1,
            cutoff,
            min_neighbours,
            &mut AffineScratch::default(),
            &mut out,
        )
    });
    Ok(out)
}

fn pool(threads: usize) -> Result<rayon::ThreadPool, KernelError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| KernelError(format!("cannot start the thread pool ({e})")))
}

/// The pass over every run of `jobs` on `threads` threads (0: all cores), results in job order.
/// `keep_going` is asked every few tens of milliseconds on the calling thread (Ctrl-C); when it
/// says no, the runs stop at their next frame. The first error in job order is returned.
pub fn lagrangian_sums(
    jobs: &[RunJob],
    params: &LagrangianParams,
    threads: usize,
    keep_going: &mut dyn FnMut() -> bool,
) -> Result<Vec<RunSums>, KernelError> {
    check_params(params)?;
    let pool = pool(threads)?;
    let stop = AtomicBool::new(false);
    let done = std::thread::scope(|s| {
        let (tx, rx) = std::sync::mpsc::channel::<()>();
        let (pool, stop) = (&pool, &stop);
        let worker = s.spawn(move || {
            let out = pool.install(|| {
                jobs.par_iter()
                    .map(|job| run_sums(job, params, stop))
                    .collect::<Vec<_>>()
            });
            // wakes the caller at once; a panic drops `tx`, which wakes it too
            let _ = tx.send(());
            out
        });
        let tick = std::time::Duration::from_millis(20);
        while let Err(std::sync::mpsc::RecvTimeoutError::Timeout) = rx.recv_timeout(tick) {
            if !stop.load(Ordering::Relaxed) && !keep_going() {
                stop.store(true, Ordering::Relaxed);
            }
        }
        worker.join()
    });
    let done = done.map_err(|p| {
        let what = p
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_default();
        KernelError(format!("internal error in the Lagrangian pass ({what})"))
    })?;
    if stop.load(Ordering::Relaxed) {
        return Err(KernelError("interrupted".into()));
    }
    done.into_iter().collect()
}
