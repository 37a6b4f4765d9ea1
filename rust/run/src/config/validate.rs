//! Validation of a `DrumConfig`: every field against its allowed range, once, at the boundary
//! (mod.rs says why); each error is one line naming the field, its value and the range.

use drumrheo_engine::world::Activation;

use super::{bad, DrumConfig, MAX_GRAINS};
use crate::error::{Error, Result};

impl DrumConfig {
    pub fn validate(&self) -> Result<()> {
        let finite = |field: &str, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(bad(field, v, "a finite number"))
            }
        };
        let positive = |field: &str, v: f64| {
            finite(field, v)?;
            if v > 0.0 {
                Ok(())
            } else {
                Err(bad(field, v, "> 0"))
            }
        };
        let unit = |field: &str, v: f64| {
            finite(field, v)?;
            if (0.0..=1.0).contains(&v) {
                Ok(())
            } else {
                Err(bad(field, v, "in [0, 1]"))
            }
        };
        let non_negative = |field: &str, v: f64| {
            finite(field, v)?;
            if v >= 0.0 {
                Ok(())
            } else {
                Err(bad(field, v, ">= 0"))
            }
        };
        let g = &self.grains;
        positive("drum.radius", self.drum.radius)?;
        if self.drum.rpm.is_empty() {
            return Err(bad("drum.rpm", "[]", "at least one speed"));
        }
        for &rpm in &self.drum.rpm {
            finite("drum.rpm", rpm)?;
            if rpm == 0.0 {
                return Err(bad(
                    "drum.rpm",
                    rpm,
                    "non-zero (the protocol records one turn)",
                ));
            }
        }
        positive("grains.d_min", g.d_min)?;
        positive("grains.d_max", g.d_max)?;
        if g.d_min > g.d_max {
            return Err(bad(
                "grains.d_min",
                g.d_min,
                &format!("<= grains.d_max = {}", g.d_max),
            ));
        }
        if g.d_max >= self.drum.radius {
            return Err(bad(
                "grains.d_max",
                g.d_max,
                &format!("< drum.radius = {}", self.drum.radius),
            ));
        }
        positive("grains.density", g.density)?;
        match (g.n, g.fill) {
            (Some(_), Some(_)) => {
                return Err(Error::config(
                    "grains.n",
                    "grains.n and grains.fill: give one of them, not both",
                ));
            }
            (None, None) => {
                return Err(Error::config(
                    "grains.n",
                    "grains.n: missing (or give grains.fill)",
                ));
            }
            (Some(n), None) => {
                if n < 1 {
                    return Err(bad("grains.n", n, ">= 1"));
                }
            }
            (None, Some(fill)) => {
                finite("grains.fill", fill)?;
                if !(fill > 0.0 && fill < 1.0) {
                    return Err(bad("grains.fill", fill, "0 < fill < 1"));
                }
            }
        }
        // Random loose placement cannot reach beyond ~0.8 of the drum's area.
        let fill = self.fill_fraction();
        if fill >= 0.8 {
            let field = if g.n.is_some() {
                "grains.n"
            } else {
                "grains.fill"
            };
            let value =
                g.n.map(|n| n.to_string())
                    .unwrap_or_else(|| format!("{:?}", g.fill));
            return Err(bad(
                field,
                value,
                &format!("a fill fraction < 0.8 of the drum area (this one: {fill:.3})"),
            ));
        }
        if self.n_grains() > MAX_GRAINS {
            let field = if g.n.is_some() {
                "grains.n"
            } else {
                "grains.fill"
            };
            let value = format!(
                "{} ({} disks)",
                g.n.map_or(g.fill.unwrap_or(0.0), f64::from),
                self.n_grains()
            );
            return Err(bad(field, value, &format!("at most {MAX_GRAINS} disks")));
        }
        crate::packing::check_fits(self)?;
        let c = &self.contact;
        unit("contact.e_n", c.e_n)?;
        unit("contact.e_n_wall", c.e_n_wall)?;
        unit("contact.e_t", c.e_t)?;
        non_negative("contact.mu", c.mu)?;
        non_negative("contact.mu_wall", c.mu_wall)?;
        let s = &self.solver;
        positive("solver.dt", s.dt)?;
        let d = self.mean_diameter();
        let fastest = self.drum.rpm.iter().fold(0.0f64, |m, r| m.max(r.abs()));
        let wall_step = Self::omega(fastest) * self.drum.radius * s.dt;
        if wall_step >= 0.1 * d {
            return Err(bad(
                "solver.dt",
                s.dt,
                &format!(
                    "ΩR·dt < 0.1 d: at {fastest} rpm dt < {:.3e} s",
                    0.1 * d / (Self::omega(fastest) * self.drum.radius)
                ),
            ));
        }
        finite("solver.theta", s.theta)?;
        if !(s.theta > 0.0 && s.theta <= 1.0) {
            return Err(bad("solver.theta", s.theta, "in (0, 1]"));
        }
        positive("solver.tol", s.tol)?;
        if s.check_every < 1 {
            return Err(bad("solver.check_every", s.check_every, ">= 1"));
        }
        if s.max_checks < 1 {
            return Err(bad("solver.max_checks", s.max_checks, ">= 1"));
        }
        finite("solver.relaxation", s.relaxation)?;
        if !(s.relaxation > 0.0 && s.relaxation <= 2.0) {
            return Err(bad("solver.relaxation", s.relaxation, "in (0, 2]"));
        }
        non_negative("solver.alert_d", s.alert_d)?;
        if s.alert_d > 1.0 {
            return Err(bad("solver.alert_d", s.alert_d, "in [0, 1] mean diameters"));
        }
        if !(1..=256).contains(&s.threads) {
            return Err(bad("solver.threads", s.threads, "1 to 256"));
        }
        positive("solver.max_speed", s.max_speed)?;
        if Activation::from_name(&s.activation).is_none() {
            return Err(bad(
                "solver.activation",
                format!("{:?}", s.activation),
                "\"predicted_gap\", \"gap_term\" or \"closing_gap\"",
            ));
        }
        finite("solver.chebyshev_rho", s.chebyshev_rho)?;
        if !(s.chebyshev_rho == 0.0 || (0.5..1.0).contains(&s.chebyshev_rho)) {
            return Err(bad(
                "solver.chebyshev_rho",
                s.chebyshev_rho,
                "0 (plain NLGS) or in [0.5, 1)",
            ));
        }
        let p = &self.protocol;
        if p.runs < 1 {
            return Err(bad("protocol.runs", p.runs, ">= 1"));
        }
        if p.n_frames < 1 {
            return Err(bad("protocol.n_frames", p.n_frames, ">= 1"));
        }
        non_negative("protocol.transient_turns", p.transient_turns)?;
        positive("protocol.settle_ke", p.settle_ke)?;
        non_negative("protocol.settle_min_s", p.settle_min_s)?;
        positive("protocol.settle_max_s", p.settle_max_s)?;
        if p.settle_max_s < p.settle_min_s {
            return Err(bad(
                "protocol.settle_max_s",
                p.settle_max_s,
                &format!(">= protocol.settle_min_s = {}", p.settle_min_s),
            ));
        }
        positive("protocol.checkpoint_s", p.checkpoint_s)?;
        if p.frames_per_row_group < 1 {
            return Err(bad(
                "protocol.frames_per_row_group",
                p.frames_per_row_group,
                ">= 1",
            ));
        }
        if p.frames_per_part < 1 {
            return Err(bad("protocol.frames_per_part", p.frames_per_part, ">= 1"));
        }
        for &rpm in &self.drum.rpm {
            self.steps_per_frame(rpm)?;
        }
        Ok(())
    }
}
