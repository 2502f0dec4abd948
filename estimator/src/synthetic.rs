//! A small self-contained synthetic fleet, for this crate's tests, accuracy
//! example and benchmarks: a grid map, robots with a mechanical factor and a
//! drifting battery, zones whose floor changes (including one scheduled
//! spill), and the scoring of an estimator against the truth.
//!
//! Not the world simulator (that is the `world` crate, the experiment's
//! ground truth); this is deliberately simpler, so that the estimator crate
//! can be tested on its own, with known answers.

use ontology::map::{EdgeSpec, Node, NodeKind};
use ontology::{EdgeIdx, Map, MapError, MissionTime, Observation, NS_PER_S};

use crate::{build, EstimatorConfig, EstimatorError};

/// A `w × h` grid of nodes `spacing` metres apart, two-way edges between
/// neighbours, corner nodes are ports, zones are 2×2 blocks of nodes.
pub fn grid_map(w: usize, h: usize, spacing: f64) -> Result<Map, MapError> {
    let id = |i: usize, j: usize| format!("n{i}_{j}");
    let mut nodes = Vec::new();
    for j in 0..h {
        for i in 0..w {
            let corner = (i == 0 || i + 1 == w) && (j == 0 || j + 1 == h);
            nodes.push(Node {
                id: id(i, j),
                x: i as f64 * spacing,
                y: j as f64 * spacing,
                kind: if corner {
                    NodeKind::Port
                } else {
                    NodeKind::Junction
                },
                zone: Some(format!("z{}_{}", i / 2, j / 2)),
                region: None,
            });
        }
    }
    let mut edges = Vec::new();
    for j in 0..h {
        for i in 0..w {
            let mut link = |a: String, b: String| {
                edges.push(EdgeSpec {
                    origin: a,
                    dest: b,
                    length: None,
                    zone: None,
                    speed_limit: None,
                    bidirectional: true,
                })
            };
            if i + 1 < w {
                link(id(i, j), id(i + 1, j));
            }
            if j + 1 < h {
                link(id(i, j), id(i, j + 1));
            }
        }
    }
    Map::new("grid", "synthetic grid", nodes, edges)
}

/// Deterministic SplitMix64 generator (no external crate needed).
#[derive(Debug, Clone)]
pub struct Rng(u64);

impl Rng {
    pub fn new(seed: u64) -> Self {
        Rng(seed ^ 0x9E37_79B9_7F4A_7C15)
    }
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.uniform().max(1e-300);
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }
    pub fn below(&mut self, n: usize) -> usize {
        (self.uniform() * n as f64) as usize % n.max(1)
    }
}

/// What the synthetic fleet looks like.
#[derive(Debug, Clone)]
pub struct FleetSim {
    pub robots: usize,
    /// Simulated duration, seconds.
    pub duration_s: f64,
    pub seed: u64,
    /// Nominal speed, m/s.
    pub v0: f64,
    /// Log-noise sd of one traversal.
    pub noise_sd: f64,
    /// Battery: speed loss at empty (g goes from 1 to 1 − this), and the
    /// time a battery lasts, seconds.
    pub battery_loss: f64,
    pub battery_s: f64,
    /// Floor conditions switch with this mean dwell time, seconds (0: never).
    pub floor_dwell_s: f64,
    /// A spill: zone index, from, to (seconds), factor.
    pub spill: Option<(usize, f64, f64, f64)>,
    /// Probability that a robot's next edge stays in its home half of the map.
    pub home_bias: f64,
}

impl Default for FleetSim {
    fn default() -> Self {
        FleetSim {
            robots: 4,
            duration_s: 4.0 * 3600.0,
            seed: 1,
            v0: 0.5,
            noise_sd: 0.05,
            battery_loss: 0.3,
            battery_s: 2.0 * 3600.0,
            floor_dwell_s: 40.0 * 60.0,
            spill: Some((0, 3600.0, 5400.0, 3.0)),
            home_bias: 0.75,
        }
    }
}

