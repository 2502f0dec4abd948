//! The scenario file: seed, robots, battery and floor constants, zone
//! overrides, scheduled events and tasks. Every field has a default
//! (see `scenarios/default.toml`), so `[scenario]` with a seed is valid.
//!
//! Checking happens in two steps: [`Scenario::validate`] checks what can be
//! checked alone (ranges, NaN, durations), [`Scenario::validate_against`]
//! checks the names it uses (zones, ports) against a map.

use std::collections::BTreeSet;
use std::path::Path;

use ontology::ids::check_id;
use ontology::{Map, NodeKind};
use serde::{Deserialize, Serialize};

use crate::error::WorldError;
use crate::floor::ZoneTable;

/// Most robots a scenario may name (keeps a typo from allocating gigabytes).
pub const MAX_ROBOTS: usize = 10_000;
/// Most tasks per robot.
pub const MAX_TASKS_PER_ROBOT: usize = 1_000_000;
/// Most drift grid points per zone (`horizon_s / drift_step_s`).
pub const MAX_DRIFT_POINTS: f64 = 500_000.0;
/// Most expected condition switches per zone (`horizon_s / min(dwell_s)`).
pub const MAX_SWITCHES: f64 = 1_000_000.0;

/// A complete, validated-on-load scenario.
///
/// Serialises to and from the sectioned TOML file layout (`[scenario]`,
/// `[battery]`, `[floor]`, `[[zones]]`, `[[events]]`). Plain serde
/// deserialisation does not validate and names no field on error: prefer
/// [`Scenario::from_toml_str`] or [`Scenario::load`] ([`World::new`](crate::World::new)
/// validates again in any case).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(from = "ScenarioFile", into = "ScenarioFile")]
pub struct Scenario {
    /// The world seed: every random draw derives from it.
    pub seed: u64,
    /// Number of robots (equals `robot_ids.len()` when ids are given).
    pub robots: usize,
    /// Explicit robot ids; default `r1..rN`.
    pub robot_ids: Option<Vec<String>>,
    /// Tasks generated per robot.
    pub tasks_per_robot: usize,
    /// Nominal speed, m/s.
    pub v0: f64,
    /// Standard deviation of the log-normal traversal noise.
    pub noise_sigma: f64,
    /// Fraction of tasks drawn from the robot's home region.
    pub home_fraction: f64,
    /// Mechanical factor range: `kappa(r)` is uniform in `[kappa_min, kappa_max]`.
    pub kappa_min: f64,
    pub kappa_max: f64,
    /// Task ports (node ids); default every port of the map.
    pub ports: Option<Vec<String>>,
    pub battery: Battery,
    pub floor: Floor,
    /// Base roughness overrides (win over the map's and the drawn ones).
    pub zones: Vec<ZoneOverride>,
    /// Scheduled floor events.
    pub events: Vec<FloorEvent>,
    /// Events that belong to one pass, not to the floor (off by default).
    pub passes: Passes,
    /// Aisles that shut for a spell and open again.
    pub blocks: Blocks,
    /// Where the scenario came from, for error messages (not serialised).
    pub source: String,
}

/// Battery constants.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Battery {
    /// Energy of a full battery in metre-equivalents (`E`).
    pub capacity_m: f64,
    /// Swap when the state of charge ends a traversal below this.
    pub swap_below: f64,
    /// Duration of a battery swap, seconds.
    pub swap_s: f64,
    /// Initial state of charge is uniform in `[soc0_min, soc0_max]`.
    pub soc0_min: f64,
    pub soc0_max: f64,
    /// `g = 1 - linear (1 - soc) - knee exp(-soc / knee_soc) - sag exp(-tau / sag_tau_s)`.
    pub linear: f64,
    pub knee: f64,
    pub knee_soc: f64,
    pub sag: f64,
    pub sag_tau_s: f64,
}

impl Default for Battery {
    fn default() -> Self {
        Battery {
            capacity_m: 2500.0,
            swap_below: 0.15,
            swap_s: 60.0,
            soc0_min: 0.85,
            soc0_max: 1.0,
            linear: 0.10,
            knee: 0.30,
            knee_soc: 0.06,
            sag: 0.06,
            sag_tau_s: 120.0,
        }
    }
}

