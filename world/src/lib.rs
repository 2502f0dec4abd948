//! # world: the simulated ground truth for travel times
//!
//! Decides how long robot `r` really takes to traverse edge `e` when it
//! starts at mission time `t` (shared/spec/world.md):
//!
//! ```text
//! X(r, e, t) = L(e) / (v0' * kappa(r) * g(r, t)) * rho(zone(e), t) * exp(eps)
//! ```
//!
//! with `v0' = min(v0, speed limit of e)`, a per-robot mechanical factor
//! `kappa`, a Li-ion-like battery factor `g` (power-on sag, plateau, knee),
//! the floor factor `rho` of the edge's zone (base roughness x a Markov
//! condition x scheduled events x an Ornstein-Uhlenbeck drift) and
//! log-normal noise. It also draws each robot's task sequence and home region.
//!
//! The odd-pass world (`passes.odd` in the scenario, off by default) adds
//! what belongs to one pass and not to the floor: a hold `H` (a person in
//! the aisle, an e-stop, a pallet, an operator's pause) added to a small
//! share of traversals, `X + H`, with a heavy-tailed length; and robots of
//! different speeds (a slow one, a fast one) through `kappa`.
//!
//! Everything is a pure function of map, scenario, seed and the robot's
//! state: random draws come from counter streams keyed by
//! `(seed, stream, FNV-1a of the id, index)`, never from a stateful RNG, so
//! separate processes and separate experiment arms see identical numbers
//! (common random numbers) whatever the order of calls. Floating-point
//! results are bit-identical for the same binary on the same platform (they
//! use `ln`, `exp`, `cos` from the platform's maths library).
//!
//! Not for: estimating anything (estimators must never read the world),
//! clocks, networking or files other than the scenario.
//!
//! ```
//! use std::sync::Arc;
//! use ontology::map::{EdgeSpec, Map, Node, NodeKind};
//! use world::{Scenario, World};
//!
//! let node = |id: &str, x: f64| Node { id: id.into(), x, y: 0.0, kind: NodeKind::Port, zone: None, region: None };
//! let edge = EdgeSpec { origin: "a".into(), dest: "b".into(), length: None, zone: None,
//!                       speed_limit: None, bidirectional: true };
//! let map = Map::new("line", "doc", vec![node("a", 0.0), node("b", 10.0)], vec![edge]).unwrap();
//! let scenario = Scenario::from_toml_str("[scenario]\nseed = 7\n", "doc").unwrap();
//! let world = World::new(Arc::new(map), scenario).unwrap();
//!
//! let mut body = world.body("r1");
//! let e = world.map().edge_idx("a", "b").unwrap();
//! let expected = world.expected_time(&body, e, 0.0);
//! let t = world.traverse(&mut body, e, 0.0);
//! assert!(t.travel_time_s > 0.0 && body.traversals == 1);
//! assert!((t.travel_time_s / expected).ln().abs() < 0.5);
//! ```

pub mod battery;
mod blocks;
mod error;
mod floor;
mod passes;
mod rng;
mod sample;
pub mod scenario;
mod tasks;

use std::sync::Arc;

use ontology::{EdgeIdx, Map, NodeIdx};

pub use blocks::BlockSpell;
pub use error::WorldError;
pub use floor::{Condition, ZoneId};
pub use scenario::{
    Battery, Blocks, Floor, FloorEvent, Passes, Scenario, ScheduledBlock, ZoneLayout, ZoneOverride,
};
pub use tasks::Region;

use blocks::BlockTable;
use floor::{FloorModel, ZoneTable};
use rng::tag;
use tasks::TaskPlan;

