//! Observation: what records and statistics read from a [`World`] between steps, by stable
//! grain id — per-grain state and contact moments, the active contacts, the surface angle.
//! Nothing here changes the state, so observing never perturbs a run.

use crate::walls::Partner;
use crate::world::World;

/// Contact status as recorded: 0 open (no impulse), 1 stick, 2 slip.
pub fn contact_status(r_n: f64, r_t: f64, mu: f64) -> u8 {
    if r_n <= 0.0 {
        0
    } else if r_t.abs() >= mu * r_n * (1.0 - 1e-9) {
        2
    } else {
        1
    }
}

/// Id-ordered per-grain records of the current state (reused buffers).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GrainRecords {
    pub radius: Vec<f64>,
    pub x: Vec<f64>,
    pub y: Vec<f64>,
    pub vx: Vec<f64>,
    pub vy: Vec<f64>,
    pub omega: Vec<f64>,
    pub sxx: Vec<f64>,
    pub sxy: Vec<f64>,
    pub syx: Vec<f64>,
    pub syy: Vec<f64>,
    pub n_contacts: Vec<u16>,
}

/// Id-ordered records of the active contacts (forces in N per m).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ContactRecords {
    pub i: Vec<i32>,
    pub j: Vec<i32>,
    pub cx: Vec<f64>,
    pub cy: Vec<f64>,
    pub nx: Vec<f64>,
    pub ny: Vec<f64>,
    pub gap: Vec<f64>,
    pub f_n: Vec<f64>,
    pub f_t: Vec<f64>,
    pub status: Vec<u8>,
}

impl World {
    /// Per-grain records by id: state, contact moment S = Σ ℓ ⊗ f (f = impulse / h, ℓ from
    /// the grain's centre at q̃ to the contact point) and the number of loaded contacts.
    pub fn grain_records(&self, out: &mut GrainRecords) {
        let g = &self.grains;
        let n = g.len();
        for v in [
            &mut out.radius,
            &mut out.x,
            &mut out.y,
            &mut out.vx,
            &mut out.vy,
            &mut out.omega,
            &mut out.sxx,
            &mut out.sxy,
            &mut out.syx,
            &mut out.syy,
        ] {
            v.clear();
            v.resize(n, 0.0);
        }
        out.n_contacts.clear();
        out.n_contacts.resize(n, 0);
        for s in 0..n {
            let id = g.id[s] as usize;
            out.radius[id] = g.radius[s];
            out.x[id] = g.x[s];
            out.y[id] = g.y[s];
            out.vx[id] = g.vx[s];
            out.vy[id] = g.vy[s];
            out.omega[id] = g.omega[s];
        }
        let h = self.params.dt;
        let c = &self.contacts;
        let predicted = self.x_pred.len() == n;
        for k in 0..c.len() {
            let (r_n, r_t) = (c.r_n[k], c.r_t[k]);
            if r_n == 0.0 && r_t == 0.0 {
                continue;
            }
            let (nx, ny) = (c.nx[k], c.ny[k]);
            let f = [(r_n * nx - r_t * ny) / h, (r_n * ny + r_t * nx) / h];
            let mut add = |slot: usize, sign: f64| {
                let id = g.id[slot] as usize;
                let (px, py) = if predicted {
                    (self.x_pred[slot], self.y_pred[slot])
                } else {
                    (g.x[slot], g.y[slot])
                };
                let l = [c.cx[k] - px, c.cy[k] - py];
                out.sxx[id] += sign * l[0] * f[0];
                out.sxy[id] += sign * l[0] * f[1];
                out.syx[id] += sign * l[1] * f[0];
                out.syy[id] += sign * l[1] * f[1];
                out.n_contacts[id] = out.n_contacts[id].saturating_add(1);
            };
            add(c.slot_i[k] as usize, 1.0);
            if let Partner::Grain(j) = c.partner[k] {
                add(j as usize, -1.0);
            }
        }
    }

    /// The active contacts by grain id (j = −1 drum, −2−k segment k), forces in N per m.
    pub fn contact_records(&self, out: &mut ContactRecords) {
        let c = &self.contacts;
        let g = &self.grains;
        let h = self.params.dt;
        *out = ContactRecords::default();
        for k in 0..c.len() {
            let (j, mu) = match c.partner[k] {
                Partner::Grain(j) => (g.id[j as usize] as i32, self.params.mu),
                Partner::Drum => (-1, self.params.mu_wall),
                Partner::Segment(s) => (-2 - s as i32, self.params.mu_wall),
            };
            out.i.push(g.id[c.slot_i[k] as usize] as i32);
            out.j.push(j);
            out.cx.push(c.cx[k]);
            out.cy.push(c.cy[k]);
            out.nx.push(c.nx[k]);
            out.ny.push(c.ny[k]);
            out.gap.push(c.gap[k]);
            out.f_n.push(c.r_n[k] / h);
            out.f_t.push(c.r_t[k] / h);
            out.status.push(contact_status(c.r_n[k], c.r_t[k], mu));
        }
    }

    /// Angle of the free surface from the horizontal, degrees, positive when the bed is raised
    /// on the side the drum carries it to for CCW rotation (+x). For a bed with a flat surface
    /// in a circle, the line from the axis to the bed's centroid is perpendicular to the surface.
    pub fn surface_angle_deg(&self) -> f64 {
        let g = &self.grains;
        let (mut sx, mut sy, mut sm) = (0.0, 0.0, 0.0);
        for i in 0..g.len() {
            let m = 1.0 / g.inv_mass[i];
            sx += m * g.x[i];
            sy += m * g.y[i];
            sm += m;
        }
        if sm == 0.0 {
            return 0.0;
        }
        (sx / sm).atan2(-(sy / sm)).to_degrees()
    }
}
