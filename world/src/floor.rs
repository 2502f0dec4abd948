//! Floor zones and their roughness `rho(z, t)`: base roughness times a
//! condition (a Markov chain over smooth / worn / bad) times scheduled events
//! times a slow drift.
//!
//! Everything random is drawn once, at construction, from counter streams
//! keyed by the zone's name, so that a zone's floor does not depend on which
//! other zones the map has or on the order of calls:
//! - condition: switching times up to the horizon, looked up by binary search;
//! - drift: the exact discrete Ornstein-Uhlenbeck (AR(1)) chain on the drift
//!   grid, precomputed up to the horizon (as the factor `exp(x)`) and looked up
//!   by index, so evaluation is O(1) at any `t`.
//!
//! Beyond the horizon (48 h of mission time by default) condition and drift
//! repeat with the horizon as period (`t mod horizon`); scheduled events are
//! never wrapped.

use std::collections::BTreeSet;

use ontology::{EdgeIdx, Map};

use crate::rng::{self, tag};
use crate::scenario::{Floor, Scenario, ZoneLayout};

/// Dense index of a floor zone in its [`World`](crate::World).
/// Zones are numbered in the order of their names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct ZoneId(pub u32);

/// A zone's condition: what has happened to its floor lately.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Condition {
    Smooth,
    Worn,
    Bad,
}

impl Condition {
    const ALL: [Condition; 3] = [Condition::Smooth, Condition::Worn, Condition::Bad];
    fn index(self) -> usize {
        match self {
            Condition::Smooth => 0,
            Condition::Worn => 1,
            Condition::Bad => 2,
        }
    }
}

/// The zones of a map: named ones and 5 m grid cells for edges without a name.
#[derive(Debug, Clone)]
pub(crate) struct ZoneTable {
    /// Sorted, unique.
    names: Vec<String>,
    of_edge: Vec<u32>,
}

impl ZoneTable {
    pub(crate) fn new(map: &Map, floor: &Floor) -> ZoneTable {
        if floor.zone_layout == ZoneLayout::PerEdge {
            return ZoneTable::per_edge(map);
        }
        let grid_m = floor.grid_m;
        let (min_x, min_y, _, _) = map.bounds();
        let edge_zone: Vec<String> = (0..map.edge_count() as EdgeIdx)
            .map(|e| match map.edge_zone(e) {
                Some(z) => z.to_string(),
                None => {
                    let edge = map.edge(e);
                    let (a, b) = (map.node(edge.origin), map.node(edge.dest));
                    let mx = 0.5 * (a.x + b.x) - min_x;
                    let my = 0.5 * (a.y + b.y) - min_y;
                    grid_cell_name(mx, my, grid_m)
                }
            })
            .collect();
        let mut set: BTreeSet<String> = map.zones().iter().map(|z| z.id.clone()).collect();
        set.extend(map.nodes().iter().filter_map(|n| n.zone.clone()));
        set.extend(edge_zone.iter().cloned());
        let names: Vec<String> = set.into_iter().collect();
        let of_edge = edge_zone
            .iter()
            .map(|z| {
                names
                    .binary_search(z)
                    .expect("every edge zone is in the set") as u32
            })
            .collect();
        ZoneTable { names, of_edge }
    }

    /// Every directed edge its own zone (no spatial structure).
    fn per_edge(map: &Map) -> ZoneTable {
        let edge_zone: Vec<String> = (0..map.edge_count() as EdgeIdx)
            .map(|e| {
                let (o, d) = map.edge_ids(e);
                format!("e{e}-{o}-{d}")
            })
            .collect();
        let mut names = edge_zone.clone();
        names.sort();
        // The index prefix makes every name unique.
        let of_edge = edge_zone
            .iter()
            .map(|z| names.binary_search(z).expect("a name of the set") as u32)
            .collect();
        ZoneTable { names, of_edge }
    }

    pub(crate) fn find(&self, name: &str) -> Option<ZoneId> {
        self.names
            .binary_search_by(|n| n.as_str().cmp(name))
            .ok()
            .map(|i| ZoneId(i as u32))
    }

    pub(crate) fn names(&self) -> &[String] {
        &self.names
    }

    #[inline]
    pub(crate) fn of_edge(&self, e: EdgeIdx) -> ZoneId {
        ZoneId(self.of_edge[e as usize])
    }

