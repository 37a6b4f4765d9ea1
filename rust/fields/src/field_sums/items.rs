//! Work items, (file, row group) pairs: reading one (CPU time split into Parquet and kernel),
//! running them on a thread pool, and merging their partial sums in item order.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::Path;
use std::sync::Mutex;

use rayon::prelude::*;

use super::{err_at, GrainsFile, KernelError, Result};
use crate::dense_grid::DenseGrid;
use crate::row_group_columns::{Chunk, ColumnSpec, ProjectedFile};

/// CPU time of the calling thread (ns): the kernel's timings are CPU time, so that they mean the
/// same on a shared machine, where wall time includes waiting for a core.
fn thread_cpu_ns() -> u64 {
    #[cfg(unix)]
    {
        let mut t = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: clock_gettime writes one timespec through a valid pointer.
        let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
        if rc == 0 {
            return t.tv_sec as u64 * 1_000_000_000 + t.tv_nsec as u64;
        }
    }
    0
}

/// CPU time spent in a pass, summed over work items and threads (ns): reading and decoding
/// Parquet (reading, decompressing, decoding into columns) and the row kernel; work items.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct PassTiming {
    pub decode_ns: u64,
    pub kernel_ns: u64,
    pub items: u64,
}

impl PassTiming {
    pub(super) fn add(&mut self, o: PassTiming) {
        self.decode_ns += o.decode_ns;
        self.kernel_ns += o.kernel_ns;
        self.items += o.items;
    }
}

/// Reads one row group in chunks and hands each to `f`; returns the timing.
pub(super) fn read_item(
    path: &Path,
    pf: &ProjectedFile,
    row_group: usize,
    mut f: impl FnMut(&Chunk) -> std::result::Result<(), String>,
) -> Result<PassTiming> {
    let start = thread_cpu_ns();
    let mut kernel = 0;
    let file = File::open(path).map_err(|e| err_at(path, format!("cannot open ({e})")))?;
    pf.read_row_group(&file, row_group, |chunk| {
        let t = thread_cpu_ns();
        let r = f(chunk);
        kernel += thread_cpu_ns() - t;
        r
    })
    .map_err(|e| err_at(path, e))?;
    let total = thread_cpu_ns() - start;
    Ok(PassTiming {
        decode_ns: total.saturating_sub(kernel),
        kernel_ns: kernel,
        items: 1,
    })
}

pub(super) fn open_all(
    files: &[GrainsFile],
    specs: &[ColumnSpec],
    threads: usize,
) -> Result<Vec<ProjectedFile>> {
    pool(threads)?.install(|| {
        files
            .par_iter()
            .map(|f| ProjectedFile::open(&f.path, specs).map_err(|e| err_at(&f.path, e)))
            .collect()
    })
}

fn pool(threads: usize) -> Result<rayon::ThreadPool> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| KernelError(format!("cannot start the thread pool ({e})")))
}

/// (file index, row group) of every row group of every file, in file order.
pub(super) fn work_items(opened: &[ProjectedFile]) -> Vec<(usize, usize)> {
    opened
        .iter()
        .enumerate()
        .flat_map(|(k, pf)| (0..pf.num_row_groups()).map(move |g| (k, g)))
        .collect()
}

/// Partial grids handed back after their merge, for the next work items to reuse.
pub(super) struct GridPool<const N: usize>(Mutex<Vec<DenseGrid<N>>>);

impl<const N: usize> GridPool<N> {
    pub(super) fn new() -> Self {
        GridPool(Mutex::new(Vec::new()))
    }

    /// An empty grid (a reset one if any is back).
    pub(super) fn take(&self) -> DenseGrid<N> {
        let mut grid = self
            .0
            .lock()
            .map(|mut v| v.pop())
            .ok()
            .flatten()
            .unwrap_or_default();
        grid.reset();
        grid
    }

    pub(super) fn give(&self, grid: DenseGrid<N>) {
        if let Ok(mut v) = self.0.lock() {
            v.push(grid);
        }
    }
}

/// Runs `work` over `items` on `threads` threads (0: all cores) and merges each result in item
/// order with `merge`, on the calling thread while the pool computes the next items; at most
/// a few items per thread are in flight (computed, not yet merged), which bounds memory.
/// `keep_going` is asked every few items (Ctrl-C). The first error in item order is returned.
pub(super) fn for_each_in_order<T: Send>(
    items: &[(usize, usize)],
    threads: usize,
    work: impl Fn((usize, usize)) -> Result<T> + Sync,
    mut merge: impl FnMut(T) -> Result<()>,
    keep_going: &mut dyn FnMut() -> bool,
) -> Result<()> {
    use std::sync::atomic::{AtomicBool, Ordering};
    let pool = pool(threads)?;
    let ahead = 4 * pool.current_num_threads().max(1);
    let stop = AtomicBool::new(false);
    let (tx, rx) = std::sync::mpsc::channel::<(usize, Result<T>)>();
    pool.in_place_scope(|scope| {
        let (work, stop) = (&work, &stop);
        let spawn = |k: usize| {
            let (tx, item) = (tx.clone(), items[k]);
            scope.spawn(move |_| {
                // after a failure or an interrupt the remaining items are skipped; a panic
                // (a bug, here or in a dependency) becomes an error instead of a hang, as the
                // merge waits for every item's message
                let r = if stop.load(Ordering::Relaxed) {
                    Err(KernelError("skipped".into()))
                } else {
                    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| work(item)))
                        .unwrap_or_else(|p| {
                            let what = p
                                .downcast_ref::<&str>()
                                .map(|s| s.to_string())
                                .or_else(|| p.downcast_ref::<String>().cloned())
                                .unwrap_or_default();
                            Err(KernelError(format!(
                                "internal error in the kernel ({what})"
                            )))
                        })
                };
                // the receiver outlives the scope, so this cannot fail
                let _ = tx.send((k, r));
            });
        };
        let mut next = items.len().min(ahead);
        (0..next).for_each(spawn);
        let mut early: BTreeMap<usize, Result<T>> = BTreeMap::new();
        let mut in_order = || -> Result<()> {
            for k in 0..items.len() {
                let part = loop {
                    if let Some(r) = early.remove(&k) {
                        break r;
                    }
                    match rx.recv() {
                        Ok((j, r)) => {
                            early.insert(j, r);
                        }
                        Err(_) => return Err(KernelError("a worker thread died".into())),
                    }
                };
                if next < items.len() {
                    spawn(next);
                    next += 1;
                }
                merge(part?)?;
                if k % ahead == ahead - 1 && !keep_going() {
                    return Err(KernelError("interrupted".into()));
                }
            }
            Ok(())
        };
        let r = in_order();
        // the scope waits for the items in flight: let them return at once
        stop.store(true, Ordering::Relaxed);
        r
    })
}