/// Floor constants.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Floor {
    /// Fraction of zones (without a declared roughness) drawn rough.
    pub rough_fraction: f64,
    /// A rough zone's base roughness is uniform in `[rough_min, rough_max]`.
    pub rough_min: f64,
    pub rough_max: f64,
    /// Stationary standard deviation of the log-roughness drift.
    pub drift_sigma: f64,
    /// Mean reversion time of the drift, seconds.
    pub drift_tau_s: f64,
    /// The drift is sampled on this grid and held in between, seconds.
    pub drift_step_s: f64,
    /// Mean dwell times of the conditions smooth, worn, bad, seconds.
    pub dwell_s: [f64; 3],
    /// Roughness factors of the conditions smooth, worn, bad.
    pub factors: [f64; 3],
    /// Cell size of the zone grid for edges whose map names no zone, metres.
    pub grid_m: f64,
    /// How edges are grouped into floor zones: `map` (the map's named
    /// zones, else the grid cell of the edge's midpoint: neighbouring edges
    /// and both directions of an aisle share a floor) or `per_edge` (every
    /// directed edge is a zone of its own: a floor with no spatial
    /// structure, the control for estimators that share across edges).
    pub zone_layout: ZoneLayout,
    /// Condition switches and drift are drawn up to this mission time;
    /// beyond it both repeat with this period.
    pub horizon_s: f64,
}

impl Default for Floor {
    fn default() -> Self {
        Floor {
            rough_fraction: 0.2,
            rough_min: 1.3,
            rough_max: 1.6,
            drift_sigma: 0.10,
            drift_tau_s: 600.0,
            drift_step_s: 60.0,
            dwell_s: [3600.0, 1800.0, 1200.0],
            factors: [1.0, 1.6, 3.0],
            grid_m: 5.0,
            zone_layout: ZoneLayout::Map,
            horizon_s: 48.0 * 3600.0,
        }
    }
}

/// The odd-pass world (world.md, "Odd passes"): what happens to one pass
/// and not to the floor, and robots of different speeds on one floor. Off
/// by default; `odd = true` turns all of it on.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Passes {
    /// Turn the odd-pass world on.
    pub odd: bool,
    /// Holds per hour of a robot's driving (a person in the aisle, an
    /// e-stop, a pallet being moved, an operator's pause): a traversal of
    /// hold-free time `x` is held with probability `1 - exp(-rate x)`.
    pub holds_per_hour: f64,
    /// A hold lasts at least this long (s): the scale of its Pareto law.
    pub hold_min_s: f64,
    /// Tail index of the Pareto law of a hold's length (smaller: heavier).
    pub hold_tail: f64,
    /// The longest hold (s): a robot held longer has its task taken away.
    pub hold_max_s: f64,
    /// Speed factors of the scenario's first robots, in the order of its
    /// robot ids (a slow one, a fast one); every other robot's is 1. They
    /// multiply the mechanical factor `kappa`.
    pub robot_speeds: Vec<f64>,
    /// Whether a robot sees its holds: it stands still, and its own motion
    /// shows it, so its observation carries the held time (`held_s`). Off:
    /// it reports its travel time alone, as a robot that does not measure
    /// its stops does, and the estimators must tell a pass from a floor by
    /// the times alone.
    pub holds_seen: bool,
}

impl Default for Passes {
    fn default() -> Self {
        Passes {
            odd: false,
            holds_per_hour: 4.0,
            hold_min_s: 3.0,
            hold_tail: 1.2,
            hold_max_s: 180.0,
            robot_speeds: vec![0.7, 1.3],
            holds_seen: true,
        }
    }
}

/// How a world groups edges into floor zones ([`Floor::zone_layout`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ZoneLayout {
    /// The map's named zones, else the 5 m grid cell of the edge's midpoint.
    #[default]
    Map,
    /// Every directed edge is its own zone, named `e<index>-<origin>-<dest>`
    /// (its roughness, condition and drift drawn independently of every
    /// other edge's, the reverse direction included); the map's zones and
    /// their declared roughness are not used.
    PerEdge,
}

impl ZoneLayout {
    /// `map` or `per_edge`, as in the scenario file.
    pub fn name(self) -> &'static str {
        match self {
            ZoneLayout::Map => "map",
            ZoneLayout::PerEdge => "per_edge",
        }
    }
}