    /// A short list of the zone names, for error messages: the named zones,
    /// then how many grid cells.
    pub(crate) fn describe(&self) -> String {
        const SHOW: usize = 20;
        let (grid, named): (Vec<&String>, Vec<&String>) =
            self.names.iter().partition(|n| is_grid_cell_name(n));
        let mut parts: Vec<String> = named.iter().take(SHOW).map(|n| n.to_string()).collect();
        if named.len() > SHOW {
            parts.push(format!("... ({} named zones)", named.len()));
        }
        if let (Some(first), Some(last)) = (grid.first(), grid.last()) {
            parts.push(format!(
                "{} grid cells z_<i>_<j> ({first} .. {last})",
                grid.len()
            ));
        }
        if parts.is_empty() {
            "no zones".to_string()
        } else {
            parts.join(", ")
        }
    }
}

fn is_grid_cell_name(name: &str) -> bool {
    let Some(rest) = name.strip_prefix("z_") else {
        return false;
    };
    let Some((i, j)) = rest.split_once('_') else {
        return false;
    };
    let digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
    digits(i) && digits(j)
}

/// Name of the grid cell holding a point given relative to the map's
/// bounding-box corner (so cell indices are never negative).
pub(crate) fn grid_cell_name(x: f64, y: f64, grid_m: f64) -> String {
    let i = (x / grid_m).floor().max(0.0) as u64;
    let j = (y / grid_m).floor().max(0.0) as u64;
    format!("z_{i}_{j}")
}

/// One zone's precomputed floor.
#[derive(Debug, Clone)]
struct ZoneFloor {
    rho0: f64,
    /// Start times of the condition segments; `switch_s[0] == 0`.
    switch_s: Vec<f64>,
    /// Condition of each segment.
    condition: Vec<Condition>,
    /// `exp(x_k)` of the drift at grid point `k`.
    drift: Vec<f64>,
    /// `(from_s, to_s, factor)`, in scenario order.
    events: Vec<(f64, f64, f64)>,
}

/// The floor of every zone of a map.
#[derive(Debug, Clone)]
pub(crate) struct FloorModel {
    table: ZoneTable,
    zones: Vec<ZoneFloor>,
    factors: [f64; 3],
    horizon_s: f64,
    step_s: f64,
}

impl FloorModel {
    /// Draws the floor. `scenario` must be valid against `map`.
    pub(crate) fn new(map: &Map, table: ZoneTable, scenario: &Scenario) -> FloorModel {
        let f = &scenario.floor;
        let seed = scenario.seed;
        let keys: Vec<u64> = table
            .names
            .iter()
            .map(|n| rng::fnv1a(n.as_bytes()))
            .collect();

        // Base roughness: scenario override, else the map's, else drawn.
        let mut rho0: Vec<Option<f64>> = vec![None; table.names.len()];
        for z in map.zones() {
            if let (Some(r), Some(id)) = (z.roughness, table.find(&z.id)) {
                rho0[id.0 as usize] = Some(r);
            }
        }
        for z in &scenario.zones {
            if let Some(id) = table.find(&z.zone) {
                rho0[id.0 as usize] = Some(z.roughness);
            }
        }
        // Exactly round(fraction * n) of the undeclared zones are rough: those
        // with the lowest draws (ties by name, so the choice is total).
        let mut undeclared: Vec<(f64, usize)> = (0..table.names.len())
            .filter(|&i| rho0[i].is_none())
            .map(|i| (rng::uniform(seed, tag::ROUGH, keys[i], 0), i))
            .collect();
        undeclared.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let n_rough = (f.rough_fraction * undeclared.len() as f64).round() as usize;
        for (rank, &(_, i)) in undeclared.iter().enumerate() {
            rho0[i] = Some(if rank < n_rough {
                f.rough_min
                    + (f.rough_max - f.rough_min) * rng::uniform(seed, tag::ROUGH_LEVEL, keys[i], 0)
            } else {
                1.0
            });
        }

        let zones = (0..table.names.len())
            .map(|i| {
                let (switch_s, condition) = draw_conditions(seed, keys[i], &f.dwell_s, f.horizon_s);
                ZoneFloor {
                    rho0: rho0[i].unwrap_or(1.0),
                    switch_s,
                    condition,
                    drift: draw_drift(
                        seed,
                        keys[i],
                        f.drift_sigma,
                        f.drift_tau_s,
                        f.drift_step_s,
                        f.horizon_s,
                    ),
                    events: Vec::new(),
                }
            })
            .collect::<Vec<_>>();
        let mut model = FloorModel {
            table,
            zones,
            factors: f.factors,
            horizon_s: f.horizon_s,
            step_s: f.drift_step_s,
        };
        for ev in &scenario.events {
            if let Some(id) = model.table.find(&ev.zone) {
                model.zones[id.0 as usize]
                    .events
                    .push((ev.from_s, ev.to_s, ev.factor));
            }
        }
        model
    }

