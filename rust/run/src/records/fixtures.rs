//! Test data for the sink tests: paper-like grain frames, random contacts, stats rows, and
//! readers that take a written file apart again.

use std::fs::{self, File};
use std::path::{Path, PathBuf};

use parquet::basic::{Compression, Encoding, Repetition};
use parquet::column::reader::get_typed_column_reader;
use parquet::data_type::{DataType as ParquetType, DoubleType, Int32Type};
use parquet::file::reader::{FileReader, SerializedFileReader};
use rand_core::Rng as _;
use rand_pcg::Pcg64Mcg;

use super::metadata::{CREATED_BY, METADATA_KEY};
use super::schema::{ContactColumns, GrainColumns, StatsRow, Table};
use crate::protocol::Phase;

/// Every file under `dir`, relative to it, sorted.
pub(super) fn entries(dir: &Path) -> Vec<String> {
    fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
        for e in fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                walk(&p, out);
            } else {
                out.push(p);
            }
        }
    }
    let mut files = Vec::new();
    walk(dir, &mut files);
    let mut v: Vec<String> = files
        .iter()
        .map(|p| p.strip_prefix(dir).unwrap().display().to_string())
        .collect();
    v.sort();
    v
}

/// Deterministic test data from the run crate's own generator (`seeds::rng_from_seed`).
pub(super) struct Rng(Pcg64Mcg);
impl Rng {
    pub(super) fn new(seed: u64) -> Self {
        Rng(crate::seeds::rng_from_seed(seed))
    }
    pub(super) fn next_u64(&mut self) -> u64 {
        self.0.next_u64()
    }
    /// Uniform in [0, 1).
    pub(super) fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    pub(super) fn normal(&mut self) -> f64 {
        let u = 1.0 - self.uniform();
        let v = self.uniform();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// Owned grain columns resembling the `paper` setup (docs/physics.md): 7183 disks, diameters
/// uniform in [3.0, 3.6] mm, a jittered triangular packing filling the lower half of a
/// 0.225 m drum, velocities of a 6 rpm rigid rotation plus 1 cm/s noise, contact moments of
/// the order of a grain weight times a radius.
pub(super) struct Frame {
    pub(super) radius: Vec<f64>,
    pub(super) x: Vec<f64>,
    pub(super) y: Vec<f64>,
    pub(super) vx: Vec<f64>,
    pub(super) vy: Vec<f64>,
    pub(super) omega: Vec<f64>,
    pub(super) s: [Vec<f64>; 4],
    pub(super) n_contacts: Vec<u16>,
}

impl Frame {
    pub(super) fn drum(n: usize, seed: u64) -> Frame {
        let mut rng = Rng::new(seed);
        let (drum_r, d) = (0.225, 3.3e-3);
        let spin = 6.0 * std::f64::consts::TAU / 60.0;
        let mut f = Frame {
            radius: Vec::with_capacity(n),
            x: Vec::with_capacity(n),
            y: Vec::with_capacity(n),
            vx: Vec::with_capacity(n),
            vy: Vec::with_capacity(n),
            omega: Vec::with_capacity(n),
            s: std::array::from_fn(|_| Vec::with_capacity(n)),
            n_contacts: Vec::with_capacity(n),
        };
        let dy = d * 3f64.sqrt() / 2.0;
        let mut row = 0;
        'fill: loop {
            let y = -drum_r + d / 2.0 + row as f64 * dy;
            let half = (drum_r * drum_r - y * y).max(0.0).sqrt() - d / 2.0;
            let mut x = -half + if row % 2 == 1 { d / 2.0 } else { 0.0 };
            while x <= half {
                if f.x.len() == n {
                    break 'fill;
                }
                let r = 0.5 * (3.0e-3 + 0.6e-3 * rng.uniform());
                let (px, py) = (x + 1e-4 * rng.normal(), y + 1e-4 * rng.normal());
                f.radius.push(r);
                f.x.push(px);
                f.y.push(py);
                f.vx.push(-spin * py + 0.01 * rng.normal());
                f.vy.push(spin * px + 0.01 * rng.normal());
                f.omega.push(spin + 5.0 * rng.normal());
                let load = 2500.0 * std::f64::consts::PI * r * r * 9.81 * r;
                for s in f.s.iter_mut() {
                    s.push(load * (1.0 + rng.normal()));
                }
                f.n_contacts.push((rng.next_u64() % 7) as u16);
                x += d;
            }
            row += 1;
            assert!(y < drum_r, "drum too small for {n} grains");
        }
        f
    }

    pub(super) fn cols(&self) -> GrainColumns<'_> {
        GrainColumns {
            radius: &self.radius,
            x: &self.x,
            y: &self.y,
            vx: &self.vx,
            vy: &self.vy,
            omega: &self.omega,
            sxx: &self.s[0],
            sxy: &self.s[1],
            syx: &self.s[2],
            syy: &self.s[3],
            n_contacts: &self.n_contacts,
        }
    }
}

pub(super) struct Contacts {
    pub(super) i: Vec<i32>,
    pub(super) j: Vec<i32>,
    pub(super) reals: [Vec<f64>; 7],
    pub(super) status: Vec<u8>,
}