impl std::str::FromStr for ZoneLayout {
    type Err = String;
    /// `map`, or `per_edge` (also `per-edge`).
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "map" => Ok(ZoneLayout::Map),
            "per_edge" | "per-edge" => Ok(ZoneLayout::PerEdge),
            _ => Err(format!("unknown zone layout {s:?} (valid: map, per_edge)")),
        }
    }
}

/// Blocked aisles: an aisle (both directions of an edge) shuts for a spell
/// (a pallet left in it, a door closed, a floor being mopped) and opens
/// again. A robot that reaches a blocked edge loses `detect_s` finding it
/// so (it drives up, tries, gives up) and is back at the edge's origin.
///
/// Spells start as a Poisson process over the whole map (`per_hour`), each
/// on an aisle drawn uniformly, lasting uniformly between `min_s` and
/// `max_s`; drawn up to the floor's horizon and never wrapped.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Blocks {
    /// Spells starting per hour anywhere on the map; 0: no aisle ever shuts.
    pub per_hour: f64,
    /// A spell lasts uniformly between these, seconds.
    pub min_s: f64,
    pub max_s: f64,
    /// Time a robot loses at a blocked edge before it turns back, seconds.
    pub detect_s: f64,
    /// Spells on named aisles, besides the drawn ones (`[[blocks.at]]`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub at: Vec<ScheduledBlock>,
}

/// The aisle `origin -> dest` (and its reverse, if the map has it) is shut
/// while `from_s <= t < to_s`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScheduledBlock {
    pub origin: String,
    pub dest: String,
    pub from_s: f64,
    pub to_s: f64,
}

impl Default for Blocks {
    fn default() -> Self {
        Blocks {
            per_hour: 0.0,
            min_s: 600.0,
            max_s: 1800.0,
            detect_s: 30.0,
            at: Vec::new(),
        }
    }
}

/// Most blocked spells a scenario may draw (`per_hour x horizon`).
pub const MAX_BLOCKS: f64 = 1_000_000.0;

/// Overrides the base roughness of one zone.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ZoneOverride {
    pub zone: String,
    pub roughness: f64,
}

/// Multiplies a zone's roughness by `factor` while `from_s <= t < to_s`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FloorEvent {
    pub zone: String,
    pub from_s: f64,
    pub to_s: f64,
    pub factor: f64,
}

/// The `[scenario]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
struct General {
    seed: u64,
    #[serde(skip_serializing_if = "Option::is_none")]
    robots: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    robot_ids: Option<Vec<String>>,
    tasks_per_robot: usize,
    v0: f64,
    noise_sigma: f64,
    home_fraction: f64,
    kappa_min: f64,
    kappa_max: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    ports: Option<Vec<String>>,
}

impl Default for General {
    fn default() -> Self {
        let s = Scenario::default();
        General {
            seed: s.seed,
            robots: None,
            robot_ids: None,
            tasks_per_robot: s.tasks_per_robot,
            v0: s.v0,
            noise_sigma: s.noise_sigma,
            home_fraction: s.home_fraction,
            kappa_min: s.kappa_min,
            kappa_max: s.kappa_max,
            ports: None,
        }
    }
}

/// The file layout.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
struct ScenarioFile {
    scenario: General,
    battery: Battery,
    floor: Floor,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    zones: Vec<ZoneOverride>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    events: Vec<FloorEvent>,
    passes: Passes,
    blocks: Blocks,
}

impl From<ScenarioFile> for Scenario {
    fn from(f: ScenarioFile) -> Self {
        let g = f.scenario;
        // A conflict between `robots` and `robot_ids` is refused in
        // `from_toml_str`; here the ids win.
        let robots = match (&g.robot_ids, g.robots) {
            (Some(ids), _) => ids.len(),
            (None, Some(n)) => n,
            (None, None) => DEFAULT_ROBOTS,
        };
        Scenario {
            seed: g.seed,
            robots,
            robot_ids: g.robot_ids,
            tasks_per_robot: g.tasks_per_robot,
            v0: g.v0,
            noise_sigma: g.noise_sigma,
            home_fraction: g.home_fraction,
            kappa_min: g.kappa_min,
            kappa_max: g.kappa_max,
            ports: g.ports,
            battery: f.battery,
            floor: f.floor,
            zones: f.zones,
            events: f.events,
            passes: f.passes,
            blocks: f.blocks,
            source: String::new(),
        }
    }
}