    pub(crate) fn table(&self) -> &ZoneTable {
        &self.table
    }

    /// Mission time to use for the periodic parts (and the clamp of bad input).
    #[inline]
    fn wrapped(&self, t: f64) -> f64 {
        let t = clamp_time(t);
        if t < self.horizon_s {
            t
        } else {
            t % self.horizon_s
        }
    }

    #[inline]
    pub(crate) fn base_roughness(&self, z: ZoneId) -> f64 {
        self.zones[z.0 as usize].rho0
    }

    #[inline]
    pub(crate) fn condition(&self, z: ZoneId, t_s: f64) -> Condition {
        let zone = &self.zones[z.0 as usize];
        let t = self.wrapped(t_s);
        // switch_s[0] == 0 <= t, so the partition point is at least 1.
        let i = zone.switch_s.partition_point(|&s| s <= t) - 1;
        zone.condition[i]
    }

    #[inline]
    pub(crate) fn drift(&self, z: ZoneId, t_s: f64) -> f64 {
        let zone = &self.zones[z.0 as usize];
        let k = (self.wrapped(t_s) / self.step_s) as usize;
        zone.drift[k.min(zone.drift.len() - 1)]
    }

    #[inline]
    pub(crate) fn event_factor(&self, z: ZoneId, t_s: f64) -> f64 {
        let t = clamp_time(t_s);
        self.zones[z.0 as usize]
            .events
            .iter()
            .filter(|&&(from, to, _)| from <= t && t < to)
            .map(|&(_, _, f)| f)
            .product()
    }

    /// `rho(z, t)`: base roughness x condition x events x drift.
    #[inline]
    pub(crate) fn roughness(&self, z: ZoneId, t_s: f64) -> f64 {
        let cond = self.factors[self.condition(z, t_s).index()];
        self.base_roughness(z) * cond * self.event_factor(z, t_s) * self.drift(z, t_s)
    }
}

/// Negative, NaN or infinite mission times are read as 0 (the mission start),
/// so that a bad clock cannot make the world panic or return NaN.
#[inline]
pub(crate) fn clamp_time(t: f64) -> f64 {
    if t.is_finite() && t > 0.0 {
        t
    } else {
        0.0
    }
}

/// The condition chain of one zone up to `horizon_s`. It starts in its
/// stationary distribution (time shares proportional to the dwell times,
/// since every jump goes to one of the two other conditions with equal
/// chance), so the floor at t = 0 looks like the floor at any other time.
fn draw_conditions(
    seed: u64,
    key: u64,
    dwell_s: &[f64; 3],
    horizon_s: f64,
) -> (Vec<f64>, Vec<Condition>) {
    let total: f64 = dwell_s.iter().sum();
    let u0 = rng::uniform(seed, tag::COND0, key, 0) * total;
    let mut state = if u0 < dwell_s[0] {
        0
    } else if u0 < dwell_s[0] + dwell_s[1] {
        1
    } else {
        2
    };
    let mut switch_s = vec![0.0];
    let mut condition = vec![Condition::ALL[state]];
    let mut t = 0.0;
    for k in 0u64.. {
        t += rng::exponential(dwell_s[state], seed, tag::DWELL, key, k);
        if t >= horizon_s {
            break;
        }
        let step = if rng::uniform(seed, tag::JUMP, key, k) < 0.5 {
            1
        } else {
            2
        };
        state = (state + step) % 3;
        switch_s.push(t);
        condition.push(Condition::ALL[state]);
    }
    (switch_s, condition)
}

/// The drift of one zone: the exact AR(1) discretisation of an OU process
/// with stationary deviation `sigma` and reversion time `tau_s`, one value per
/// grid point, started from its stationary distribution; stored as `exp(x)`.
fn draw_drift(
    seed: u64,
    key: u64,
    sigma: f64,
    tau_s: f64,
    step_s: f64,
    horizon_s: f64,
) -> Vec<f64> {
    let n = (horizon_s / step_s).ceil() as usize + 1;
    let a = (-step_s / tau_s).exp();
    let innovation = sigma * (1.0 - a * a).sqrt();
    let mut x = sigma * rng::normal(seed, tag::DRIFT, key, 0);
    let mut out = Vec::with_capacity(n);
    out.push(x.exp());
    for k in 1..n as u64 {
        x = a * x + innovation * rng::normal(seed, tag::DRIFT, key, k);
        out.push(x.exp());
    }
    out
}
