//! The engine cases of docs/physics.md §6, each against its analytic value.

use drumrheo_engine::grains::GrainSet;
use drumrheo_engine::world::Activation;
use drumrheo_engine::{EngineParams, World};
use drumrheo_run::packing::{build_world, settle};
use drumrheo_run::DrumConfig;

const DENSITY: f64 = 2700.0;

fn params(dt: f64, gravity: f64) -> EngineParams {
    EngineParams {
        dt,
        theta: 0.5,
        gravity,
        e_n: 0.46,
        e_n_wall: 0.46,
        e_t: 0.0,
        mu: 0.4,
        mu_wall: 0.95,
        tol: 1e-10,
        check_every: 1,
        max_checks: 1000,
        relaxation: 1.0,
        alert: 0.05 * 3.3e-3,
        resort_every: 0,
        threads: 1,
        max_speed: 100.0,
        mean_diameter: 3.3e-3,
        activation: Activation::PredictedGap,
        chebyshev_rho: 0.0,
    }
}

fn one_disk(x: f64, y: f64, r: f64) -> GrainSet {
    let mut g = GrainSet::default();
    g.push(x, y, r, DENSITY);
    g
}

#[test]
fn free_fall_is_exact_to_round_off() {
    // θ = 1/2 is the trapezoidal rule: exact for constant acceleration.
    let (h, g0) = (1e-3, 9.81);
    let mut w = World::new(params(h, g0), one_disk(0.0, 1.0, 1.5e-3));
    w.grains.vx[0] = 0.3;
    w.grains.vy[0] = 2.0;
    w.advance(1000).unwrap();
    let t = w.time();
    assert!((t - 1.0).abs() < 1e-15);
    let y = 1.0 + 2.0 * t - 0.5 * g0 * t * t;
    assert!(
        (w.grains.y[0] - y).abs() < 1e-12,
        "{} vs {y}",
        w.grains.y[0]
    );
    assert!((w.grains.x[0] - 0.3 * t).abs() < 1e-13);
    assert!((w.grains.vy[0] - (2.0 - g0 * t)).abs() < 1e-12);
}

#[test]
fn resting_disk_keeps_its_gap_and_carries_its_weight() {
    let (big_r, r) = (0.05, 1.65e-3);
    let d = 2.0 * r;
    // A hair of overlap so the contact is active from the first step.
    let y0 = -(big_r - r) - 1e-12;
    let mut w = World::new(params(5e-4, 9.81), one_disk(0.0, y0, r)).with_drum(big_r, 0.0);
    let gap0 = big_r - w.grains.y[0].abs() - r;
    let m = w.grains.mass(0);
    for _ in 0..10_000 {
        w.step().unwrap();
        let gap = big_r - w.grains.y[0].abs() - r;
        assert!((gap - gap0).abs() < 1e-6 * d, "gap drift {}", gap - gap0);
        // R_n / h = m g (docs/physics.md §6), to solver round-off.
        let f_n = w.contacts().r_n[0] / w.params.dt;
        assert!(
            (f_n - m * 9.81).abs() < 1e-9 * m * 9.81,
            "{f_n} vs {}",
            m * 9.81
        );
    }
    assert_eq!(w.contacts().len(), 1);
    let f = w.stats().wall_force;
    assert!((f[1] - m * 9.81).abs() < 1e-9 * m * 9.81 && f[0].abs() < 1e-12);
}

#[test]
fn normal_wall_impact_rebounds_with_e_n() {
    let r = 1.5e-3;
    let mut p = params(1e-4, 0.0);
    p.e_n_wall = 0.46;
    let mut w = World::new(p, one_disk(0.0, r + 2e-4, r)).with_segment([-1.0, 0.0], [1.0, 0.0]);
    w.grains.vy[0] = -1.0;
    for _ in 0..100 {
        w.step().unwrap();
    }
    let ratio = -w.grains.vy[0] / -1.0;
    assert!((ratio - 0.46).abs() < 0.01 * 0.46, "rebound ratio {ratio}");
    assert!(w.grains.y[0] > r + 1e-3, "it must have left the wall");
}

/// A disk moving at v onto a plane from a gap gap0 with θhv < gap0 < hv: the contact is open
/// at q̃ (g̃ = gap0 − θhv > 0) but closes during the step (docs/physics.md §2.4). Returns the
/// gaps and the vertical velocities at the end of steps 1 and 2.
fn impact_within_a_step(activation: Activation) -> ([f64; 2], [f64; 2]) {
    let (r, v, gap0) = (1.65e-3, 0.5, 0.35e-3);
    let mut p = params(1e-3, 9.81);
    p.activation = activation;
    let mut w = World::new(p, one_disk(0.0, r + gap0, r)).with_segment([-1.0, 0.0], [1.0, 0.0]);
    w.grains.vy[0] = -v;
    let mut gap = [0.0; 2];
    let mut vy = [0.0; 2];
    for k in 0..2 {
        w.step().unwrap();
        gap[k] = w.grains.y[0] - r;
        vy[k] = w.grains.vy[0];
    }
    (gap, vy)
}