impl From<Scenario> for ScenarioFile {
    fn from(s: Scenario) -> Self {
        ScenarioFile {
            scenario: General {
                seed: s.seed,
                robots: if s.robot_ids.is_some() {
                    None
                } else {
                    Some(s.robots)
                },
                robot_ids: s.robot_ids,
                tasks_per_robot: s.tasks_per_robot,
                v0: s.v0,
                noise_sigma: s.noise_sigma,
                home_fraction: s.home_fraction,
                kappa_min: s.kappa_min,
                kappa_max: s.kappa_max,
                ports: s.ports,
            },
            battery: s.battery,
            floor: s.floor,
            zones: s.zones,
            events: s.events,
            passes: s.passes,
            blocks: s.blocks,
        }
    }
}

const DEFAULT_ROBOTS: usize = 4;

impl Default for Scenario {
    fn default() -> Self {
        Scenario {
            seed: 1,
            robots: DEFAULT_ROBOTS,
            robot_ids: None,
            tasks_per_robot: 100,
            v0: 0.5,
            noise_sigma: 0.05,
            home_fraction: 0.75,
            kappa_min: 0.85,
            kappa_max: 1.15,
            ports: None,
            battery: Battery::default(),
            floor: Floor::default(),
            zones: Vec::new(),
            events: Vec::new(),
            passes: Passes::default(),
            blocks: Blocks::default(),
            source: "default".to_string(),
        }
    }
}

impl Scenario {
    /// Parses and validates a scenario (not yet against a map).
    /// `source` names the text in errors (usually the file path).
    pub fn from_toml_str(text: &str, source: &str) -> Result<Scenario, WorldError> {
        let file: ScenarioFile = toml::from_str(text).map_err(|e| parse_error(text, source, &e))?;
        if let (Some(ids), Some(n)) = (&file.scenario.robot_ids, file.scenario.robots) {
            if ids.len() != n {
                return Err(WorldError::invalid(
                    source,
                    "scenario.robots",
                    format!(
                        "is {n} but robot_ids names {} robots; give one of them",
                        ids.len()
                    ),
                ));
            }
        }
        let mut s = Scenario::from(file);
        s.source = source.to_string();
        s.validate()?;
        Ok(s)
    }

