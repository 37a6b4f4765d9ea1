//! `GrainSet`: the disks, as structure-of-arrays indexed by *slot*.
//!
//! Slots are re-ordered from time to time for spatial locality ([`GrainSet::permute`]); `id`
//! maps each slot to the grain's stable id, which is what callers and records see.

use std::f64::consts::PI;

#[derive(Debug, Clone, Default, PartialEq)]
pub struct GrainSet {
    pub id: Vec<u32>,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    /// Rotation angle α, rad (disks are isotropic; kept for completeness of the state).
    pub angle: Vec<f64>,
    pub vx: Vec<f64>,
    pub vy: Vec<f64>,
    /// Angular velocity, rad/s, counter-clockwise positive.
    pub omega: Vec<f64>,
    pub radius: Vec<f64>,
    /// 1/m with m = ρπr² (mass per unit thickness, kg/m).
    pub inv_mass: Vec<f64>,
    /// 1/I with I = m r²/2.
    pub inv_inertia: Vec<f64>,
}

impl GrainSet {
    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    pub fn push(&mut self, x: f64, y: f64, radius: f64, density: f64) -> u32 {
        let id = self.len() as u32;
        let mass = density * PI * radius * radius;
        self.id.push(id);
        self.x.push(x);
        self.y.push(y);
        self.angle.push(0.0);
        self.vx.push(0.0);
        self.vy.push(0.0);
        self.omega.push(0.0);
        self.radius.push(radius);
        self.inv_mass.push(1.0 / mass);
        self.inv_inertia.push(2.0 / (mass * radius * radius));
        id
    }

    pub fn mass(&self, slot: usize) -> f64 {
        1.0 / self.inv_mass[slot]
    }

    pub fn max_radius(&self) -> f64 {
        self.radius.iter().fold(0.0, |m, &r| m.max(r))
    }

    pub fn kinetic_energy(&self) -> f64 {
        (0..self.len())
            .map(|i| {
                let v2 = self.vx[i] * self.vx[i] + self.vy[i] * self.vy[i];
                0.5 * v2 / self.inv_mass[i]
                    + 0.5 * self.omega[i] * self.omega[i] / self.inv_inertia[i]
            })
            .sum()
    }

    /// Re-orders slots: new slot `k` holds what old slot `order[k]` held.
    pub fn permute(&mut self, order: &[u32]) {
        fn apply<T: Copy>(v: &mut Vec<T>, order: &[u32]) {
            let permuted: Vec<T> = order.iter().map(|&k| v[k as usize]).collect();
            *v = permuted;
        }
        apply(&mut self.id, order);
        apply(&mut self.x, order);
        apply(&mut self.y, order);
        apply(&mut self.angle, order);
        apply(&mut self.vx, order);
        apply(&mut self.vy, order);
        apply(&mut self.omega, order);
        apply(&mut self.radius, order);
        apply(&mut self.inv_mass, order);
        apply(&mut self.inv_inertia, order);
    }

    /// slot_of[id] = slot.
    pub fn slots_by_id(&self) -> Vec<u32> {
        let mut slot_of = vec![0u32; self.len()];
        for (slot, &id) in self.id.iter().enumerate() {
            slot_of[id as usize] = slot as u32;
        }
        slot_of
    }
}
