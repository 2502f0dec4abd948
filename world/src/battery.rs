//! The battery speed factor `g(soc, tau)` of a Li-ion-like pack.
//!
//! `g = 1 - linear (1 - soc) - knee exp(-soc / knee_soc) - sag exp(-tau / sag_tau_s)`:
//! right after power-on the cell voltage sags (the `sag` term fades over a
//! couple of minutes), then a long slow plateau (the `linear` term), then the
//! knee as the pack empties (the `knee` term). Defaults: 0.10, 0.30, 0.06,
//! 0.06, 120 s (spec/world.md).

use crate::scenario::Battery;

/// `g` for state of charge `soc` (clamped to `[0, 1]`) and `tau_s` seconds
/// since power-on or the last swap. In (0, 1] for a valid [`Battery`].
#[inline]
pub fn speed_factor(b: &Battery, soc: f64, tau_s: f64) -> f64 {
    let soc = if soc.is_nan() {
        0.0
    } else {
        soc.clamp(0.0, 1.0)
    };
    let tau_s = if tau_s.is_nan() { 0.0 } else { tau_s.max(0.0) };
    1.0 - b.linear * (1.0 - soc)
        - b.knee * (-soc / b.knee_soc).exp()
        - b.sag * (-tau_s / b.sag_tau_s).exp()
}
