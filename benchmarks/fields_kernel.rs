//! The analysis' accumulate kernel (rust/fields/src/field_sums.rs) alone, on a grains dataset written by
//! benchmarks/analysis.py (or the engine): CPU time per grain-row of each pass, split into
//! reading + decoding Parquet (the parquet crate's column readers) and the row kernel, on one
//! thread by default (CPU time, so that a shared machine does not blur it).
//!
//! `cargo bench --bench fields_kernel -- DATASET_DIR [--rpm 6] [--runs N] [--threads T]
//!  [--only surface|exact|centre]`
//! `cargo bench --bench fields_kernel -- --kernel`: the row kernels alone, on rows in memory
//! (a paper-sized bed in random order, as the engine's grain ids are after mixing).

use std::path::{Path, PathBuf};
use std::time::Instant;

use drumrheo_fields::field_sums::{
    add_field_rows, add_surface_rows, field_sums, surface_sums, DenseGrid, FieldParams, FieldRows,
    FieldScratch, GrainsFile, PassTiming, SurfaceRows, SurfaceScratch,
};

fn grains_files(root: &Path, rpm: &str, runs: usize) -> Vec<GrainsFile> {
    let mut files = Vec::new();
    for run in 0..runs {
        let dir = root.join(format!("grains/rpm={rpm}/run={run}"));
        let Ok(entries) = std::fs::read_dir(&dir) else {
            break;
        };
        let mut parts: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "parquet"))
            .collect();
        parts.sort();
        files.extend(parts.into_iter().map(|path| GrainsFile {
            path,
            run: run as i64,
        }));
    }
    files
}

fn process_cpu_s() -> f64 {
    // utime + stime of the whole process, in clock ticks (fields 14 and 15 of /proc/self/stat)
    let s = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    let f: Vec<&str> = s
        .rsplit(')')
        .next()
        .unwrap_or("")
        .split_whitespace()
        .collect();
    let tick = |k: usize| f.get(k).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

fn report(name: &str, rows: f64, wall: f64, cpu: f64, t: &PassTiming) {
    println!(
        "{name:28} {:6.1} ns/row CPU (decode {:5.1}, kernel {:5.1}), wall {:5.2} s = {:5.1} M rows/s, \
         {} items",
        cpu / rows * 1e9,
        t.decode_ns as f64 / rows,
        t.kernel_ns as f64 / rows,
        wall,
        rows / wall / 1e6,
        t.items
    );
}

/// Best of several repeats of `f` over `rows` rows: CPU ns per row (the minimum is the figure
/// least disturbed by other work on the machine).
fn best_ns_per_row(rows: usize, mut f: impl FnMut()) -> f64 {
    let thread_cpu = || {
        let mut t = libc::timespec {
            tv_sec: 0,
            tv_nsec: 0,
        };
        // SAFETY: clock_gettime writes one timespec through a valid pointer.
        unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut t) };
        t.tv_sec as f64 * 1e9 + t.tv_nsec as f64
    };
    (0..7)
        .map(|_| {
            let c = thread_cpu();
            f();
            (thread_cpu() - c) / rows as f64
        })
        .fold(f64::INFINITY, f64::min)
}

