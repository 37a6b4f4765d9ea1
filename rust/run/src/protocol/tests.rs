//! Run-level tests: determinism, resume to identical bytes, foreign and damaged checkpoints,
//! config errors.

use std::fs;
use std::path::Path;
use std::time::Duration;

use super::*;
use crate::config::DrumConfig;
use crate::error::ErrorKind;
use crate::packing::{build_world, settle};
use crate::records::Table;

/// A small drum (≈ 60 disks) and a short protocol: a run in well under a second.
/// The run's files in a layout of the test's own (the engine writes where it is told): a
/// directory per table and the checkpoint beside them.
fn small_spec(name: &str) -> RunSpec {
    let mut c = DrumConfig::preset("quick").unwrap();
    c.drum.radius = 0.025;
    c.grains.n = Some(60);
    c.drum.rpm = vec![24.0];
    c.solver.max_checks = 40;
    // One turn at 24 rpm is 2500 steps of 1 ms; 20 frames → 125 steps per frame.
    c.solver.dt = 1e-3;
    c.protocol.n_frames = 20;
    c.protocol.frames_per_part = 8;
    c.protocol.frames_per_row_group = 4;
    c.protocol.transient_turns = 0.1;
    c.protocol.settle_min_s = 0.05;
    c.protocol.settle_max_s = 0.3;
    let dir = std::env::temp_dir().join(format!("drumrheo-protocol-{name}-{}", std::process::id()));
    let _ = fs::remove_dir_all(&dir);
    RunSpec {
        config: c.validated().unwrap(),
        paths: RunPaths {
            grains_dir: dir.join("g"),
            contacts_dir: dir.join("c"),
            stats_dir: dir.join("s"),
            checkpoint: dir.join("ckpt").join("run.ckpt"),
        },
        label: "rpm=24/run=0".into(),
        rpm: 24.0,
        run: 0,
        seed: 7,
        threads: 1,
        contacts: true,
        progress_interval: Duration::ZERO,
        branch_from: None,
    }
}

/// The directory that holds all of a run's files in [`small_spec`]'s layout.
fn root(spec: &RunSpec) -> &Path {
    spec.paths.grains_dir.parent().unwrap()
}

/// Every part file of the run, in the directories it was told to use, by table and name.
fn files_of(spec: &RunSpec) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    for table in [Table::Grains, Table::Contacts, Table::Stats] {
        let d = spec.paths.dir(table);
        let table = table.name();
        let mut names: Vec<_> = fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        for n in names {
            out.push((format!("{table}/{n}"), fs::read(d.join(&n)).unwrap()));
        }
    }
    out
}

fn completed(outcome: RunOutcome) -> RunSummary {
    match outcome {
        RunOutcome::Completed(s) => *s,
        other => panic!("not completed: {other:?}"),
    }
}

#[test]
fn run_writes_parts_and_a_done_checkpoint_and_is_deterministic() {
    let a = small_spec("det-a");
    let s = completed(run(&a, |_| Control::Continue).unwrap());
    assert_eq!(s.frames, 20);
    assert_eq!(s.steps_per_frame, 125);
    assert_eq!(s.transient_steps, 250);
    assert_eq!(s.files.grains.parts, 3); // 8 + 8 + 4 frames
    assert_eq!(s.files.grains.rows, 20 * 60);
    assert_eq!(s.files.stats.parts, 3);
    assert_eq!(
        s.steps,
        s.settle.steps + s.transient_steps + 20 * s.steps_per_frame
    );
    // The settling loop is packing::settle's: same number of steps.
    let mut w = build_world(&a.config, a.seed).unwrap();
    let report = settle(&mut w, &a.config, |_| true).unwrap();
    assert_eq!(report.steps, s.settle.steps);
    // A rerun with the `done` checkpoint in place does nothing.
    let again = completed(run(&a, |_| panic!("must not step")).unwrap());
    assert!(again.already_done);
    let b = small_spec("det-b");
    completed(run(&b, |_| Control::Continue).unwrap());
    assert_eq!(files_of(&a), files_of(&b));
    fs::remove_dir_all(root(&a)).unwrap();
    fs::remove_dir_all(root(&b)).unwrap();
}