/// The state of one simulated robot that the world's truth depends on.
///
/// The world never keeps robot state: the caller owns the body and passes it
/// in, so any number of runs (arms) can share one [`World`].
#[derive(Debug, Clone, PartialEq)]
pub struct RobotBody {
    pub id: String,
    /// Mechanical factor, fixed for a run (in the odd-pass world, times
    /// the robot's speed factor).
    pub kappa: f64,
    /// State of charge in `[0, 1]`.
    pub soc: f64,
    /// Mission time of the last power-on or battery swap (`tau = t - this`).
    pub powered_on_at_s: f64,
    /// Traversals made so far: the index of the next noise draw.
    pub traversals: u64,
}

/// The outcome of one traversal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Traversal {
    /// The true (noisy) travel time, seconds, holds included.
    pub travel_time_s: f64,
    /// The part of it the robot stood held (a person, an e-stop, a
    /// pallet, an operator's pause: the odd-pass world), seconds; 0 when
    /// not held.
    pub hold_s: f64,
    /// The state of charge fell below `swap_below`: the next task is a swap.
    pub needs_swap: bool,
    /// State of charge spent.
    pub charge_spent: f64,
}

/// The simulated world: a map, a scenario and everything drawn from its seed.
#[derive(Debug, Clone)]
pub struct World {
    map: Arc<Map>,
    scenario: Scenario,
    floor: FloorModel,
    tasks: TaskPlan,
    blocks: BlockTable,
    /// `L(e) / min(v0, speed limit)`, seconds.
    nominal_s: Vec<f64>,
}

impl World {
    /// Validates `scenario` against `map` and draws the floor.
    pub fn new(map: Arc<Map>, scenario: Scenario) -> Result<World, WorldError> {
        scenario.validate()?;
        let table = ZoneTable::new(&map, &scenario.floor);
        scenario.check_names(&map, &table)?;
        let ports: Vec<NodeIdx> = match &scenario.ports {
            Some(ids) => ids.iter().filter_map(|p| map.node_idx(p)).collect(),
            None => map.ports(),
        };
        let tasks = TaskPlan::new(&map, ports, scenario.seed, scenario.home_fraction);
        let floor = FloorModel::new(&map, table, &scenario);
        let blocks = BlockTable::new(
            &map,
            &scenario.blocks,
            scenario.seed,
            scenario.floor.horizon_s,
        );
        let nominal_s = map
            .edges()
            .iter()
            .map(|e| e.length / e.speed_limit.map_or(scenario.v0, |v| v.min(scenario.v0)))
            .collect();
        Ok(World {
            map,
            scenario,
            floor,
            tasks,
            blocks,
            nominal_s,
        })
    }

    pub fn map(&self) -> &Map {
        &self.map
    }