fn kernel_only() {
    let d = 3.3e-3;
    let radius_d = 68.2;
    let mut state = 0x2545_f491_4f6c_dd1d_u64;
    let mut rnd = || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    // grains of one frame in a half-filled drum, ids in random order; rows repeat the frame
    let mut pts = Vec::new();
    while pts.len() < 8400 {
        let (x, y) = ((rnd() * 2.0 - 1.0) * radius_d, -rnd() * radius_d);
        if x * x + y * y < (radius_d - 0.5) * (radius_d - 0.5) {
            pts.push((x * d, y * d));
        }
    }
    let n = 40 * 1024;
    let take = |k: usize| pts[k % pts.len()];
    let x: Vec<f64> = (0..n).map(|k| take(k).0 + 1e-4 * rnd()).collect();
    let y: Vec<f64> = (0..n).map(|k| take(k).1 + 1e-4 * rnd()).collect();
    let radius: Vec<f32> = (0..n)
        .map(|_| (d * (0.4545 + 0.0909 * rnd())) as f32)
        .collect();
    let cols: Vec<Vec<f64>> = (0..6)
        .map(|_| (0..n).map(|_| rnd() - 0.5).collect())
        .collect();
    let frame: Vec<u32> = (0..n).map(|k| (k / pts.len()) as u32).collect();
    let a = 22.0_f64.to_radians();
    let chunk = 4096;
    for exact in [true, false] {
        let p = FieldParams {
            mean_diameter: d,
            omega: 0.6,
            e_x: [-a.cos(), -a.sin()],
            e_z: [-a.sin(), a.cos()],
            cell: 1.0,
            exact,
        };
        let mut grid = DenseGrid::default();
        let mut scratch = FieldScratch::default();
        let ns = best_ns_per_row(n, || {
            grid.reset();
            for c0 in (0..n).step_by(chunk) {
                let r = c0..(c0 + chunk).min(n);
                let rows = FieldRows {
                    radius: &radius[r.clone()],
                    x: &x[r.clone()],
                    y: &y[r.clone()],
                    vx: &cols[0][r.clone()],
                    vy: &cols[1][r.clone()],
                    sxx: &cols[2][r.clone()],
                    sxy: &cols[3][r.clone()],
                    syx: &cols[4][r.clone()],
                    syy: &cols[5][r],
                };
                add_field_rows(&mut grid, &rows, &p, &mut scratch).expect("field rows");
            }
        });
        println!("field kernel exact={exact:5}: {ns:5.1} ns/row CPU (best of 7)");
    }
    let mut grid = DenseGrid::default();
    let mut scratch = SurfaceScratch::default();
    let mut frames = Vec::new();
    let ns = best_ns_per_row(n, || {
        grid.reset();
        frames.clear();
        for c0 in (0..n).step_by(chunk) {
            let r = c0..(c0 + chunk).min(n);
            let rows = SurfaceRows {
                frame: &frame[r.clone()],
                radius: &radius[r.clone()],
                x: &x[r.clone()],
                y: &y[r],
            };
            add_surface_rows(&mut grid, &mut frames, &rows, d, &mut scratch).expect("rows");
        }
    });
    println!("surface kernel:            {ns:5.1} ns/row CPU (best of 7)");
}

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| a != "--bench")
        .collect();
    if args.iter().any(|a| a == "--kernel") {
        kernel_only();
        return;
    }
    let mut root = None;
    let (mut rpm, mut runs, mut threads) = ("6".to_string(), usize::MAX, 1);
    let mut only = None;
    let mut it = args.iter();
    while let Some(a) = it.next() {
        match a.as_str() {
            "--rpm" => rpm = it.next().expect("--rpm VALUE").clone(),
            "--runs" => runs = it.next().and_then(|v| v.parse().ok()).expect("--runs N"),
            "--threads" => threads = it.next().and_then(|v| v.parse().ok()).expect("--threads N"),
            "--only" => only = it.next().cloned(),
            other => root = Some(PathBuf::from(other)),
        }
    }
    let Some(root) = root else {
        eprintln!("usage: cargo bench --bench fields_kernel -- DATASET_DIR [--rpm 6] [--runs N] [--threads T]");
        std::process::exit(2);
    };
    let files = grains_files(&root, &rpm, runs);
    assert!(
        !files.is_empty(),
        "no grains files under {}",
        root.display()
    );
    // the synthetic and paper drums: d = 3.3 mm; a 22° surface; 6 rpm
    let d = 3.3e-3;
    let a = 22.0_f64.to_radians();
    let params = |exact| FieldParams {
        mean_diameter: d,
        omega: 6.0 * std::f64::consts::PI / 30.0,
        e_x: [-a.cos(), -a.sin()],
        e_z: [-a.sin(), a.cos()],
        cell: 1.0,
        exact,
    };
    println!("{} files, {threads} thread(s)", files.len());
    let wanted = |what: &str| only.as_deref().is_none_or(|o| o == what);
    let (t0, c0) = (Instant::now(), process_cpu_s());
    let s = surface_sums(&files, d, threads, &mut || true).expect("surface pass");
    let rows: f64 = s.grid.touched().map(|c| c.2[0]).sum();
    if wanted("surface") {
        report(
            "surface",
            rows,
            t0.elapsed().as_secs_f64(),
            process_cpu_s() - c0,
            &s.timing,
        );
    }
    for exact in [true, false] {
        if !wanted(if exact { "exact" } else { "centre" }) {
            continue;
        }
        let (t0, c0) = (Instant::now(), process_cpu_s());
        let f = field_sums(&files, &params(exact), threads, &mut || true).expect("field pass");
        report(
            &format!("field exact={exact}"),
            rows,
            t0.elapsed().as_secs_f64(),
            process_cpu_s() - c0,
            &f.timing,
        );
    }
}