#[test]
fn impact_within_a_step_penetrates_with_the_predicted_gap_and_stops_with_the_gap_term() {
    let (h, g0, v, gap0, e) = (1e-3, 9.81, 0.5, 0.35e-3, 0.46);
    let g_pred = gap0 - 0.5 * h * v;
    let tol = 1e-15; // m, round-off on positions of ~2e-3 m
                     // Predicted gap: step 1 is free flight, overlap v h + g h²/2 − gap0 (4.7 % d); step 2
                     // sees the contact closed and rebounds with e_n (v + g h), penetrating θh(1 − e_n)|v_1| more.
    let (gap, vy) = impact_within_a_step(Activation::PredictedGap);
    let overlap_1 = v * h + 0.5 * g0 * h * h - gap0;
    assert!(
        (-gap[0] - overlap_1).abs() < tol,
        "{} vs {overlap_1}",
        -gap[0]
    );
    assert!((vy[1] - e * (v + g0 * h)).abs() < 1e-12, "{}", vy[1]);
    let overlap_2 = overlap_1 + 0.5 * h * (1.0 - e) * (v + g0 * h);
    assert!(
        (-gap[1] - overlap_2).abs() < tol,
        "{} vs {overlap_2}",
        -gap[1]
    );
    // Gap term: step 1 stops the disk exactly at contact, moving at g̃/(θh); step 2 rebounds
    // with e_n times that speed, not the impact speed, and penetrates (1 − e_n) g̃.
    let (gap, vy) = impact_within_a_step(Activation::GapTerm);
    assert!(
        gap[0].abs() < tol,
        "overlap {} m at the end of the impact step",
        -gap[0]
    );
    let v_stop = g_pred / (0.5 * h);
    assert!((vy[0] + v_stop).abs() < 1e-12, "{} vs {}", vy[0], -v_stop);
    assert!(
        (vy[1] - e * v_stop).abs() < 1e-12,
        "{} vs {}",
        vy[1],
        e * v_stop
    );
    assert!((-gap[1] - (1.0 - e) * g_pred).abs() < tol, "{}", -gap[1]);
    // Closing gap: the same impact (g̃ + 2θh u⁻_n = gap0 − 3θhv < 0) enters the step, bit for bit
    // as with the gap term.
    assert_eq!(impact_within_a_step(Activation::ClosingGap), (gap, vy));
}

/// With `closing_gap` an open candidate enters only if it closes within the step at twice its
/// velocity at the start of the step; with `gap_term` every open candidate does.
#[test]
fn closing_gap_lets_in_only_the_candidates_that_close() {
    let (r, h) = (1.65e-3, 1e-3);
    let contacts = |activation: Activation, gap0: f64, v: f64| {
        let mut p = params(h, 0.0);
        p.activation = activation;
        p.alert = 0.6e-3;
        let mut w = World::new(p, one_disk(0.0, r + gap0, r)).with_segment([-1.0, 0.0], [1.0, 0.0]);
        w.grains.vy[0] = -v;
        w.step().unwrap();
        w.contacts().gap.len()
    };
    // At rest 0.3 mm above the plane, within the alert distance: open and not closing.
    assert_eq!(contacts(Activation::GapTerm, 0.3e-3, 0.0), 1);
    assert_eq!(contacts(Activation::ClosingGap, 0.3e-3, 0.0), 0);
    // Moving away: not closing either.
    assert_eq!(contacts(Activation::ClosingGap, 0.3e-3, -0.2), 0);
    // g̃ = 0.5 mm − θhv enters when g̃ − 2θhv < 0, i.e. v > 0.5 mm / (3θh) = 0.33 m/s.
    assert_eq!(contacts(Activation::ClosingGap, 0.5e-3, 0.3), 0);
    assert_eq!(contacts(Activation::ClosingGap, 0.5e-3, 0.4), 1);
}