#[test]
fn stopped_runs_resume_to_identical_files() {
    // The config is in every file's metadata: both runs start with the same one.
    let mut reference = small_spec("ref");
    reference.config.protocol.checkpoint_s = 1e-9;
    completed(run(&reference, |_| Control::Continue).unwrap());
    let expected = files_of(&reference);
    // Stop once in settling, once in the transient, once mid-part and once right after a
    // part close; resume each time, with checkpoints on every step before the recording.
    let mut spec = small_spec("resume");
    spec.config.protocol.checkpoint_s = 1e-9;
    let stops = [
        (Phase::Settling, 40u64),
        (Phase::Transient, 0),
        (Phase::Recording, 3 * 125 + 17),
        (Phase::Recording, 8 * 125 + 1),
    ];
    let mut planned_after_settling = None;
    for (phase, after) in stops {
        let mut last: Option<Progress> = None;
        let mut stop = stop_after(phase, after);
        let outcome = run(&spec, |p| {
            last = Some(*p);
            stop(p)
        })
        .unwrap();
        assert!(
            matches!(outcome, RunOutcome::Interrupted { .. }),
            "{outcome:?}"
        );
        // Nothing partial is left that reads as a part.
        let ckpt = &spec.paths.checkpoint;
        assert!(ckpt.exists());
        // What `drumrheo info` reads: the plan the run itself reported, and no step beyond
        // where it stopped (in the recording the checkpoint is the last part close).
        let seen = last.unwrap();
        let progress = checkpoint_progress(ckpt).unwrap();
        assert_eq!(
            progress.steps_total, seen.total_steps,
            "{progress:?} {seen:?}"
        );
        assert!(
            progress.step <= seen.step && progress.step > 0,
            "{progress:?} {seen:?}"
        );
        if phase == Phase::Recording {
            assert_eq!(progress.frames % spec.config.protocol.frames_per_part, 0);
        } else {
            assert_eq!(
                (progress.phase, progress.frames),
                (phase, 0),
                "{progress:?}"
            );
        }
        assert!(progress.eta_s.is_some_and(|e| e > 0.0), "{progress:?}");
        if phase != Phase::Settling {
            planned_after_settling = Some(progress.steps_total);
        }
        // The campaign grows while the run waits (more speeds and runs, another checkpoint
        // interval): the run resumes, and its files keep the metadata of its start.
        spec.config.drum.rpm = vec![24.0, 12.0];
        spec.config.protocol.runs = 5;
        spec.config.protocol.checkpoint_s = 2e-9;
    }
    spec.threads = 2; // threads never change results
    let s = completed(run(&spec, |_| Control::Continue).unwrap());
    assert!(s.timings.sessions >= 5, "{:?}", s.timings);
    assert_eq!(Some(s.steps), planned_after_settling);
    let done = checkpoint_progress(&spec.paths.checkpoint).unwrap();
    assert_eq!(
        (done.phase, done.step, done.eta_s),
        (Phase::Done, s.steps, None)
    );
    let got = files_of(&spec);
    let names = |v: &[(String, Vec<u8>)]| v.iter().map(|f| f.0.clone()).collect::<Vec<_>>();
    assert_eq!(names(&got), names(&expected));
    for (g, e) in got.iter().zip(&expected) {
        assert!(g.1 == e.1, "{} differs", g.0);
    }
    fs::remove_dir_all(root(&reference)).unwrap();
    fs::remove_dir_all(root(&spec)).unwrap();
}

#[test]
fn foreign_or_damaged_checkpoints_are_refused() {
    let spec = small_spec("foreign");
    completed(run(&spec, |_| Control::Continue).unwrap());
    let mut other = spec.clone();
    other.seed = 8;
    let err = run(&other, |_| Control::Continue).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Checkpoint);
    assert!(err.to_string().starts_with("rpm=24/run=0: "), "{err}");
    let ckpt = &spec.paths.checkpoint;
    let mut bytes = fs::read(ckpt).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 1;
    fs::write(ckpt, &bytes).unwrap();
    let err = run(&spec, |_| Control::Continue).unwrap_err();
    assert!(err.to_string().contains("checksum"), "{err}");
    for bad in [
        &b"DRUMRHEO-CKPT-01\xff\xff\xff\xff\xff\xff\xff\x7f{}"[..],
        b"",
        b"PAR1",
    ] {
        fs::write(ckpt, bad).unwrap();
        let err = checkpoint_progress(ckpt).unwrap_err();
        assert_eq!(err.kind(), ErrorKind::Checkpoint, "{err}");
    }
    fs::remove_dir_all(root(&spec)).unwrap();
}

/// A progress callback that stops the run `after` steps into `phase`.
fn stop_after(phase: Phase, after: u64) -> impl FnMut(&Progress) -> Control {
    let mut first = None;
    move |p| {
        if p.phase != phase {
            return Control::Continue;
        }
        let start = *first.get_or_insert(p.step);
        if p.step >= start + after {
            Control::Stop
        } else {
            Control::Continue
        }
    }
}

