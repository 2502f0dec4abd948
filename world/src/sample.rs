//! `knowmesh world sample`: a robot driving one edge over and over, as CSV,
//! to show the battery curve and the floor's conditions and events.

use std::fmt::Write;

use ontology::EdgeIdx;

use crate::error::WorldError;
use crate::World;

/// Most rows (and most traversals) one sample may take.
pub const MAX_SAMPLE_TRAVERSALS: usize = 2_000_000;

pub(crate) fn sample_csv(
    world: &World,
    robot: &str,
    e: EdgeIdx,
    from_s: f64,
    to_s: f64,
    step_s: f64,
) -> Result<String, WorldError> {
    let src = "sample";
    if e as usize >= world.map().edge_count() {
        return Err(WorldError::invalid(
            src,
            "edge",
            format!("edge index {e} is not in map {}", world.map().name()),
        ));
    }
    if !(from_s.is_finite() && from_s >= 0.0) {
        return Err(WorldError::invalid(
            src,
            "from_s",
            format!("{from_s} must be finite and >= 0"),
        ));
    }
    if !(to_s.is_finite() && to_s > from_s) {
        return Err(WorldError::invalid(
            src,
            "to_s",
            format!("{to_s} must be finite and after from_s = {from_s}"),
        ));
    }
    if !(step_s.is_finite() && step_s > 0.0) {
        return Err(WorldError::invalid(
            src,
            "step_s",
            format!("{step_s} must be finite and above 0"),
        ));
    }
    if (to_s - from_s) / step_s > MAX_SAMPLE_TRAVERSALS as f64 {
        return Err(WorldError::invalid(
            src,
            "step_s",
            format!("more than {MAX_SAMPLE_TRAVERSALS} rows"),
        ));
    }
    let mut body = world.body_powered_on(robot, from_s);
    let mut out = String::from("t_s,soc,battery_factor,floor_factor,expected_s,sampled_s\n");
    let mut t = from_s;
    let mut next_row = from_s;
    let mut driven = 0usize;
    while t < to_s {
        driven += 1;
        if driven > MAX_SAMPLE_TRAVERSALS {
            return Err(WorldError::invalid(
                src,
                "to_s",
                format!("the robot would drive the edge more than {MAX_SAMPLE_TRAVERSALS} times; shorten the range"),
            ));
        }
        let record = t >= next_row;
        let (soc, g, rho, expected) = (
            body.soc,
            world.speed_factor(&body, t),
            world.floor_factor(e, t),
            world.expected_time(&body, e, t),
        );
        let trav = world.traverse(&mut body, e, t);
        if record {
            let _ = writeln!(
                out,
                "{t:.3},{soc:.6},{g:.6},{rho:.6},{expected:.6},{:.6}",
                trav.travel_time_s
            );
            // The first tick after t, computed from the start so rows do not drift.
            next_row = from_s + (((t - from_s) / step_s).floor() + 1.0) * step_s;
        }
        t += trav.travel_time_s;
        if trav.needs_swap {
            t += world.swap_battery(&mut body, t);
        }
    }
    Ok(out)
}
