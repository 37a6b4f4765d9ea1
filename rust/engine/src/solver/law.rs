//! The RST_CLB local law (docs/physics.md §2.4–2.5), written once: Signorini–Coulomb with
//! Newton restitution, solved for one contact with every other impulse fixed. The scalar sweep,
//! the blocked AVX2 sweep and the reference sweep all call [`rst_clb`].

use super::lanes::Lane;

/// What the local solve of one contact reads (one value per lane).
#[derive(Clone, Copy)]
pub(super) struct LocalProblem<L> {
    /// U_f = Ũ − W r_old: the contact's local velocity, restitution and wall terms included,
    /// without its own impulse.
    pub uf_n: L,
    pub uf_t: L,
    /// 1 / W_nn; W_tt = 3 W_nn for disks (I = m r²/2) against disks or walls
    /// (docs/physics.md §2.3).
    pub inv_w_nn: L,
    pub mu: L,
    pub r_n_old: L,
    pub r_t_old: L,
}

/// New impulses (r_n, r_t) of docs/physics.md §2.5: opening when U_f,n ≥ 0; otherwise
/// r_n = −U_f,n / W_nn with the stick trial r_t = −U_f,t / W_tt, projected onto the Coulomb
/// cone (slide, r_t = μ r_n sign(−U_f,t)) when outside; then relaxed towards the old impulses
/// by ω_r.
///
/// Branch-free (both outcomes computed, one selected) so that the same lines serve one contact
/// or four lanes; with `f64` the opening case gives the same +0 impulses as an early return.
/// Relaxation is skipped exactly when ω_r = 1, so the default costs nothing and rounds nothing.
#[inline(always)]
pub(super) fn rst_clb<L: Lane>(p: LocalProblem<L>, relaxation: f64) -> (L, L) {
    let closing = p.uf_n.lt(L::splat(0.0));
    let r_n = (-p.uf_n * p.inv_w_nn).masked(closing);
    let stick_t = (-p.uf_t * p.inv_w_nn * L::splat(1.0 / 3.0)).masked(closing);
    let bound = p.mu * r_n;
    let slides = stick_t.abs().gt(bound);
    let r_t = L::select(slides, bound.copysign(-p.uf_t), stick_t);
    if relaxation == 1.0 {
        return (r_n, r_t);
    }
    let (new, old) = (L::splat(relaxation), L::splat(1.0 - relaxation));
    (new * r_n + old * p.r_n_old, new * r_t + old * p.r_t_old)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn solve(uf_n: f64, uf_t: f64, mu: f64) -> (f64, f64) {
        let w_nn = 4.0;
        let p = LocalProblem {
            uf_n,
            uf_t,
            inv_w_nn: 1.0 / w_nn,
            mu,
            r_n_old: 0.3,
            r_t_old: -0.1,
        };
        rst_clb(p, 1.0)
    }

    /// The three cases of docs/physics.md §2.5, checked against §2.4's conditions on
    /// Ũ = U_f + W r (W_nn = 4, W_tt = 12).
    #[test]
    fn law_satisfies_signorini_and_coulomb() {
        // Separating: no impulse.
        assert_eq!(solve(0.5, -2.0, 0.5), (0.0, 0.0));
        assert_eq!(solve(0.0, 1.0, 0.5), (0.0, 0.0));
        // Closing inside the cone: sticks, Ũ = 0.
        let (r_n, r_t) = solve(-2.0, 0.6, 0.5);
        assert_eq!(r_n, 0.5);
        assert!((-2.0 + 4.0 * r_n).abs() < 1e-15 && (0.6 + 12.0 * r_t).abs() < 1e-15);
        // Closing outside the cone: slides against U_f,t at |r_t| = μ r_n, Ũ_n = 0.
        for uf_t in [30.0, -30.0] {
            let (r_n, r_t) = solve(-2.0, uf_t, 0.5);
            assert_eq!(r_n, 0.5);
            assert_eq!(r_t, -0.25 * uf_t.signum());
        }
    }

    #[test]
    fn relaxation_blends_new_and_old_impulses() {
        let p = LocalProblem {
            uf_n: -2.0,
            uf_t: 0.6,
            inv_w_nn: 0.25,
            mu: 0.5,
            r_n_old: 0.3,
            r_t_old: -0.1,
        };
        let (r_n, r_t) = rst_clb(p, 0.5);
        assert!((r_n - 0.4).abs() < 1e-15 && (r_t + 0.075).abs() < 1e-15);
    }
}
