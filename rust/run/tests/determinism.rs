//! Same config and seed → bit-identical state, on 1 thread or 2; a saved and restored world
//! continues bit-identically to an uninterrupted one.

use drumrheo_engine::World;
use drumrheo_run::packing::{build_world, settle};
use drumrheo_run::state_file as snapshot;
use drumrheo_run::DrumConfig;

/// A drum large enough (≈ 900 disks) that the broad phase really runs in parallel chunks.
fn config(threads: u32) -> DrumConfig {
    let mut c = DrumConfig::preset("quick").unwrap();
    c.drum.radius = 0.08;
    c.grains.n = Some(900);
    c.drum.rpm = vec![24.0];
    c.solver.threads = threads;
    c.solver.max_checks = 30;
    c.solver.resort_every = 150;
    c.validated().unwrap()
}

fn started(threads: u32) -> World {
    let c = config(threads);
    let mut w = build_world(&c, 42).unwrap();
    settle(&mut w, &c, |_| true).unwrap();
    w.set_drum_omega(DrumConfig::omega(24.0));
    w
}

fn assert_identical(a: &World, b: &World) {
    assert_eq!(a.step_count(), b.step_count());
    let (ga, gb) = (&a.grains, &b.grains);
    assert_eq!(ga.id, gb.id);
    for (name, x, y) in [
        ("x", &ga.x, &gb.x),
        ("y", &ga.y, &gb.y),
        ("vx", &ga.vx, &gb.vx),
        ("vy", &ga.vy, &gb.vy),
        ("omega", &ga.omega, &gb.omega),
        ("angle", &ga.angle, &gb.angle),
    ] {
        let bits_a: Vec<u64> = x.iter().map(|v| v.to_bits()).collect();
        let bits_b: Vec<u64> = y.iter().map(|v| v.to_bits()).collect();
        assert!(bits_a == bits_b, "{name} differs");
    }
    assert_eq!(snapshot::save(a), snapshot::save(b));
}

#[test]
fn one_and_two_threads_give_bit_identical_states_after_2000_steps() {
    let mut one = started(1);
    let mut two = started(2);
    one.advance(2000).unwrap();
    two.advance(2000).unwrap();
    // The thread count is a setting, not state: compare with it equalised.
    two.params.threads = 1;
    assert_identical(&one, &two);
    assert!(
        one.contacts().len() > 900,
        "the bed must be in contact: {}",
        one.contacts().len()
    );
}

#[test]
fn save_at_1000_restore_and_continue_is_bit_identical_at_2000() {
    let mut straight = started(1);
    let mut resumed = started(1);
    resumed.advance(1000).unwrap();
    let bytes = snapshot::save(&resumed);
    drop(resumed);
    let mut resumed = snapshot::restore(&bytes).unwrap();
    resumed.advance(1000).unwrap();
    straight.advance(2000).unwrap();
    assert_identical(&straight, &resumed);
}

#[test]
fn damaged_state_files_are_refused() {
    let w = started(1);
    let mut bytes = snapshot::save(&w);
    let n = bytes.len();
    assert!(snapshot::restore(&bytes[..n - 100]).is_err());
    bytes[n / 2] ^= 1;
    let err = snapshot::restore(&bytes).err().unwrap();
    assert!(err.to_string().contains("checksum"), "{err}");
    assert!(snapshot::restore(b"PAR1 not a state").is_err());
}