    /// Reads, parses and validates a scenario file.
    pub fn load(path: impl AsRef<Path>) -> Result<Scenario, WorldError> {
        let path = path.as_ref();
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| WorldError::Io {
            file: name.clone(),
            reason: e.to_string(),
        })?;
        Scenario::from_toml_str(&text, &name)
    }

    /// The scenario in the file layout, every field written.
    pub fn to_toml_string(&self) -> Result<String, WorldError> {
        toml::to_string(&ScenarioFile::from(self.clone()))
            .map_err(|e| WorldError::invalid(&self.source, "(scenario)", e.to_string()))
    }

    /// The robot ids: `robot_ids`, or `r1..rN`.
    pub fn robot_ids(&self) -> Vec<String> {
        match &self.robot_ids {
            Some(ids) => ids.clone(),
            None => (1..=self.robots).map(|i| format!("r{i}")).collect(),
        }
    }

    /// Checks every field that can be checked without a map.
    pub fn validate(&self) -> Result<(), WorldError> {
        let c = Checker { file: &self.source };
        check_general(&c, self)?;
        check_battery(&c, &self.battery)?;
        check_floor(&c, &self.floor)?;
        check_zones(&c, &self.zones)?;
        check_events(&c, &self.events)?;
        check_passes(&c, &self.passes)?;
        check_blocks(&c, &self.blocks, self.floor.horizon_s)
    }

    /// [`validate`](Scenario::validate), then checks the zones and ports it
    /// names against `map`.
    pub fn validate_against(&self, map: &Map) -> Result<(), WorldError> {
        self.validate()?;
        let zones = ZoneTable::new(map, &self.floor);
        self.check_names(map, &zones)?;
        Ok(())
    }

    /// The names the scenario gives that `map` must have: zones, blocked
    /// edges, ports (first error reported, in that order).
    pub(crate) fn check_names(&self, map: &Map, zones: &ZoneTable) -> Result<(), WorldError> {
        let c = Checker { file: &self.source };
        self.check_zone_names(&c, map, zones)?;
        self.check_block_edges(&c, map)?;
        self.check_ports(&c, map)
    }

    /// `[[zones]]` and `[[events]]` name zones of the map.
    fn check_zone_names(
        &self,
        c: &Checker,
        map: &Map,
        zones: &ZoneTable,
    ) -> Result<(), WorldError> {
        let unknown_zone = |field: String, z: &str| {
            c.err(
                &field,
                format!(
                    "unknown zone {z:?}: map {} has {}",
                    map.name(),
                    zones.describe()
                ),
            )
        };
        for (i, z) in self.zones.iter().enumerate() {
            if zones.find(&z.zone).is_none() {
                return Err(unknown_zone(format!("zones[{i}].zone"), &z.zone));
            }
        }
        for (i, ev) in self.events.iter().enumerate() {
            if zones.find(&ev.zone).is_none() {
                return Err(unknown_zone(format!("events[{i}].zone"), &ev.zone));
            }
        }
        Ok(())
    }

    /// `[[blocks.at]]` names edges of the map.
    fn check_block_edges(&self, c: &Checker, map: &Map) -> Result<(), WorldError> {
        for (i, sb) in self.blocks.at.iter().enumerate() {
            if map.edge_idx(&sb.origin, &sb.dest).is_none() {
                return Err(c.err(
                    &format!("blocks.at[{i}]"),
                    format!(
                        "map {} has no edge {} -> {}",
                        map.name(),
                        sb.origin,
                        sb.dest
                    ),
                ));
            }
        }
        Ok(())
    }

    /// `scenario.ports` names ports of the map (any node if it marks none);
    /// without it, the map has at least two ports to alternate between.
    fn check_ports(&self, c: &Checker, map: &Map) -> Result<(), WorldError> {
        let map_ports = map.ports();
        let has_ports = map.nodes().iter().any(|n| n.kind == NodeKind::Port);
        if let Some(ports) = &self.ports {
            for (i, p) in ports.iter().enumerate() {
                let field = format!("scenario.ports[{i}]");
                let Some(n) = map.node_idx(p) else {
                    return Err(c.err(&field, format!("node {p:?} is not in map {}", map.name())));
                };
                if has_ports && !map_ports.contains(&n) {
                    return Err(c.err(
                        &field,
                        format!("node {p:?} of map {} is not a port", map.name()),
                    ));
                }
            }
        } else if map_ports.len() < 2 {
            return Err(c.err(
                "scenario.ports",
                format!(
                    "map {} has fewer than two ports, so tasks cannot alternate",
                    map.name()
                ),
            ));
        }
        Ok(())
    }
}

// The checks of `Scenario::validate`, one a section of the file, in the
// order it runs them (the first error is the one reported).

/// `[scenario]`: the seed, the fleet, its tasks and speeds, the ports.
fn check_general(c: &Checker, s: &Scenario) -> Result<(), WorldError> {
    if s.seed > i64::MAX as u64 {
        return Err(c.err(
            "scenario.seed",
            "must fit a TOML integer (at most 2^63 - 1)",
        ));
    }
    check_robot_ids(c, s.robot_ids.as_deref(), s.robots)?;
    if s.robots > MAX_ROBOTS {
        return Err(c.err(
            "scenario.robots",
            format!("{} is more than {MAX_ROBOTS}", s.robots),
        ));
    }
    if s.tasks_per_robot > MAX_TASKS_PER_ROBOT {
        return Err(c.err(
            "scenario.tasks_per_robot",
            format!("{} is more than {MAX_TASKS_PER_ROBOT}", s.tasks_per_robot),
        ));
    }
    c.positive("scenario.v0", s.v0)?;
    c.range("scenario.noise_sigma", s.noise_sigma, 0.0, 2.0)?;
    c.range("scenario.home_fraction", s.home_fraction, 0.0, 1.0)?;
    c.positive("scenario.kappa_min", s.kappa_min)?;
    c.positive("scenario.kappa_max", s.kappa_max)?;
    c.ordered("scenario.kappa_max", "kappa_min", s.kappa_min, s.kappa_max)?;
    match &s.ports {
        Some(ports) => check_ports(c, ports),
        None => Ok(()),
    }
}