/// One simulated traversal and the truth behind it.
#[derive(Debug, Clone)]
pub struct Traversal {
    pub robot: usize,
    pub edge: EdgeIdx,
    pub obs: Observation,
}

/// Robot id of robot `i` in a simulation.
pub fn robot_id(i: usize) -> String {
    format!("r{i}")
}

/// Zone of each edge (dense index), as the synthetic floor uses it.
fn zones(map: &Map) -> (Vec<usize>, usize) {
    let mut names: Vec<&str> = Vec::new();
    let idx = (0..map.edge_count() as EdgeIdx)
        .map(|e| {
            let z = map.edge_zone(e).unwrap_or("");
            match names.iter().position(|n| *n == z) {
                Some(i) => i,
                None => {
                    names.push(z);
                    names.len() - 1
                }
            }
        })
        .collect();
    (idx, names.len())
}

/// Simulates the fleet on `map`; traversals in order of start time.
pub fn simulate(map: &Map, sim: &FleetSim) -> Vec<Traversal> {
    let mut rng = Rng::new(sim.seed);
    let (edge_zone, nz) = zones(map);
    // Floor: base roughness (a fifth of the zones rough) and a condition
    // switching among smooth / worn / bad.
    let base: Vec<f64> = (0..nz)
        .map(|_| {
            if rng.uniform() < 0.2 {
                1.3 + 0.3 * rng.uniform()
            } else {
                1.0
            }
        })
        .collect();
    let levels = [1.0, 1.6, 3.0];
    let weights = [0.55, 0.3, 0.15];
    let mut switches: Vec<Vec<(f64, f64)>> = Vec::with_capacity(nz);
    for _ in 0..nz {
        let mut t = 0.0;
        let mut v = Vec::new();
        loop {
            let u = rng.uniform();
            let lvl = if u < weights[0] {
                levels[0]
            } else if u < weights[0] + weights[1] {
                levels[1]
            } else {
                levels[2]
            };
            v.push((t, lvl));
            if sim.floor_dwell_s <= 0.0 {
                break;
            }
            t += -sim.floor_dwell_s * (1.0 - rng.uniform()).ln();
            if t > sim.duration_s {
                break;
            }
        }
        switches.push(v);
    }
    let rho = |z: usize, t: f64| -> f64 {
        let sw = &switches[z];
        let i = sw.partition_point(|s| s.0 <= t).saturating_sub(1);
        let mut r = base[z] * sw[i].1;
        if let Some((sz, from, to, f)) = sim.spill {
            if z == sz % nz && t >= from && t < to {
                r *= f;
            }
        }
        r
    };
    let (x0, x1, _, _) = map.bounds();
    let mid = 0.5 * (x0 + x1);
    let mut out = Vec::new();
    for r in 0..sim.robots {
        let kappa = 0.85 + 0.3 * rng.uniform();
        let phase = rng.uniform() * sim.battery_s;
        let home_left = r % 2 == 0;
        let in_home = |n: u32| (map.node(n).x <= mid) == home_left;
        let mut node = (0..map.node_count() as u32)
            .find(|&n| in_home(n))
            .unwrap_or(0);
        let mut t = rng.uniform() * 30.0;
        let mut seq = 0;
        while t < sim.duration_s {
            let outs = map.out_edges(node);
            if outs.is_empty() {
                break;
            }
            let home: Vec<EdgeIdx> = outs
                .iter()
                .copied()
                .filter(|&e| in_home(map.edge(e).dest))
                .collect();
            let e = if !home.is_empty() && rng.uniform() < sim.home_bias {
                home[rng.below(home.len())]
            } else {
                outs[rng.below(outs.len())]
            };
            let edge = map.edge(e);
            let v = edge.speed_limit.map_or(sim.v0, |s| s.min(sim.v0));
            let charge = ((t + phase) % sim.battery_s) / sim.battery_s;
            let g = 1.0 - sim.battery_loss * charge;
            let x = edge.length / (v * kappa * g)
                * rho(edge_zone[e as usize], t)
                * (sim.noise_sd * rng.normal()).exp();
            let x = x.clamp(1e-3, 86_400.0);
            let started_at = (t * NS_PER_S as f64) as MissionTime;
            let finished_at = ((t + x) * NS_PER_S as f64) as MissionTime;
            seq += 1;
            let (o, d) = map.edge_ids(e);
            out.push(Traversal {
                robot: r,
                edge: e,
                obs: Observation {
                    robot: robot_id(r),
                    seq,
                    origin: o.to_string(),
                    dest: d.to_string(),
                    started_at,
                    finished_at,
                    travel_time_s: x,
                    held_s: 0.0,
                },
            });
            t += x + 2.0;
            node = edge.dest;
        }
    }
    out.sort_by_key(|tr| (tr.obs.started_at, tr.robot));
    out
}

