//! The encoder benchmark: `cargo test --release -- --ignored --nocapture bench_grain_frame`.
//! Its figures are kept in benchmarks/README.md (the recorder section), not here.

use std::fs;
use std::path::{Path, PathBuf};
use std::time::Instant;

use parquet::file::properties::EnabledStatistics;

use super::fixtures::{Contacts, Frame, META};
use super::options::{FloatLayout, Tuning};
use super::{ParquetSink, Table};

/// On-CPU time of this thread, s: unlike wall time, barely moved by other processes on a
/// shared machine. Linux only (NaN elsewhere), which is fine for a benchmark.
fn thread_cpu_seconds() -> f64 {
    fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next()?.parse::<f64>().ok())
        .map_or(f64::NAN, |ns| ns * 1e-9)
}

/// Writes `frames` frames to one file with `tuning`; returns CPU s per frame, wall s per
/// frame, wall s of `finish` (footer, fsync, rename) and the file size.
fn time_write<F: Fn(&mut ParquetSink, usize)>(
    path: &Path,
    table: Table,
    tuning: Tuning,
    frames: usize,
    write: F,
) -> [f64; 4] {
    let (cpu0, start) = (thread_cpu_seconds(), Instant::now());
    let mut sink = ParquetSink::create_tuned(path, table, META, 10, tuning).unwrap();
    for k in 0..frames {
        write(&mut sink, k);
    }
    let (cpu1, written) = (thread_cpu_seconds(), Instant::now());
    let size = sink.finish().unwrap();
    [
        (cpu1 - cpu0) / frames as f64,
        (written - start).as_secs_f64() / frames as f64,
        written.elapsed().as_secs_f64(),
        size as f64,
    ]
}

/// Times `paper`-sized frames (7183 grains; 14366 contacts, two per grain) for a few
/// encoder settings, interleaved so that load from other processes hits all alike:
/// `cargo test --release -- --ignored --nocapture bench_grain_frame`
/// (`DRUMRHEO_BENCH_KEEP=DIR` keeps one file per setting for other readers).
///
/// Best of 7 (CPU time of this thread, so other processes matter less); results are recorded
/// in benchmarks/README.md.
#[test]
#[ignore]
fn bench_grain_frame() {
    let n = 7183;
    let n_frames = 40;
    // Distinct frames, so zstd cannot find one frame's bytes in another's.
    let frames: Vec<Frame> = (0..n_frames as u64).map(|k| Frame::drum(n, k)).collect();
    let contacts: Vec<Contacts> = (0..n_frames as u64)
        .map(|k| Contacts::random(2 * n, n as i32, k))
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let keep = std::env::var_os("DRUMRHEO_BENCH_KEEP").map(PathBuf::from);
    let c = Tuning::CHOSEN;
    #[rustfmt::skip]
    let variants = [
        ("chosen", c),
        ("split zstd 1", Tuning { grains_floats: FloatLayout::SplitCompressed, ..c }),
        ("plain zstd 1", Tuning { grains_floats: FloatLayout::PlainCompressed, ..c }),
        ("split zstd 3", Tuning {
            zstd_level: Some(3), grains_floats: FloatLayout::SplitCompressed, ..c
        }),
        ("split zstd -1", Tuning {
            zstd_level: Some(-1), grains_floats: FloatLayout::SplitCompressed, ..c
        }),
        ("uncompressed", Tuning { zstd_level: None, ..c }),
        ("dict+plain zstd 3", Tuning {
            zstd_level: Some(3), float_dictionary: true,
            grains_floats: FloatLayout::PlainCompressed, ..c
        }),
        ("page statistics", Tuning { statistics: EnabledStatistics::Page, ..c }),
        ("no statistics", Tuning { statistics: EnabledStatistics::None, ..c }),
        ("batch = row group", Tuning { batch_rows: usize::MAX, ..c }),
    ];
    let min4 = |a: [f64; 4], b: [f64; 4]| std::array::from_fn(|i| a[i].min(b[i]));
    let mut best = vec![[f64::INFINITY; 4]; variants.len()];
    let mut best_contacts = [f64::INFINITY; 4];
    for rep in 0..7 {
        for (v, &(name, tuning)) in variants.iter().enumerate() {
            let path = dir.path().join(format!("{v}.parquet"));
            let t = time_write(&path, Table::Grains, tuning, n_frames, |sink, k| {
                let cols = frames[k].cols();
                sink.write_grains(k as u32, k as f64 * 5e-3, &cols).unwrap()
            });
            best[v] = min4(best[v], t);
            if let (Some(keep), 0) = (&keep, rep) {
                let name = format!("{}.parquet", name.replace(' ', "_"));
                fs::copy(&path, keep.join(name)).unwrap();
            }
        }
        let path = dir.path().join("contacts.parquet");
        let t = time_write(&path, Table::Contacts, c, n_frames, |sink, k| {
            sink.write_contacts(k as u32, &contacts[k].cols()).unwrap()
        });
        best_contacts = min4(best_contacts, t);
        if let (Some(keep), 0) = (&keep, rep) {
            fs::copy(&path, keep.join("contacts.parquet")).unwrap();
        }
    }
    let report = |what: &str, rows: usize, [cpu, wall, finish, size]: [f64; 4]| {
        println!(
            "{what:>18}: {:.2} ms CPU ({:.2} ms wall) per {rows}-row frame, + {:.0} ms \
             finish; {:.1} bytes per row",
            1e3 * cpu,
            1e3 * wall,
            1e3 * finish,
            size / (rows * n_frames) as f64
        )
    };
    for (&(name, _), &b) in variants.iter().zip(&best) {
        report(name, n, b);
    }
    report("contacts, chosen", 2 * n, best_contacts);
}