/// `scenario.robot_ids` (one valid, distinct id a robot) against `scenario.robots`.
fn check_robot_ids(c: &Checker, ids: Option<&[String]>, robots: usize) -> Result<(), WorldError> {
    let Some(ids) = ids else {
        if robots == 0 {
            return Err(c.err("scenario.robots", "must be at least 1"));
        }
        return Ok(());
    };
    if ids.is_empty() {
        return Err(c.err("scenario.robot_ids", "names no robot"));
    }
    if ids.len() != robots {
        return Err(c.err(
            "scenario.robots",
            format!("is {robots} but robot_ids names {} robots", ids.len()),
        ));
    }
    let mut seen = BTreeSet::new();
    for (i, id) in ids.iter().enumerate() {
        let field = format!("scenario.robot_ids[{i}]");
        check_id(id).map_err(|e| c.err(&field, e.to_string()))?;
        if !seen.insert(id) {
            return Err(c.err(&field, format!("robot id {id:?} appears twice")));
        }
    }
    Ok(())
}

/// `scenario.ports`: valid, distinct, at least two.
fn check_ports(c: &Checker, ports: &[String]) -> Result<(), WorldError> {
    let mut seen = BTreeSet::new();
    for (i, p) in ports.iter().enumerate() {
        let field = format!("scenario.ports[{i}]");
        check_id(p).map_err(|e| c.err(&field, e.to_string()))?;
        if !seen.insert(p) {
            return Err(c.err(&field, format!("port {p:?} appears twice")));
        }
    }
    if seen.len() < 2 {
        return Err(c.err(
            "scenario.ports",
            "needs at least two ports (a task never repeats its port)",
        ));
    }
    Ok(())
}

/// `[battery]`.
fn check_battery(c: &Checker, b: &Battery) -> Result<(), WorldError> {
    c.positive("battery.capacity_m", b.capacity_m)?;
    c.range("battery.swap_below", b.swap_below, 0.0, 0.99)?;
    c.non_negative("battery.swap_s", b.swap_s)?;
    c.range("battery.soc0_min", b.soc0_min, 0.0, 1.0)?;
    c.range("battery.soc0_max", b.soc0_max, 0.0, 1.0)?;
    c.ordered("battery.soc0_max", "soc0_min", b.soc0_min, b.soc0_max)?;
    if b.soc0_min <= 0.0 {
        return Err(c.err("battery.soc0_min", "must be above 0"));
    }
    c.non_negative("battery.linear", b.linear)?;
    c.non_negative("battery.knee", b.knee)?;
    c.positive("battery.knee_soc", b.knee_soc)?;
    c.non_negative("battery.sag", b.sag)?;
    c.positive("battery.sag_tau_s", b.sag_tau_s)?;
    if b.linear + b.knee + b.sag >= 1.0 {
        return Err(c.err(
            "battery.sag",
            "linear + knee + sag must stay below 1, or the speed factor could reach zero",
        ));
    }
    Ok(())
}

/// `[floor]`: its factors and durations, then what they cost to simulate.
fn check_floor(c: &Checker, f: &Floor) -> Result<(), WorldError> {
    c.range("floor.rough_fraction", f.rough_fraction, 0.0, 1.0)?;
    c.finite("floor.rough_min", f.rough_min)?;
    if f.rough_min < 1.0 {
        return Err(c.err(
            "floor.rough_min",
            format!(
                "{} is below 1 (roughness never speeds a robot up)",
                f.rough_min
            ),
        ));
    }
    c.finite("floor.rough_max", f.rough_max)?;
    c.ordered("floor.rough_max", "rough_min", f.rough_min, f.rough_max)?;
    c.range("floor.drift_sigma", f.drift_sigma, 0.0, 2.0)?;
    c.positive("floor.drift_tau_s", f.drift_tau_s)?;
    c.finite("floor.drift_step_s", f.drift_step_s)?;
    if f.drift_step_s < 1.0 {
        return Err(c.err(
            "floor.drift_step_s",
            format!("{} is under 1 second", f.drift_step_s),
        ));
    }
    for (i, &d) in f.dwell_s.iter().enumerate() {
        let field = format!("floor.dwell_s[{i}]");
        c.finite(&field, d)?;
        if d < 1.0 {
            return Err(c.err(
                &field,
                format!("{d} is under 1 second (a negative or zero duration?)"),
            ));
        }
    }
    for (i, &x) in f.factors.iter().enumerate() {
        c.positive(&format!("floor.factors[{i}]"), x)?;
    }
    c.positive("floor.grid_m", f.grid_m)?;
    c.positive("floor.horizon_s", f.horizon_s)?;
    check_floor_budget(c, f)
}

