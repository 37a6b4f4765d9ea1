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