    /// The map, shared.
    pub fn map_arc(&self) -> &Arc<Map> {
        &self.map
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The scenario's robot ids (`r1..rN` by default).
    pub fn robot_ids(&self) -> Vec<String> {
        self.scenario.robot_ids()
    }

    /// A robot's initial state, powered on at mission time 0: `kappa` and the
    /// state of charge are drawn from the robot's id (any id works, also one
    /// the scenario does not list, e.g. a late joiner).
    pub fn body(&self, robot: &str) -> RobotBody {
        self.body_powered_on(robot, 0.0)
    }

    /// A robot's initial state when it powers on at `t_s` (a late joiner).
    pub fn body_powered_on(&self, robot: &str, t_s: f64) -> RobotBody {
        let s = &self.scenario;
        let key = robot_key(robot);
        let u_kappa = rng::uniform(s.seed, tag::KAPPA, key, 0);
        let u_soc = rng::uniform(s.seed, tag::SOC0, key, 0);
        let speed = passes::speed(&s.passes, &s.robot_ids(), robot);
        RobotBody {
            id: robot.to_string(),
            kappa: (s.kappa_min + (s.kappa_max - s.kappa_min) * u_kappa) * speed,
            soc: s.battery.soc0_min + (s.battery.soc0_max - s.battery.soc0_min) * u_soc,
            powered_on_at_s: floor::clamp_time(t_s),
            traversals: 0,
        }
    }

    /// Every zone name, in [`ZoneId`] order.
    pub fn zone_names(&self) -> &[String] {
        self.floor.table().names()
    }

    /// The id of a zone by name.
    pub fn zone_id(&self, name: &str) -> Option<ZoneId> {
        self.floor.table().find(name)
    }

    /// The name of a zone.
    pub fn zone_name(&self, z: ZoneId) -> &str {
        &self.floor.table().names()[z.0 as usize]
    }

    /// The zone of an edge: the map's, else the grid cell holding its midpoint.
    /// Panics if `e` is not an edge of the map (as indexing would).
    #[inline]
    pub fn zone_of(&self, e: EdgeIdx) -> ZoneId {
        self.floor.table().of_edge(e)
    }

    /// `rho0(z)`: the base roughness of a zone.
    pub fn base_roughness(&self, z: ZoneId) -> f64 {
        self.floor.base_roughness(z)
    }

    /// The condition of a zone at `t_s`.
    pub fn condition(&self, z: ZoneId, t_s: f64) -> Condition {
        self.floor.condition(z, t_s)
    }

    /// `rho(z, t)`: the floor factor of a zone.
    #[inline]
    pub fn zone_factor(&self, z: ZoneId, t_s: f64) -> f64 {
        self.floor.roughness(z, t_s)
    }

    /// `rho(zone(e), t)`: the floor factor of an edge.
    #[inline]
    pub fn floor_factor(&self, e: EdgeIdx, t_s: f64) -> f64 {
        self.floor.roughness(self.zone_of(e), t_s)
    }

    /// `g(r, t)`: the battery speed factor of a body at `t_s`, in (0, 1].
    #[inline]
    pub fn speed_factor(&self, body: &RobotBody, t_s: f64) -> f64 {
        let tau = (floor::clamp_time(t_s) - body.powered_on_at_s).max(0.0);
        battery::speed_factor(&self.scenario.battery, body.soc, tau)
    }

    /// `L(e) / min(v0, speed limit)`: the time at nominal speed, seconds.
    #[inline]
    pub fn nominal_time(&self, e: EdgeIdx) -> f64 {
        self.nominal_s[e as usize]
    }

    /// The noise-free, hold-free travel time (what an oracle knows), seconds.
    #[inline]
    pub fn expected_time(&self, body: &RobotBody, e: EdgeIdx, t_s: f64) -> f64 {
        self.nominal_s[e as usize] / (body.kappa * self.speed_factor(body, t_s))
            * self.floor_factor(e, t_s)
    }

    /// The noise factor `exp(eps)` of traversal number `index` of a robot.
    #[inline]
    pub fn noise_factor(&self, robot: &str, index: u64) -> f64 {
        let z = rng::normal(self.scenario.seed, tag::NOISE, robot_key(robot), index);
        (self.scenario.noise_sigma * z).exp()
    }

    /// The hold of traversal number `index` of `robot` whose hold-free
    /// travel time is `free_s` (seconds; 0 unless the odd-pass world is on).
    #[inline]
    pub fn hold_s(&self, robot: &str, index: u64, free_s: f64) -> f64 {
        passes::hold_s(
            &self.scenario.passes,
            self.scenario.seed,
            robot_key(robot),
            index,
            free_s,
        )
    }

    /// What a robot's observation of a pass held for `hold_s` says it was
    /// held: all of it where robots see their holds (`passes.holds_seen`,
    /// the default: a held robot stands still), else nothing.
    pub fn seen_hold_s(&self, hold_s: f64) -> f64 {
        if self.scenario.passes.holds_seen {
            hold_s
        } else {
            0.0
        }
    }

    /// Drives `e` starting at `t_s`: the true travel time for traversal
    /// number `body.traversals` (with its hold, in the odd-pass world);
    /// spends `L * rho / E` of charge (standing held spends none) and
    /// counts the traversal. Does not allocate.
    #[inline]
    pub fn traverse(&self, body: &mut RobotBody, e: EdgeIdx, t_s: f64) -> Traversal {
        let rho = self.floor_factor(e, t_s);
        let g = self.speed_factor(body, t_s);
        let noise = self.noise_factor(&body.id, body.traversals);
        let free_s = self.nominal_s[e as usize] / (body.kappa * g) * rho * noise;
        let hold_s = self.hold_s(&body.id, body.traversals, free_s);
        let travel_time_s = free_s + hold_s;
        let b = &self.scenario.battery;
        let before = body.soc;
        body.soc = (body.soc - self.map.edge(e).length * rho / b.capacity_m).max(0.0);
        body.traversals += 1;
        Traversal {
            travel_time_s,
            hold_s,
            needs_swap: body.soc < b.swap_below,
            charge_spent: before - body.soc,
        }
    }

    /// Swaps the battery at `t_s`: returns the wait (`swap_s`); afterwards
    /// `soc = 1` and `tau` restarts when the swap ends.
    pub fn swap_battery(&self, body: &mut RobotBody, t_s: f64) -> f64 {
        let wait = self.scenario.battery.swap_s;
        body.soc = 1.0;
        body.powered_on_at_s = floor::clamp_time(t_s) + wait;
        wait
    }

    /// Whether edge `e` is blocked at `t_s` (a spell of the scenario's
    /// `[blocks]` shuts its aisle): a robot cannot drive it.
    #[inline]
    pub fn blocked(&self, e: EdgeIdx, t_s: f64) -> bool {
        self.blocks.blocked(e, t_s)
    }

    /// When the blockage of `e` at `t_s` ends; `None` if it is open.
    pub fn blocked_until(&self, e: EdgeIdx, t_s: f64) -> Option<f64> {
        self.blocks.blocked_until(e, t_s)
    }

    /// Every blocked spell drawn, by start.
    pub fn block_spells(&self) -> &[BlockSpell] {
        self.blocks.spells()
    }

    /// The task ports (the scenario's, else the map's ports, else every node).
    pub fn task_ports(&self) -> &[NodeIdx] {
        self.tasks.ports()
    }

    /// The port a robot starts at; it defines the robot's home region.
    pub fn start_port(&self, robot: &str) -> NodeIdx {
        self.tasks.start_port(robot_key(robot))
    }

    /// The robot's first `n` tasks (ports to reach), after its start port.
    /// Never the same port twice in a row; a prefix of any longer sequence.
    pub fn tasks(&self, robot: &str, n: usize) -> Vec<NodeIdx> {
        self.tasks.tasks(robot_key(robot), n)
    }

    /// The robot's home region: the region of its start port.
    pub fn home_region(&self, robot: &str) -> Region {
        self.tasks.home_region(robot_key(robot))
    }

    /// The region of a node (None if it is not a node of the map).
    pub fn region_of(&self, node: NodeIdx) -> Option<&Region> {
        self.tasks.region_of(node)
    }

    /// Is `node` in the robot's home region?
    pub fn is_home(&self, robot: &str, node: NodeIdx) -> bool {
        self.tasks.is_home(robot_key(robot), node)
    }

    /// A CSV of a robot driving edge `e` back to back from `from_s` (swapping
    /// its battery when told to), one row at the first traversal starting at
    /// or after each `step_s` tick up to `to_s`: `t_s,soc,battery_factor,
    /// floor_factor,expected_s,sampled_s`. For `knowmesh world sample`.
    pub fn sample_csv(
        &self,
        robot: &str,
        e: EdgeIdx,
        from_s: f64,
        to_s: f64,
        step_s: f64,
    ) -> Result<String, WorldError> {
        sample::sample_csv(self, robot, e, from_s, to_s, step_s)
    }
}

/// The stable key of a robot id in the random streams.
#[inline]
fn robot_key(robot: &str) -> u64 {
    rng::fnv1a(robot.as_bytes())
}

#[cfg(test)]
mod tests;