/// The `[floor]` simulation's size: drift grid points and switches per zone.
fn check_floor_budget(c: &Checker, f: &Floor) -> Result<(), WorldError> {
    if f.horizon_s / f.drift_step_s > MAX_DRIFT_POINTS {
        return Err(c.err(
            "floor.horizon_s",
            format!("horizon_s / drift_step_s is over {MAX_DRIFT_POINTS} grid points per zone"),
        ));
    }
    let min_dwell = f.dwell_s.iter().copied().fold(f64::INFINITY, f64::min);
    if f.horizon_s / min_dwell > MAX_SWITCHES {
        return Err(c.err(
            "floor.horizon_s",
            format!("horizon_s / min(dwell_s) is over {MAX_SWITCHES} switches per zone"),
        ));
    }
    Ok(())
}

/// `[[zones]]`: each overridden once, never smoother than a plain floor.
fn check_zones(c: &Checker, zones: &[ZoneOverride]) -> Result<(), WorldError> {
    let mut seen = BTreeSet::new();
    for (i, z) in zones.iter().enumerate() {
        let field = format!("zones[{i}].zone");
        check_id(&z.zone).map_err(|e| c.err(&field, e.to_string()))?;
        if !seen.insert(&z.zone) {
            return Err(c.err(&field, format!("zone {:?} is overridden twice", z.zone)));
        }
        let field = format!("zones[{i}].roughness");
        c.finite(&field, z.roughness)?;
        if z.roughness < 1.0 {
            return Err(c.err(&field, format!("{} is below 1", z.roughness)));
        }
    }
    Ok(())
}

/// `[[events]]`: each a zone, a positive duration and a factor.
fn check_events(c: &Checker, events: &[FloorEvent]) -> Result<(), WorldError> {
    for (i, ev) in events.iter().enumerate() {
        check_id(&ev.zone).map_err(|e| c.err(&format!("events[{i}].zone"), e.to_string()))?;
        c.non_negative(&format!("events[{i}].from_s"), ev.from_s)?;
        c.finite(&format!("events[{i}].to_s"), ev.to_s)?;
        if ev.from_s >= ev.to_s {
            return Err(c.err(
                &format!("events[{i}].to_s"),
                format!(
                    "{} is not after from_s = {} (negative or zero duration)",
                    ev.to_s, ev.from_s
                ),
            ));
        }
        c.positive(&format!("events[{i}].factor"), ev.factor)?;
    }
    Ok(())
}

/// `[passes]`: the odd-pass world's holds and robot speeds.
fn check_passes(c: &Checker, p: &Passes) -> Result<(), WorldError> {
    c.range("passes.holds_per_hour", p.holds_per_hour, 0.0, 3600.0)?;
    c.positive("passes.hold_min_s", p.hold_min_s)?;
    c.range("passes.hold_tail", p.hold_tail, 0.1, 100.0)?;
    c.finite("passes.hold_max_s", p.hold_max_s)?;
    c.ordered(
        "passes.hold_max_s",
        "hold_min_s",
        p.hold_min_s,
        p.hold_max_s,
    )?;
    for (i, &v) in p.robot_speeds.iter().enumerate() {
        c.range(&format!("passes.robot_speeds[{i}]"), v, 0.05, 20.0)?;
    }
    Ok(())
}

/// `[blocks]`: the rate (bounded over the floor's `horizon_s`), the
/// durations, and each scheduled spell.
fn check_blocks(c: &Checker, b: &Blocks, horizon_s: f64) -> Result<(), WorldError> {
    c.non_negative("blocks.per_hour", b.per_hour)?;
    if b.per_hour * horizon_s / 3600.0 > MAX_BLOCKS {
        return Err(c.err(
            "blocks.per_hour",
            format!("per_hour x horizon is over {MAX_BLOCKS} spells"),
        ));
    }
    c.positive("blocks.min_s", b.min_s)?;
    c.finite("blocks.max_s", b.max_s)?;
    c.ordered("blocks.max_s", "min_s", b.min_s, b.max_s)?;
    c.range("blocks.detect_s", b.detect_s, 0.0, 3600.0)?;
    if b.detect_s <= 0.0 {
        return Err(c.err("blocks.detect_s", "must be above 0"));
    }
    for (i, sb) in b.at.iter().enumerate() {
        let field = |f: &str| format!("blocks.at[{i}].{f}");
        check_id(&sb.origin).map_err(|e| c.err(&field("origin"), e.to_string()))?;
        check_id(&sb.dest).map_err(|e| c.err(&field("dest"), e.to_string()))?;
        c.non_negative(&field("from_s"), sb.from_s)?;
        c.finite(&field("to_s"), sb.to_s)?;
        if sb.from_s >= sb.to_s {
            return Err(c.err(
                &field("to_s"),
                format!("{} is not after from_s = {}", sb.to_s, sb.from_s),
            ));
        }
    }
    Ok(())
}

