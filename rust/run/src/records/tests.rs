//! Round trips and contract checks of the sinks: what is written reads back bit-exact, with the
//! schema of docs/dataset.md, and nothing partial is left behind.

use std::fs;

use parquet::data_type::{ByteArrayType, FloatType, Int32Type, Int64Type};

use super::atomic::tmp_path_for;
use super::buffers::Buffers;
use super::fixtures::*;
use super::options::BATCH_ROWS;
use super::{ParquetSink, StatsRow, Table};
use crate::error::Error;
use crate::protocol::Phase;

#[test]
fn grains_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("grains/rpm=6/run=0/part-0.parquet");
    let frames: Vec<Frame> = (0..5).map(|k| Frame::drum(300, k)).collect();
    let mut sink = ParquetSink::create(&path, Table::Grains, META, 2).unwrap();
    assert!(tmp_path_for(&path).exists());
    for (k, f) in frames.iter().enumerate() {
        sink.write_grains(k as u32, 0.1 * k as f64, &f.cols())
            .unwrap();
    }
    let bytes = sink.finish().unwrap();
    assert_eq!(bytes, fs::metadata(&path).unwrap().len());
    assert_eq!(
        entries(dir.path()),
        vec!["grains/rpm=6/run=0/part-0.parquet".to_string()]
    );

    let back = ReadBack::open(&path);
    assert_eq!(back.kv, META);
    back.assert_schema(Table::Grains);
    // 5 frames at 2 per row group: 2 + 2 + 1.
    assert_eq!(back.row_groups, 3);
    assert_eq!(back.rows(), 5 * 300);

    let frame = back.u32s("frame");
    let grain = back.u32s("grain");
    let t = back.f64s("t");
    let radius = back.column::<FloatType>("radius");
    let n_contacts = back.u32s("n_contacts");
    let cols = ["x", "y", "vx", "vy", "omega", "sxx", "sxy", "syx", "syy"];
    let reals: Vec<Vec<f64>> = cols.iter().map(|c| back.f64s(c)).collect();
    for (k, f) in frames.iter().enumerate() {
        let src = [
            &f.x, &f.y, &f.vx, &f.vy, &f.omega, &f.s[0], &f.s[1], &f.s[2], &f.s[3],
        ];
        for g in 0..300 {
            let row = k * 300 + g;
            assert_eq!(frame[row], k as u32);
            assert_eq!(grain[row], g as u32);
            assert_eq!(t[row], 0.1 * k as f64);
            assert_eq!(radius[row], f.radius[g] as f32);
            assert_eq!(n_contacts[row], u32::from(f.n_contacts[g]));
            for (c, s) in reals.iter().zip(src) {
                // Bit-exact: the format stores f64 losslessly.
                assert_eq!(c[row].to_bits(), s[g].to_bits());
            }
        }
    }
}

#[test]
fn contacts_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("part-0.parquet");
    let frames: Vec<Contacts> = (0..3)
        .map(|k| Contacts::random(500 + 10 * k, 300, k as u64))
        .collect();
    let mut sink = ParquetSink::create(&path, Table::Contacts, META, 8).unwrap();
    for (k, c) in frames.iter().enumerate() {
        sink.write_contacts(k as u32, &c.cols()).unwrap();
    }
    sink.finish().unwrap();
    let back = ReadBack::open(&path);
    assert_eq!(back.kv, META);
    back.assert_schema(Table::Contacts);
    assert_eq!(back.row_groups, 1);
    let frame = back.u32s("frame");
    let i = back.column::<Int32Type>("i");
    let j = back.column::<Int32Type>("j");
    let status = back.u32s("status");
    let names = ["cx", "cy", "nx", "ny", "gap", "rn", "rt"];
    let reals: Vec<Vec<f64>> = names.iter().map(|c| back.f64s(c)).collect();
    assert_eq!(frame.len(), 500 + 510 + 520);
    let mut row = 0;
    for (k, c) in frames.iter().enumerate() {
        for m in 0..c.i.len() {
            assert_eq!(frame[row], k as u32);
            assert_eq!(i[row], c.i[m]);
            assert_eq!(j[row], c.j[m]);
            assert_eq!(status[row], u32::from(c.status[m]));
            for (got, src) in reals.iter().zip(&c.reals) {
                assert_eq!(got[row].to_bits(), src[m].to_bits());
            }
            row += 1;
        }
    }
    assert!(j.contains(&-1) && j.contains(&-2));
}