#[test]
fn head_on_impact_keeps_momentum_and_rebounds_with_e_n() {
    let mut g = GrainSet::default();
    g.push(-2.0e-3, 0.0, 1.5e-3, DENSITY);
    g.push(2.0e-3, 0.0, 1.8e-3, DENSITY);
    let mut w = World::new(params(1e-5, 0.0), g);
    w.grains.vx[0] = 1.0;
    w.grains.vx[1] = -0.5;
    let (m0, m1) = (w.grains.mass(0), w.grains.mass(1));
    let p0 = m0 * 1.0 + m1 * -0.5;
    for _ in 0..400 {
        w.step().unwrap();
        let p = m0 * w.grains.vx[0] + m1 * w.grains.vx[1];
        assert!(
            (p - p0).abs() <= 1e-15 * p0.abs().max(m0),
            "momentum {p} vs {p0}"
        );
        assert!(w.grains.vy[0] == 0.0 && w.grains.vy[1] == 0.0);
    }
    let rel_after = w.grains.vx[1] - w.grains.vx[0];
    let ratio = rel_after / 1.5;
    assert!((ratio - 0.46).abs() < 0.01 * 0.46, "rebound ratio {ratio}");
}

/// A disk touching a straight wall inclined at `alpha`, released from rest.
fn incline(alpha: f64, mu: f64) -> (f64, f64) {
    let r = 1.5e-3;
    let mut p = params(1e-4, 9.81);
    p.mu_wall = mu;
    let (c, s) = (alpha.cos(), alpha.sin());
    // Wall through the origin, going down to the right; n = (sin α, cos α) points into the disk.
    let a = [-c, s];
    let b = [c, -s];
    let mut w = World::new(p, one_disk(r * s - 1e-14, r * c - 1e-14, r)).with_segment(a, b);
    let steps = 2000;
    w.advance(steps).unwrap();
    let t = w.time();
    let v_along = w.grains.vx[0] * c - w.grains.vy[0] * s;
    (v_along / t, w.grains.omega[0] / t)
}

#[test]
fn incline_rolls_without_sliding_below_tan_alpha_3mu() {
    let (alpha, mu) = (20f64.to_radians(), 0.2);
    assert!(alpha.tan() < 3.0 * mu);
    let (acc, spin) = incline(alpha, mu);
    let expected = 2.0 / 3.0 * 9.81 * alpha.sin();
    assert!(
        (acc - expected).abs() < 1e-6 * expected,
        "{acc} vs {expected}"
    );
    // Rolling down to the right turns the disk clockwise: ω̇ = −a / r.
    assert!(
        (spin + expected / 1.5e-3).abs() < 1e-6 * expected / 1.5e-3,
        "{spin}"
    );
}

#[test]
fn incline_slides_above_tan_alpha_3mu() {
    let (alpha, mu) = (40f64.to_radians(), 0.2);
    assert!(alpha.tan() > 3.0 * mu);
    let (acc, spin) = incline(alpha, mu);
    let expected = 9.81 * (alpha.sin() - mu * alpha.cos());
    assert!(
        (acc - expected).abs() < 1e-6 * expected,
        "{acc} vs {expected}"
    );
    let spin_up = 2.0 * mu * 9.81 * alpha.cos() / 1.5e-3;
    assert!(
        (spin + spin_up).abs() < 1e-6 * spin_up,
        "{spin} vs {spin_up}"
    );
}

#[test]
fn single_disk_in_rotating_drum_rolls_without_slip() {
    let (big_r, r) = (0.05, 1.65e-3);
    let omega_drum = 6.0 * std::f64::consts::TAU / 60.0;
    let mut p = params(5e-4, 9.81);
    p.tol = 1e-6;
    p.check_every = 5;
    let mut w = World::new(p, one_disk(0.0, -(big_r - r) - 1e-12, r)).with_drum(big_r, omega_drum);
    w.advance(4000).unwrap();
    // Rolling without slip about the bottom: ω r = Ω R at the contact, averaged over the
    // rolling-pendulum oscillation that the spin-up leaves behind.
    let n = 80_000;
    let mut sum = 0.0;
    for _ in 0..n {
        w.step().unwrap();
        sum += w.grains.omega[0];
    }
    let mean = sum / n as f64;
    let expected = omega_drum * big_r / r;
    assert!(
        (mean - expected).abs() < 0.01 * expected,
        "{mean} vs {expected}"
    );
}