struct Checker<'a> {
    file: &'a str,
}

impl Checker<'_> {
    fn err(&self, field: &str, reason: impl Into<String>) -> WorldError {
        WorldError::invalid(self.file, field, reason)
    }
    fn finite(&self, field: &str, x: f64) -> Result<(), WorldError> {
        if x.is_finite() {
            Ok(())
        } else {
            Err(self.err(field, format!("{x} is not a finite number")))
        }
    }
    fn positive(&self, field: &str, x: f64) -> Result<(), WorldError> {
        self.finite(field, x)?;
        if x > 0.0 {
            Ok(())
        } else {
            Err(self.err(field, format!("{x} must be above 0")))
        }
    }
    fn non_negative(&self, field: &str, x: f64) -> Result<(), WorldError> {
        self.finite(field, x)?;
        if x >= 0.0 {
            Ok(())
        } else {
            Err(self.err(field, format!("{x} is negative")))
        }
    }
    fn range(&self, field: &str, x: f64, lo: f64, hi: f64) -> Result<(), WorldError> {
        self.finite(field, x)?;
        if (lo..=hi).contains(&x) {
            Ok(())
        } else {
            Err(self.err(field, format!("{x} is outside [{lo}, {hi}]")))
        }
    }
    fn ordered(&self, field: &str, lower_name: &str, lo: f64, hi: f64) -> Result<(), WorldError> {
        if lo <= hi {
            Ok(())
        } else {
            Err(self.err(field, format!("{hi} is below {lower_name} = {lo}")))
        }
    }
}

/// Turns a TOML error into `<file>: <field>: <reason>`, finding the field
/// from the error's position (the table header above it and the key on its line).
fn parse_error(text: &str, source: &str, e: &toml::de::Error) -> WorldError {
    let reason = e.message().trim().to_string();
    let field = e
        .span()
        .map(|span| field_at(text, span.start))
        .unwrap_or_else(|| "(document)".to_string());
    WorldError::invalid(source, field, reason)
}

fn field_at(text: &str, pos: usize) -> String {
    let pos = pos.min(text.len());
    let mut table = String::new();
    let mut array_counts: Vec<(String, usize)> = Vec::new();
    let mut line_start = 0;
    for line in text.split_inclusive('\n') {
        let line_end = line_start + line.len();
        let trimmed = line.trim();
        let is_header = trimmed.starts_with('[');
        if is_header {
            let inner = trimmed.trim_start_matches('[');
            let name = inner.split(']').next().unwrap_or("").trim().to_string();
            if trimmed.starts_with("[[") {
                let n = match array_counts.iter_mut().find(|(k, _)| *k == name) {
                    Some((_, n)) => {
                        *n += 1;
                        *n
                    }
                    None => {
                        array_counts.push((name.clone(), 0));
                        0
                    }
                };
                table = format!("{name}[{n}]");
            } else {
                table = name;
            }
        }
        if pos < line_end || line_end == text.len() {
            if is_header {
                return table;
            }
            let key = line
                .split_once('=')
                .map(|(k, _)| k.trim().trim_matches('"').to_string())
                .filter(|k| !k.is_empty() && !k.starts_with('#'));
            return match (table.is_empty(), key) {
                (true, Some(k)) => k,
                (true, None) => "(document)".to_string(),
                (false, Some(k)) => format!("{table}.{k}"),
                (false, None) => table,
            };
        }
        line_start = line_end;
    }
    if table.is_empty() {
        "(document)".to_string()
    } else {
        table
    }
}