/// `spec` stopped `after` steps into its transient; its checkpoint copied to `to`.
fn transient_checkpoint(spec: &RunSpec, after: u64, to: &Path) {
    let outcome = run(spec, stop_after(Phase::Transient, after)).unwrap();
    assert!(matches!(
        outcome,
        RunOutcome::Interrupted {
            phase: Phase::Transient,
            ..
        }
    ));
    fs::create_dir_all(to.parent().unwrap()).unwrap();
    fs::copy(&spec.paths.checkpoint, to).unwrap();
}

#[test]
fn a_branch_continues_the_source_under_its_own_solver() {
    let reference = small_spec("branch-ref");
    completed(run(&reference, |_| Control::Continue).unwrap());
    let source = small_spec("branch-src");
    let point = root(&source).join("point.ckpt");
    transient_checkpoint(&source, 100, &point);

    // Under the same settings a branch is the uninterrupted run, to the byte.
    let mut same = small_spec("branch-same");
    same.branch_from = Some(point.clone());
    let s = completed(run(&same, |_| Control::Continue).unwrap());
    assert_eq!(files_of(&same), files_of(&reference));
    let from = s.branched_from.expect("a branched run says so");
    assert_eq!(from.checkpoint, point.display().to_string());
    assert_eq!(from.step, s.settle.steps + 100);
    // Its own checkpoint, once it exists, is what a rerun resumes from, not the source.
    assert!(completed(run(&same, |_| panic!("must not step")).unwrap()).already_done);

    // Under a tighter tolerance it solves on from there, and says what the source used.
    let mut tight = small_spec("branch-tight");
    tight.config.solver.tol = reference.config.solver.tol / 10.0;
    tight.branch_from = Some(point.clone());
    let t = completed(run(&tight, |_| Control::Continue).unwrap());
    assert_eq!(t.steps, s.steps);
    assert_ne!(files_of(&tight), files_of(&reference));
    let from = t.branched_from.unwrap();
    assert_eq!(
        from.solver["tol"].as_f64(),
        Some(reference.config.solver.tol)
    );
    let total = |p: &PhaseTotals| p.sweeps_sum as f64 / p.steps as f64;
    assert!(
        total(&t.solver.recording) > total(&s.solver.recording),
        "a tighter tolerance takes more sweeps: {} vs {}",
        total(&t.solver.recording),
        total(&s.solver.recording)
    );

    // Refused, naming the source: another seed, another dt, a checkpoint of the recording.
    let mut other_seed = small_spec("branch-seed");
    other_seed.seed = 8;
    other_seed.branch_from = Some(point.clone());
    let err = run(&other_seed, |_| Control::Continue).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Checkpoint, "{err}");
    assert!(err.to_string().contains("point.ckpt"), "{err}");
    let mut other_dt = small_spec("branch-dt");
    other_dt.config.solver.dt = 0.5e-3;
    other_dt.branch_from = Some(point.clone());
    let err = run(&other_dt, |_| Control::Continue).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Config, "{err}");
    assert!(err.to_string().contains("solver.dt"), "{err}");
    let recording = root(&source).join("recording.ckpt");
    let mut frames = 0;
    run(&source, |p| {
        frames = p.frames;
        if p.frames >= 8 {
            Control::Stop
        } else {
            Control::Continue
        }
    })
    .unwrap();
    assert!(frames >= 8);
    fs::copy(&source.paths.checkpoint, &recording).unwrap();
    let mut late = small_spec("branch-late");
    late.branch_from = Some(recording);
    let err = run(&late, |_| Control::Continue).unwrap_err();
    assert!(err.to_string().contains("phase recording"), "{err}");
    for spec in [reference, source, same, tight, other_seed, other_dt, late] {
        let _ = fs::remove_dir_all(root(&spec));
    }
}

#[test]
fn frame_spacing_must_be_whole_steps() {
    let mut spec = small_spec("spacing");
    spec.rpm = 7.0;
    let err = run(&spec, |_| Control::Continue).unwrap_err();
    assert_eq!(err.kind(), ErrorKind::Config);
    assert!(err.to_string().contains("steps per frame"), "{err}");
}

#[test]
fn checkpoint_identity_is_the_campaign_identity_plus_the_run() {
    use super::checkpoint::identity;
    let spec = small_spec("identity");
    let wanted = identity(&spec);
    assert_eq!(wanted.config, spec.config.campaign_identity());
    // A checkpoint from before the identity was shared stored the whole config with the
    // non-identity fields blanked; it still belongs to the run.
    let mut legacy = spec.config.clone();
    legacy.solver.threads = 1;
    legacy.drum.rpm = Vec::new();
    legacy.protocol.runs = 1;
    legacy.protocol.checkpoint_s = 1.0;
    legacy.preset = None;
    let mut stored = wanted.clone();
    stored.config = serde_json::to_value(&legacy).unwrap();
    assert!(stored.same_run(&wanted));
    stored.seed += 1;
    assert!(!stored.same_run(&wanted));
}