#[test]
fn stats_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("part-0.parquet");
    let mut sink = ParquetSink::create(&path, Table::Stats, META, 4).unwrap();
    let rows: Vec<StatsRow> = (0..10).map(stats_row).collect();
    for r in &rows {
        sink.write_stats(r).unwrap();
    }
    sink.finish().unwrap();
    let back = ReadBack::open(&path);
    assert_eq!(back.kv, META);
    back.assert_schema(Table::Stats);
    assert_eq!(back.row_groups, 3);
    let phase: Vec<String> = back
        .column::<ByteArrayType>("phase")
        .iter()
        .map(|s| s.as_utf8().unwrap().to_string())
        .collect();
    let frame = back.column::<Int32Type>("frame");
    let step: Vec<u64> = back
        .column::<Int64Type>("step")
        .into_iter()
        .map(|s| s as u64)
        .collect();
    let u32col = |c| back.u32s(c);
    let (active, candidate) = (u32col("active_contacts"), u32col("candidate_contacts"));
    let (sweeps_max, unconverged) = (u32col("sweeps_max"), u32col("unconverged_steps"));
    let f = |c| back.f64s(c);
    let (t, ke, sm) = (f("t"), f("kinetic_energy"), f("sweeps_mean"));
    let (ov, tq, pw, ang) = (
        f("max_overlap_d"),
        f("wall_torque"),
        f("wall_power"),
        f("surface_angle_deg"),
    );
    for (k, r) in rows.iter().enumerate() {
        let back = StatsRow {
            frame: frame[k],
            step: step[k],
            t: t[k],
            phase: [Phase::Settling, Phase::Transient, Phase::Recording]
                .into_iter()
                .find(|p| p.as_str() == phase[k])
                .unwrap(),
            kinetic_energy: ke[k],
            active_contacts: active[k],
            candidate_contacts: candidate[k],
            sweeps_mean: sm[k],
            sweeps_max: sweeps_max[k],
            unconverged_steps: unconverged[k],
            max_overlap_d: ov[k],
            wall_torque: tq[k],
            wall_power: pw[k],
            surface_angle_deg: ang[k],
        };
        assert_eq!(&back, r);
    }
}

#[test]
fn empty_file_is_valid() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("part-0.parquet");
    ParquetSink::create(&path, Table::Contacts, META, 4)
        .unwrap()
        .finish()
        .unwrap();
    let back = ReadBack::open(&path);
    assert_eq!((back.rows(), back.row_groups), (0, 0));
    assert_eq!(back.kv, META);
    back.assert_schema(Table::Contacts);
}

#[test]
fn abort_and_drop_leave_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let f = Frame::drum(100, 1);
    let a = dir.path().join("a.parquet");
    let mut sink = ParquetSink::create(&a, Table::Grains, META, 1).unwrap();
    sink.write_grains(0, 0.0, &f.cols()).unwrap();
    sink.abort();
    {
        let mut sink =
            ParquetSink::create(&dir.path().join("b.parquet"), Table::Grains, META, 1).unwrap();
        sink.write_grains(0, 0.0, &f.cols()).unwrap();
        assert_eq!(entries(dir.path()), vec!["b.parquet.tmp".to_string()]);
    }
    assert!(
        entries(dir.path()).is_empty(),
        "left {:?}",
        entries(dir.path())
    );
}

#[test]
fn identical_writes_give_identical_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let frames: Vec<Frame> = (0..3).map(|k| Frame::drum(1000, k)).collect();
    let write = |name: &str| {
        let path = dir.path().join(name);
        let mut sink = ParquetSink::create(&path, Table::Grains, META, 2).unwrap();
        for (k, f) in frames.iter().enumerate() {
            sink.write_grains(k as u32, k as f64, &f.cols()).unwrap();
        }
        sink.finish().unwrap();
        fs::read(path).unwrap()
    };
    let (a, b) = (write("a.parquet"), write("b.parquet"));
    assert!(a == b, "two identical writes differ");
}

#[test]
fn buffers_are_reused_once_warm() {
    let dir = tempfile::tempdir().unwrap();
    let f = Frame::drum(BATCH_ROWS + 10, 3);
    let path = dir.path().join("part-0.parquet");
    let mut sink = ParquetSink::create(&path, Table::Grains, META, 3).unwrap();
    for k in 0..10 {
        sink.write_grains(k, 0.0, &f.cols()).unwrap();
    }
    let Buffers::Grains { reals, .. } = &sink.buffers else {
        unreachable!()
    };
    let before = reals[0].as_ptr();
    for k in 10..20 {
        sink.write_grains(k, 0.0, &f.cols()).unwrap();
    }
    let Buffers::Grains { reals, .. } = &sink.buffers else {
        unreachable!()
    };
    assert_eq!(reals[0].as_ptr(), before, "column buffer reallocated");
    sink.finish().unwrap();
}

