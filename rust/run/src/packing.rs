//! Initial packing and settling (issue: the protocol starts from a settled random packing).
//!
//! Disks are dealt onto a hexagonal lattice of spacing 1.05 d_max filling the drum from the
//! bottom up, each jittered inside its lattice cell by less than the clearance, so no two
//! disks (and no disk and the wall) overlap. The seed decides the diameters, the jitter and
//! which sites of the top row are used; gravity then settles the bed with the drum at rest.

use rand_core::Rng;
use rand_pcg::Pcg64Mcg;

use drumrheo_engine::grains::GrainSet;
use drumrheo_engine::World;

use crate::config::{engine_params, DrumConfig};
use crate::error::{Error, Result};
use crate::seeds::rng_from_seed;

fn uniform(rng: &mut Pcg64Mcg) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Places `config.n_grains()` disks without overlap in the lower part of the drum.
pub fn pack(config: &DrumConfig, rng: &mut Pcg64Mcg) -> Result<GrainSet> {
    let n = config.n_grains() as usize;
    let (d_min, d_max) = (config.grains.d_min, config.grains.d_max);
    let lattice = Lattice::new(config);
    let s = lattice.spacing;
    let mut rows: Vec<Vec<[f64; 2]>> = Vec::new();
    let mut total = 0;
    let mut k = 0;
    while total < n {
        let row = lattice.row(k).ok_or_else(|| too_few(config, total))?;
        let mut sites = Vec::new();
        let mut m = row.first;
        while row.x(m) <= row.half {
            sites.push([row.x(m), row.y]);
            m += 1;
        }
        total += sites.len();
        rows.push(sites);
        k += 1;
    }
    // The top row is partly used: take a random subset of its sites (Fisher–Yates).
    let excess = total - n;
    if let Some(top) = rows.last_mut() {
        for i in (1..top.len()).rev() {
            let j = (uniform(rng) * (i + 1) as f64) as usize;
            top.swap(i, j.min(i));
        }
        let keep = top.len() - excess;
        top.truncate(keep);
        top.sort_by(|a, b| a[0].total_cmp(&b[0]));
    }
    let mut grains = GrainSet::default();
    for site in rows.iter().flatten() {
        let d = d_min + (d_max - d_min) * uniform(rng);
        let r = 0.5 * d;
        let clearance = 0.99 * (0.5 * s - r);
        let (a, rho) = (
            uniform(rng) * std::f64::consts::TAU,
            clearance * uniform(rng).sqrt(),
        );
        grains.push(
            site[0] + rho * a.cos(),
            site[1] + rho * a.sin(),
            r,
            config.grains.density,
        );
    }
    Ok(grains)
}

/// The triangular lattice `pack` deals its sites from: rows bottom-up, 1.05 d_max apart, inside
/// the drum less half a spacing.
struct Lattice {
    spacing: f64,
    row_height: f64,
    reach: f64,
}

/// One row of the lattice: sites at `x(m)` for `m` from `first` while `x(m) <= half`.
struct LatticeRow {
    y: f64,
    offset: f64,
    spacing: f64,
    half: f64,
    first: i64,
}

impl Lattice {
    fn new(config: &DrumConfig) -> Self {
        let spacing = 1.05 * config.grains.d_max;
        Lattice {
            spacing,
            row_height: spacing * 3f64.sqrt() / 2.0,
            reach: config.drum.radius - 0.5 * spacing,
        }
    }

    /// Row `k` from the bottom; `None` above the drum.
    fn row(&self, k: u64) -> Option<LatticeRow> {
        let y = -self.reach + k as f64 * self.row_height;
        if y > self.reach {
            return None;
        }
        let half = (self.reach * self.reach - y * y).max(0.0).sqrt();
        let offset = if k.is_multiple_of(2) {
            0.0
        } else {
            0.5 * self.spacing
        };
        Some(LatticeRow {
            y,
            offset,
            spacing: self.spacing,
            half,
            first: ((-half - offset) / self.spacing).ceil() as i64,
        })
    }
}

impl LatticeRow {
    fn x(&self, m: i64) -> f64 {
        self.offset + m as f64 * self.spacing
    }
}

fn too_few(config: &DrumConfig, fit: impl std::fmt::Display) -> Error {
    let (n, d_max, big_r) = (config.n_grains(), config.grains.d_max, config.drum.radius);
    Error::config(
        "grains.n",
        format!(
            "grains.n = {n}: only {fit} disks of d_max = {d_max} fit in a drum of radius \
             {big_r} m; allowed: fewer disks or a larger drum"
        ),
    )
}

/// `pack`'s error when the drum's lattice holds fewer than `config.n_grains()` sites, found by
/// counting the sites the way `pack` deals them (no allocation, stops at n) so that validation
/// refuses such a config before any run starts rather than in every run.
pub fn check_fits(config: &DrumConfig) -> Result<()> {
    let n = config.n_grains() as u64;
    let lattice = Lattice::new(config);
    let mut total = 0u64;
    let mut k = 0u64;
    while total < n {
        let row = lattice.row(k).ok_or_else(|| too_few(config, total))?;
        let mut m = row.first;
        while row.x(m) <= row.half && total < n {
            total += 1;
            m += 1;
        }
        k += 1;
    }
    Ok(())
}

