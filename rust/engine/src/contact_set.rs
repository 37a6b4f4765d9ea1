//! The active contacts of the last step as columns, by slot ([`ContactSet`]): what callers and
//! records read, kept apart from the solver's hot per-contact data.

use crate::walls::Partner;

/// Active contacts of the last step, in solver order (cold data, for callers and records).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ContactSet {
    pub slot_i: Vec<u32>,
    pub partner: Vec<Partner>,
    pub cx: Vec<f64>,
    pub cy: Vec<f64>,
    pub nx: Vec<f64>,
    pub ny: Vec<f64>,
    /// Gap at the predicted configuration q̃, m (≤ 0 for active contacts).
    pub gap: Vec<f64>,
    pub r_n: Vec<f64>,
    pub r_t: Vec<f64>,
}

impl ContactSet {
    pub fn len(&self) -> usize {
        self.slot_i.len()
    }
    pub fn is_empty(&self) -> bool {
        self.slot_i.is_empty()
    }
    /// One contact at point `c` with normal `n`, its impulses still to come.
    pub(crate) fn push(
        &mut self,
        slot_i: u32,
        partner: Partner,
        c: [f64; 2],
        n: [f64; 2],
        gap: f64,
    ) {
        self.slot_i.push(slot_i);
        self.partner.push(partner);
        self.cx.push(c[0]);
        self.cy.push(c[1]);
        self.nx.push(n[0]);
        self.ny.push(n[1]);
        self.gap.push(gap);
    }

    /// Appends `other`'s contacts (those columns `push` fills).
    pub(crate) fn extend(&mut self, other: &ContactSet) {
        self.slot_i.extend_from_slice(&other.slot_i);
        self.partner.extend_from_slice(&other.partner);
        self.cx.extend_from_slice(&other.cx);
        self.cy.extend_from_slice(&other.cy);
        self.nx.extend_from_slice(&other.nx);
        self.ny.extend_from_slice(&other.ny);
        self.gap.extend_from_slice(&other.gap);
    }

    pub(crate) fn clear(&mut self) {
        self.slot_i.clear();
        self.partner.clear();
        self.cx.clear();
        self.cy.clear();
        self.nx.clear();
        self.ny.clear();
        self.gap.clear();
        self.r_n.clear();
        self.r_t.clear();
    }
}