impl Contacts {
    pub(super) fn random(n: usize, n_grains: i32, seed: u64) -> Contacts {
        let mut rng = Rng::new(seed);
        let mut c = Contacts {
            i: vec![],
            j: vec![],
            reals: std::array::from_fn(|_| vec![]),
            status: vec![],
        };
        for k in 0..n {
            let i = (k as i32 * 7) % n_grains;
            c.i.push(i);
            // A few contacts on the drum and on a straight wall, to exercise the sentinels.
            c.j.push(match k % 50 {
                0 => -1,
                1 => -2,
                _ => (i + 1 + (rng.next_u64() % 5) as i32) % n_grains,
            });
            for v in c.reals.iter_mut() {
                v.push(rng.normal());
            }
            c.status.push((rng.next_u64() % 3) as u8);
        }
        c
    }

    pub(super) fn cols(&self) -> ContactColumns<'_> {
        let r = &self.reals;
        ContactColumns {
            i: &self.i,
            j: &self.j,
            cx: &r[0],
            cy: &r[1],
            nx: &r[2],
            ny: &r[3],
            gap: &r[4],
            rn: &r[5],
            rt: &r[6],
            status: &self.status,
        }
    }
}

pub(super) fn stats_row(k: usize) -> StatsRow {
    StatsRow {
        frame: if k < 2 { -1 } else { k as i32 - 2 },
        step: 50 * k as u64,
        t: 50.0 * 1e-4 * k as f64,
        phase: [Phase::Settling, Phase::Transient, Phase::Recording][k.min(2)],
        kinetic_energy: 0.5 + k as f64,
        active_contacts: 1000 + k as u32,
        candidate_contacts: 2000 + k as u32,
        sweeps_mean: 12.5 + k as f64,
        sweeps_max: 40 + k as u32,
        unconverged_steps: k as u32,
        max_overlap_d: 1e-4 * k as f64,
        wall_torque: -3.0 * k as f64,
        wall_power: 2.0 * k as f64,
        surface_angle_deg: 30.0 + 0.1 * k as f64,
    }
}

pub(super) const META: &str = r#"{"schema_version":1,"package_version":"0.1.0","rpm":6.0,"run":0,"seed":42,"config":{"grains":7183}}"#;

/// A written file taken apart again with the parquet crate's own readers.
pub(super) struct ReadBack {
    reader: SerializedFileReader<File>,
    /// The `drumrheo` key-value entry.
    pub(super) kv: String,
    pub(super) row_groups: usize,
}

impl ReadBack {
    pub(super) fn open(path: &Path) -> Self {
        let reader = SerializedFileReader::new(File::open(path).unwrap()).unwrap();
        let meta = reader.metadata().file_metadata();
        assert_eq!(meta.created_by(), Some(CREATED_BY));
        let kv = meta
            .key_value_metadata()
            .unwrap()
            .iter()
            .find(|kv| kv.key == METADATA_KEY)
            .and_then(|kv| kv.value.clone())
            .unwrap();
        let row_groups = reader.metadata().num_row_groups();
        ReadBack {
            reader,
            kv,
            row_groups,
        }
    }

    pub(super) fn rows(&self) -> usize {
        self.reader.metadata().file_metadata().num_rows() as usize
    }

    /// Every value of column `name`, row groups in order, as its physical type.
    pub(super) fn column<T: ParquetType>(&self, name: &str) -> Vec<T::T> {
        let schema = self.reader.metadata().file_metadata().schema_descr();
        let leaf = (0..schema.num_columns())
            .find(|&k| schema.column(k).name() == name)
            .unwrap_or_else(|| panic!("no column {name}"));
        let mut out = Vec::new();
        for g in 0..self.row_groups {
            let row_group = self.reader.get_row_group(g).unwrap();
            let rows = row_group.metadata().num_rows() as usize;
            let mut column =
                get_typed_column_reader::<T>(row_group.get_column_reader(leaf).unwrap());
            let (records, _, _) = column.read_records(rows, None, None, &mut out).unwrap();
            assert_eq!(records, rows, "column {name}, row group {g}");
        }
        out
    }

    /// Compression and encodings of column `name` in every row group (all alike).
    pub(super) fn layout(&self, name: &str) -> (Compression, Vec<Encoding>) {
        let layouts: Vec<_> = (0..self.row_groups)
            .map(|g| {
                let row_group = self.reader.metadata().row_group(g);
                let chunk = row_group
                    .columns()
                    .iter()
                    .find(|c| c.column_descr().name() == name)
                    .unwrap_or_else(|| panic!("no column {name}"));
                (chunk.compression(), chunk.encodings().collect::<Vec<_>>())
            })
            .collect();
        assert!(layouts.windows(2).all(|w| w[0] == w[1]), "column {name}");
        layouts.into_iter().next().unwrap()
    }

    pub(super) fn f64s(&self, name: &str) -> Vec<f64> {
        self.column::<DoubleType>(name)
    }

    /// An unsigned column stored as INT32: the bits are the values'.
    pub(super) fn u32s(&self, name: &str) -> Vec<u32> {
        self.column::<Int32Type>(name)
            .into_iter()
            .map(|v| v as u32)
            .collect()
    }

    /// The file's columns are the table's, in order, with its physical and logical types, all
    /// required.
    pub(super) fn assert_schema(&self, table: Table) {
        let schema = self.reader.metadata().file_metadata().schema_descr();
        let want = table.columns();
        assert_eq!(schema.num_columns(), want.len());
        for (k, &(name, ty)) in want.iter().enumerate() {
            let got = schema.column(k);
            assert_eq!(got.name(), name);
            assert_eq!(got.physical_type(), ty.physical(), "column {name}");
            assert_eq!(
                got.logical_type_ref(),
                ty.logical().as_ref(),
                "column {name}"
            );
            assert_eq!(
                got.self_type().get_basic_info().repetition(),
                Repetition::REQUIRED,
                "column {name} nullable"
            );
        }
    }
}