#[test]
fn small_drum_rolls_continuously_with_a_steady_surface() {
    // The quick preset at its faster speed: a 1040-disk drum of ~50 d at 20 rpm (tol 1e-3).
    let mut config = DrumConfig::preset("quick").unwrap();
    let rpm = 20.0;
    config.drum.rpm = vec![rpm];
    let mut w = build_world(&config, 7).unwrap();
    let settled = settle(&mut w, &config, |_| true).unwrap();
    assert!(settled.settled, "{settled:?}");
    let omega = DrumConfig::omega(rpm);
    w.set_drum_omega(omega);
    let turn = (60.0 / rpm / config.solver.dt).round() as u64;
    w.advance(turn).unwrap();
    let wall_speed = omega.abs() * config.drum.radius;
    let (mut angles, mut fastest_in_drum_frame, mut unconverged) = (Vec::new(), Vec::new(), 0);
    for k in 0..2 * turn {
        let s = *w.step().unwrap();
        unconverged += u64::from(!s.converged);
        if k % 10 == 0 {
            angles.push(w.surface_angle_deg());
            let g = &w.grains;
            let fastest = (0..g.len())
                .map(|i| (g.vx[i] + omega * g.y[i]).hypot(g.vy[i] - omega * g.x[i]))
                .fold(0.0, f64::max);
            fastest_in_drum_frame.push(fastest / wall_speed);
        }
    }
    let mean_of = |a: &[f64]| a.iter().sum::<f64>() / a.len() as f64;
    let mean = mean_of(&angles);
    let rms = (angles.iter().map(|a| (a - mean).powi(2)).sum::<f64>() / angles.len() as f64).sqrt();
    let (first, second) = angles.split_at(angles.len() / 2);
    let drift = mean_of(second) - mean_of(first);
    let slowest_flow = fastest_in_drum_frame
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    eprintln!(
        "surface angle: mean {mean:.2}°, rms {rms:.2}°, turn-to-turn drift {drift:.2}°; \
         fastest grain in the drum frame never below {slowest_flow:.2} ΩR"
    );
    // The former quick drum (390 disks, D ≈ 32 d, 24 rpm, tol 1.666e-4, 1 ms) flowed without
    // pause but pulsed: over seeds 7–14 the two-turn mean was 26.9–28.4°, the rms 2.8–5.1°,
    // the difference of consecutive turn means at most 2.2°, the fastest grain relative to
    // the drum never slower than 0.75 ΩR. The present drum rolls more steadily (issue 10:
    // docs/validation.md); these bounds were set for the former one and are kept as they
    // are: they leave room for other realisations and still fail a bed that slips (angle
    // near 0), slumps (the whole bed co-rotating at rest between avalanches) or has not
    // reached a steady state.
    assert!(mean > 15.0 && mean < 35.0, "mean surface angle {mean}");
    assert!(
        drift.abs() < 4.0,
        "surface angle drifts by {drift}° between turns (mean {mean})"
    );
    assert!(rms < 6.0, "surface angle breathes by {rms}° rms");
    assert!(
        slowest_flow > 0.3,
        "the flow paused: fastest grain at {slowest_flow} ΩR in the drum frame"
    );
    assert!(
        (unconverged as f64) < 0.01 * (2 * turn) as f64,
        "{unconverged} unconverged of {}",
        2 * turn
    );
    // No grain outside the drum: every centre inside, and no wall overlap beyond 0.2 d (RST_CLB
    // never pushes overlaps back; the benchmark measures a p99 of 3–5 % d and a max of 10–18 %).
    let d = config.mean_diameter();
    for i in 0..w.grains.len() {
        let dist = (w.grains.x[i].powi(2) + w.grains.y[i].powi(2)).sqrt();
        let overlap = dist + w.grains.radius[i] - config.drum.radius;
        assert!(
            overlap < 0.2 * d,
            "grain slot {i} overlaps the wall by {} d",
            overlap / d
        );
    }
}

#[test]
fn paper_packing_settles_with_the_free_surface_near_the_centre() {
    // docs/physics.md §1: 7183 disks cover 0.775 of half the drum, so at a settled bulk volume
    // fraction near 0.8 the free surface passes near the centre (measured: about −4 d, i.e.
    // −0.06 R, at ν ≈ 0.84).
    let config = DrumConfig::preset("paper").unwrap();
    let mut w = build_world(&config, 11).unwrap();
    let report = settle(&mut w, &config, |_| true).unwrap();
    assert!(report.settled, "{report:?}");
    let big_r = config.drum.radius;
    let g = &w.grains;
    let mut tops: Vec<f64> = (0..g.len())
        .filter(|&i| g.x[i].abs() < 0.05)
        .map(|i| g.y[i] + g.radius[i])
        .collect();
    tops.sort_by(f64::total_cmp);
    let surface = tops[tops.len() - 5];
    assert!(
        surface > -0.08 * big_r && surface < 0.02 * big_r,
        "surface at {surface} m"
    );
    for i in 0..g.len() {
        assert!((g.x[i].powi(2) + g.y[i].powi(2)).sqrt() + g.radius[i] < big_r * 1.001);
    }
}