#[test]
fn contract_violations_are_reported_with_the_path() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("part-0.parquet");
    let f = Frame::drum(50, 0);
    let short = &f.x[..49];
    let mut cols = f.cols();
    cols.vy = short;
    let mut sink = ParquetSink::create(&path, Table::Grains, META, 1).unwrap();
    let err = sink.write_grains(0, 0.0, &cols).unwrap_err().to_string();
    assert!(
        err.contains("part-0.parquet") && err.contains("vy"),
        "{err}"
    );
    let err = sink.write_stats(&stats_row(0)).unwrap_err().to_string();
    assert!(err.contains("write_stats on a grains sink"), "{err}");
    drop(sink);

    for bad in ["not json", "[1, 2]"] {
        let err = ParquetSink::create(&path, Table::Stats, bad, 1).unwrap_err();
        assert!(matches!(err, Error::Record { .. }));
        assert!(err.to_string().contains("part-0.parquet"));
    }
    let err = ParquetSink::create(&path, Table::Stats, META, 0).unwrap_err();
    assert!(err.to_string().contains("frames_per_row_group"));
    assert!(
        entries(dir.path()).is_empty(),
        "left {:?}",
        entries(dir.path())
    );

    // A file where a directory should be: the I/O error names the file.
    let blocker = dir.path().join("blocker");
    fs::write(&blocker, b"x").unwrap();
    let err = ParquetSink::create(&blocker.join("p.parquet"), Table::Stats, META, 1)
        .unwrap_err()
        .to_string();
    assert!(err.contains("blocker"), "{err}");
}

#[test]
fn sink_can_move_to_a_writer_thread() {
    fn is_send<T: Send>() {}
    is_send::<ParquetSink>();
}

/// The chosen layouts (records/options.rs): the grains' per-row floats PLAIN and uncompressed
/// (the analysis kernel decodes them with a copy), radius zstd, contacts byte-stream-split zstd.
#[test]
fn float_columns_have_the_chosen_layouts() {
    use parquet::basic::{Compression, Encoding, ZstdLevel};
    let zstd = Compression::ZSTD(ZstdLevel::try_new(1).unwrap());
    let dir = tempfile::tempdir().unwrap();
    let grains = dir.path().join("grains.parquet");
    let mut sink = ParquetSink::create(&grains, Table::Grains, META, 2).unwrap();
    for k in 0..3 {
        let f = Frame::drum(500, k);
        sink.write_grains(k as u32, 0.1 * k as f64, &f.cols())
            .unwrap();
    }
    sink.finish().unwrap();
    let back = ReadBack::open(&grains);
    for name in ["x", "y", "vx", "vy", "omega", "sxx", "sxy", "syx", "syy"] {
        let (codec, encodings) = back.layout(name);
        assert_eq!(codec, Compression::UNCOMPRESSED, "{name}");
        assert!(
            encodings.contains(&Encoding::PLAIN),
            "{name}: {encodings:?}"
        );
        assert!(!encodings.contains(&Encoding::BYTE_STREAM_SPLIT), "{name}");
        assert!(!encodings.contains(&Encoding::RLE_DICTIONARY), "{name}");
    }
    let (codec, encodings) = back.layout("radius");
    assert_eq!(codec, zstd);
    assert!(!encodings.contains(&Encoding::BYTE_STREAM_SPLIT));
    assert_eq!(back.layout("grain").1, vec![Encoding::DELTA_BINARY_PACKED]);

    let contacts = dir.path().join("contacts.parquet");
    let mut sink = ParquetSink::create(&contacts, Table::Contacts, META, 2).unwrap();
    for k in 0..3 {
        sink.write_contacts(k, &Contacts::random(800, 500, k.into()).cols())
            .unwrap();
    }
    sink.finish().unwrap();
    let back = ReadBack::open(&contacts);
    for name in ["cx", "cy", "nx", "ny", "gap", "rn", "rt"] {
        let (codec, encodings) = back.layout(name);
        assert_eq!(codec, zstd, "{name}");
        assert!(
            encodings.contains(&Encoding::BYTE_STREAM_SPLIT),
            "{name}: {encodings:?}"
        );
    }
}