/// The world of one run: packed from `seed`, drum at rest, ready to settle.
pub fn build_world(config: &DrumConfig, seed: u64) -> Result<World> {
    config.validate()?;
    let mut rng = rng_from_seed(seed);
    let grains = pack(config, &mut rng)?;
    Ok(World::new(engine_params(config), grains).with_drum(config.drum.radius, 0.0))
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SettleReport {
    pub steps: u64,
    pub time: f64,
    pub mean_kinetic_energy: f64,
    pub settled: bool,
}

/// When settling ends: the mean kinetic energy per grain below `settle_ke · m̄ g d̄`, after at
/// least `settle_min_s`, and at the latest after `settle_max_s`. One definition for
/// [`settle`] and the run protocol, which steps the same loop between checkpoints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SettleCriterion {
    /// Mean kinetic energy per grain below which the bed counts as settled, J per m.
    pub threshold: f64,
    pub min_steps: u64,
    pub max_steps: u64,
}

impl SettleCriterion {
    pub fn new(world: &World, config: &DrumConfig) -> Self {
        let n = world.grains.len().max(1) as f64;
        let mean_mass = (0..world.grains.len())
            .map(|i| world.grains.mass(i))
            .sum::<f64>()
            / n;
        let (min_steps, max_steps) = Self::step_bounds(config);
        Self {
            threshold: config.protocol.settle_ke
                * mean_mass
                * world.params.gravity
                * config.mean_diameter(),
            min_steps,
            max_steps,
        }
    }

    /// (min, max) settling steps from `settle_min_s`, `settle_max_s` and the step.
    pub fn step_bounds(config: &DrumConfig) -> (u64, u64) {
        let (p, h) = (&config.protocol, config.solver.dt);
        (
            (p.settle_min_s / h).ceil() as u64,
            (p.settle_max_s / h).ceil().max(1.0) as u64,
        )
    }

    pub fn settled(&self, steps: u64, mean_kinetic_energy: f64) -> bool {
        steps >= self.min_steps && mean_kinetic_energy < self.threshold
    }
}

/// Steps with the drum at rest until the [`SettleCriterion`] holds or its step bound passes.
/// `on_progress(fraction)` is called every few steps and may stop the run by returning false.
pub fn settle(
    world: &mut World,
    config: &DrumConfig,
    mut on_progress: impl FnMut(f64) -> bool,
) -> Result<SettleReport> {
    let saved_omega = world.drum.map_or(0.0, |d| d.omega);
    world.set_drum_omega(0.0);
    let criterion = SettleCriterion::new(world, config);
    let n = world.grains.len().max(1) as f64;
    let h = world.params.dt;
    let max_steps = criterion.max_steps;
    let mut report = SettleReport {
        steps: 0,
        time: 0.0,
        mean_kinetic_energy: 0.0,
        settled: false,
    };
    for k in 1..=max_steps {
        let ke = world.step()?.kinetic_energy / n;
        report.steps = k;
        report.mean_kinetic_energy = ke;
        if criterion.settled(k, ke) {
            report.settled = true;
            break;
        }
        if k % 20 == 0 && !on_progress(k as f64 / max_steps as f64) {
            break;
        }
    }
    report.time = report.steps as f64 * h;
    world.set_drum_omega(saved_omega);
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::MAX_GRAINS;

    #[test]
    fn packing_has_no_overlap_and_depends_on_the_seed() {
        let config = DrumConfig::preset("quick").unwrap();
        let a = build_world(&config, 1).unwrap();
        let b = build_world(&config, 2).unwrap();
        let g = &a.grains;
        assert_eq!(g.len(), config.n_grains() as usize);
        for i in 0..g.len() {
            let dist = (g.x[i].powi(2) + g.y[i].powi(2)).sqrt();
            assert!(dist + g.radius[i] < config.drum.radius);
            assert!(
                g.radius[i] >= 0.5 * config.grains.d_min
                    && g.radius[i] <= 0.5 * config.grains.d_max
            );
            for j in i + 1..g.len() {
                let d = ((g.x[i] - g.x[j]).powi(2) + (g.y[i] - g.y[j]).powi(2)).sqrt();
                assert!(d > g.radius[i] + g.radius[j], "overlap {i} {j}");
            }
        }
        assert_ne!(a.grains.x, b.grains.x);
        // Seeds one bit apart must differ too (the generator ignores its lowest state bit).
        assert_ne!(build_world(&config, 3).unwrap().grains.x, b.grains.x);
        assert_eq!(a.grains, build_world(&config, 1).unwrap().grains);
    }

    #[test]
    fn too_many_disks_is_a_config_error() {
        let mut config = DrumConfig::preset("quick").unwrap();
        // More disks than the whole drum holds at the lattice's spacing (≈ 950 for the quick
        // drum of radius 0.063 m).
        config.grains.n = Some(2000);
        let err = build_world(&config, 1).err().expect("must fail");
        assert!(err.to_string().contains("grains.n = 2000"), "{err}");
    }

    #[test]
    fn validation_refuses_exactly_the_configs_pack_cannot_place() {
        let mut config = DrumConfig::preset("quick").unwrap();
        config.drum.radius = 0.02;
        let mut refused = 0;
        for n in 60..100 {
            config.grains.n = Some(n);
            let mut rng = rng_from_seed(1);
            assert_eq!(
                check_fits(&config).is_ok(),
                pack(&config, &mut rng).is_ok(),
                "n = {n}"
            );
            refused += usize::from(check_fits(&config).is_err());
        }
        assert!(refused > 0 && refused < 40, "{refused}");
        // A huge drum of few disks is counted in O(n), not O(lattice sites).
        config.drum.radius = 1.0e300;
        config.grains.n = Some(MAX_GRAINS);
        assert!(check_fits(&config).is_ok());
        config.grains.n = Some(MAX_GRAINS + 1);
        let err = config.validate().unwrap_err().to_string();
        assert!(
            err.starts_with("grains.n = 10000001") && err.contains("at most"),
            "{err}"
        );
    }
}