/// Error figures of one estimator on one simulated series.
#[derive(Debug, Clone, Copy, Default)]
pub struct Score {
    /// Mean absolute percentage error of the estimate made at departure, %.
    pub mape: f64,
    /// Root mean square error, seconds.
    pub rmse: f64,
    /// MAPE on edges the robot itself had not driven for `away_s` (or never), %.
    pub mape_away: f64,
    pub count: usize,
    pub count_away: usize,
    /// Whether every estimate was finite, positive, with finite non-negative variance.
    pub all_sane: bool,
}

/// Scores `config` on `traversals`: every robot runs its own estimator; an
/// observation reaches it when the traversal finishes (its own always, its
/// peers' when `sharing`); the estimate is made at departure.
pub fn score(
    map: &std::sync::Arc<Map>,
    traversals: &[Traversal],
    robots: usize,
    config: &EstimatorConfig,
    sharing: bool,
    away_s: f64,
) -> Result<Score, EstimatorError> {
    let mut ests = (0..robots)
        .map(|r| build(config, map.clone(), &robot_id(r)))
        .collect::<Result<Vec<_>, _>>()?;
    // Observations in order of finishing time: (finished_at, index).
    let mut pending: Vec<(MissionTime, usize)> = traversals
        .iter()
        .enumerate()
        .map(|(i, tr)| (tr.obs.finished_at, i))
        .collect();
    pending.sort();
    let mut next = 0;
    let mut last_own: Vec<Vec<Option<MissionTime>>> = vec![vec![None; map.edge_count()]; robots];
    let away_ns = (away_s * NS_PER_S as f64) as MissionTime;
    let mut s = Score {
        all_sane: true,
        ..Score::default()
    };
    let (mut ape, mut se, mut ape_away) = (0.0, 0.0, 0.0);
    for tr in traversals {
        let now = tr.obs.started_at;
        while next < pending.len() && pending[next].0 <= now {
            let o = &traversals[pending[next].1];
            for (r, est) in ests.iter_mut().enumerate() {
                if r == o.robot || sharing {
                    est.observe(o.edge, o.obs.view());
                }
            }
            next += 1;
        }
        let e = ests[tr.robot].estimate(tr.edge, now);
        s.all_sane &=
            e.mean.is_finite() && e.mean > 0.0 && e.variance.is_finite() && e.variance >= 0.0;
        let truth = tr.obs.travel_time_s;
        let pe = ((e.mean - truth) / truth).abs();
        ape += pe;
        se += (e.mean - truth).powi(2);
        s.count += 1;
        let seen = last_own[tr.robot][tr.edge as usize];
        if seen.is_none_or(|t| now.saturating_sub(t) > away_ns) {
            ape_away += pe;
            s.count_away += 1;
        }
        last_own[tr.robot][tr.edge as usize] = Some(now);
    }
    s.mape = 100.0 * ape / s.count.max(1) as f64;
    s.rmse = (se / s.count.max(1) as f64).sqrt();
    s.mape_away = 100.0 * ape_away / s.count_away.max(1) as f64;
    Ok(s)
}
