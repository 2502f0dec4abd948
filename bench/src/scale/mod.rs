//! Scale: N real agent processes on this one machine (`bench-peer scale`:
//! an [`knowmesh_agent::node::AgentNode`] with a durable store, recording two
//! observations a second on map1 edges), in one of two topologies:
//!
//! - `mesh`: connected as `knowmesh launch` connects them (every agent to a
//!   seed, gossip for the rest): a full mesh of zenoh peers;
//! - `routed`: every agent a client of a real zenoh router (`zenohd`, from
//!   `$KNOWMESH_ZENOHD` or `PATH`), of one router, or of R routers in a
//!   chain (agent i a client of router i mod R, router k connected to k-1).
//!
//! Per fleet: the fraction of observations in every other agent's store,
//! propagation (put to arrival in each peer process), CPU (`/proc/<pid>/stat`)
//! and RSS (`/proc/<pid>/status`) per agent, split into anonymous memory (the
//! agent's own) and file pages (the binary's, shared by all agents), with PSS
//! (`/proc/<pid>/smaps_rollup`: shared pages divided among their processes),
//! and the routers' CPU and RSS.
//!
//! Baselines, in the same run: a raw zenoh fleet of the same N and topology
//! (`bench-peer raw-scale`: plain put/sub at the same rate, payloads of the
//! size of the member's encoded observation of each edge, on the same keys,
//! declared as the agents declare them), twice: with the agents' congestion
//! control (`Block`, the headline ratios) and with zenoh's default (`Drop`,
//! beside them); and with `--scale-overhead` the
//! knowmesh fleet without the bench's own timing of pushes (what measuring
//! costs each agent).
//!
//! One fleet is measured (`measure`) in four jobs, a module each:
//! [`members`] starts its routers and members and talks to them,
//! [`sample`] reads /proc before and after production, [`tally`] adds up
//! the members' reports, and [`figures`] turns all that into the fleet's
//! statistics and prints them.

pub mod figures;
pub mod members;
pub mod sample;
pub mod tally;

use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use knowmesh_fleet::zenohd::Zenohd;

use crate::stats::{json_line, ratio};
use crate::{BenchArgs, Setup};
use figures::{print_details, print_row, Measured, Start};
use members::Members;
use sample::{CpuSample, CpuUse, Memory};
use tally::Tally;

/// Zenoh settings of one fleet.
#[derive(Debug, Clone)]
pub struct Variant {
    pub name: String,
    pub cfg: Vec<String>,
    pub runtime: Option<String>,
}

/// What the bench gives every agent unless told otherwise: the agents' own
/// defaults (8 KiB link batches and rx buffers, `mesh::config::LEAN_LINKS`;
/// one zenoh rx thread, `mesh::config::AGENT_ZENOH_RUNTIME`), which the bench's
/// before/after runs chose (BENCHMARKS.md).
pub fn tuned() -> Variant {
    Variant {
        name: "tuned".into(),
        cfg: Vec::new(),
        runtime: None,
    }
}

/// zenoh's own link settings (64 KiB batches and rx buffers) and runtime.
pub fn zenoh_defaults() -> Variant {
    Variant {
        name: "zenoh defaults".into(),
        cfg: mesh::config::LEAN_LINKS
            .iter()
            .map(|(key, zenoh_default, _)| format!("{key}:{zenoh_default}"))
            .collect(),
        runtime: Some(mesh::config::ZENOH_DEFAULT_RUNTIME.to_string()),
    }
}

/// `--topology`: how the fleet's members reach each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topology {
    /// Every agent a zenoh peer of every other.
    Mesh,
    /// Agents as clients of zenohd routers (`--routers`).
    Routed,
}

impl FromStr for Topology {
    type Err = String;
    fn from_str(s: &str) -> Result<Topology, String> {
        match s {
            "mesh" => Ok(Topology::Mesh),
            "routed" => Ok(Topology::Routed),
            _ => Err(format!("unknown topology {s:?}; expected mesh or routed")),
        }
    }
}

/// One fleet's shape.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    Mesh,
    /// Clients of this many routers in a chain.
    Routed(usize),
}

impl Shape {
    pub fn name(self) -> String {
        match self {
            Shape::Mesh => "mesh".into(),
            Shape::Routed(r) => format!("routed-{r}"),
        }
    }
}

/// What runs in each process of a fleet.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A knowmesh agent node, timing each push it stores (`NodeExtras::on_pushes`).
    Km,
    /// The same, without the timing: what measuring costs.
    KmUntimed,
    /// Raw zenoh: put/sub at the same rate, no knowmesh, with the agents'
    /// congestion control (`Block`): the like-for-like baseline.
    Raw,
    /// The same with zenoh's default congestion control (`Drop`).
    RawDrop,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::Km => "km",
            Kind::KmUntimed => "km untimed",
            Kind::Raw => "raw",
            Kind::RawDrop => "raw drop",
        }
    }

    /// Whether the member is raw zenoh (no knowmesh node).
    pub fn is_raw(self) -> bool {
        matches!(self, Kind::Raw | Kind::RawDrop)
    }
}

/// Largest fleet the scale benchmark starts.
pub const MAX_AGENTS: usize = 512;

/// The full mesh fleets larger than this are skipped unless
/// `--scale-mesh-max` says otherwise: N - 1 links per agent, and a host of
/// 2 cores already saturated at 128 (BENCHMARKS.md, routed scale).
pub const DEFAULT_MESH_MAX: usize = 128;

/// A client's zenoh setting of deploy/routed.json5: wait for its router.
pub const CLIENT_WAITS_FOR_ROUTER: &str = "connect/timeout_ms:-1";

/// Router counts of `--topology routed` unless `--routers` says.
pub const DEFAULT_ROUTERS: [usize; 2] = [1, 4];

/// The fleets to run: agent counts, shapes, production.
struct Plan {
    counts: Vec<usize>,
    shapes: Vec<Shape>,
    seconds: u64,
    rate: f64,
    settle: f64,
    aligned: bool,
    raw: bool,
    overhead: bool,
    mesh_max: usize,
    variants: Vec<Variant>,
    zenohd: Option<Zenohd>,
}

fn plan(setup: &Setup, args: &BenchArgs) -> Result<Plan> {
    let counts = if args.scale_agents.is_empty() {
        if setup.quick {
            vec![8, 16]
        } else {
            vec![8, 16, 32, 64]
        }
    } else {
        args.scale_agents.clone()
    };
    let seconds = args
        .scale_seconds
        .unwrap_or(if setup.quick { 10 } else { 60 });
    let mut chosen = tuned();
    if !args.scale_cfg.is_empty() {
        chosen.name = "custom".into();
        chosen.cfg = args
            .scale_cfg
            .iter()
            .filter(|c| c.as_str() != "none")
            .cloned()
            .collect();
    }
    if let Some(r) = &args.scale_zenoh_runtime {
        chosen.name = "custom".into();
        chosen.runtime = Some(if r == "none" {
            mesh::config::ZENOH_DEFAULT_RUNTIME.to_string()
        } else {
            r.clone()
        });
    }
    let mut variants = vec![chosen];
    if args.scale_compare {
        variants.insert(0, zenoh_defaults());
    }
    let topologies = if args.topology.is_empty() {
        vec![Topology::Mesh]
    } else {
        args.topology.clone()
    };
    let routers = if args.routers.is_empty() {
        DEFAULT_ROUTERS.to_vec()
    } else {
        args.routers.clone()
    };
    for &r in &routers {
        if !(1..=16).contains(&r) {
            bail!("--routers {r}: must be between 1 and 16");
        }
    }
    let mut shapes = Vec::new();
    for t in topologies {
        match t {
            Topology::Mesh => shapes.push(Shape::Mesh),
            Topology::Routed => shapes.extend(routers.iter().map(|&r| Shape::Routed(r))),
        }
    }
    shapes.dedup();
    let rate = args.scale_rate.unwrap_or(2.0);
    if !(rate.is_finite() && (0.1..=100.0).contains(&rate)) {
        bail!("--scale-rate {rate}: must be between 0.1 and 100 observations a second");
    }
    let settle = args.scale_settle.unwrap_or(0.0);
    if !(settle.is_finite() && (0.0..=600.0).contains(&settle)) {
        bail!("--scale-settle {settle}: must be between 0 and 600 seconds");
    }
    let zenohd = if shapes.iter().any(|s| matches!(s, Shape::Routed(_))) {
        Some(Zenohd::find().context("--topology routed")?)
    } else {
        None
    };
    Ok(Plan {
        counts,
        shapes,
        seconds,
        rate,
        settle,
        aligned: args.scale_aligned,
        raw: !args.scale_no_raw,
        overhead: args.scale_overhead,
        mesh_max: args.scale_mesh_max.unwrap_or(DEFAULT_MESH_MAX),
        variants,
        zenohd,
    })
}

pub fn run(setup: &Setup, args: &BenchArgs) -> Result<()> {
    let plan = plan(setup, args)?;
    for v in &plan.variants {
        println!(
            "variant {:?}: cfg [{}], ZENOH_RUNTIME {}",
            v.name,
            v.cfg.join(" "),
            v.runtime
                .as_deref()
                .unwrap_or(mesh::config::AGENT_ZENOH_RUNTIME)
        );
    }
    println!(
        "{} s of {} observations per second per agent (after {} s of settling; {}), map1, durable stores; fleets: {}",
        plan.seconds,
        plan.rate,
        plan.settle,
        if plan.aligned {
            "every member puts at the same instants"
        } else {
            "member i of N puts i/N of a period after go"
        },
        plan.shapes
            .iter()
            .map(|s| match s {
                Shape::Mesh => "mesh (full mesh of peers on loopback)".to_string(),
                Shape::Routed(1) => "routed-1 (clients of one zenohd)".to_string(),
                Shape::Routed(r) => format!("routed-{r} (clients of {r} zenohd in a chain)"),
            })
            .collect::<Vec<_>>()
            .join(", ")
    );
    if let Some(z) = &plan.zenohd {
        println!(
            "router: {} ({}), zenoh's defaults on loopback",
            z.path().display(),
            z.version()
        );
    }
    println!(
        "baselines: raw zenoh fleet of the same N and topology, with the agents' `Block` (raw) and zenoh's default `Drop` (raw drop){}",
        if plan.overhead {
            "; km untimed: knowmesh without the bench's timing of pushes"
        } else {
            ""
        }
    );
    println!(
        "{:<16} {:<9} {:>4} {:>10} {:>10} {:>10} {:>8} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>9}",
        "fleet",
        "topology",
        "N",
        "delivered",
        "prop p50",
        "prop p99",
        "cpu/agt",
        "cpu max",
        "machine",
        "RSS/agt",
        "anon/agt",
        "RSS max",
        "router cpu",
        "router RSS"
    );
    for &n in &plan.counts {
        for &shape in &plan.shapes {
            if shape == Shape::Mesh && n > plan.mesh_max {
                println!(
                    "{:<16} {:<9} {n:>4} skipped: above --scale-mesh-max {}",
                    "", "mesh", plan.mesh_max
                );
                continue;
            }
            for v in &plan.variants {
                // zenoh's defaults are compared for the knowmesh mesh only.
                if v.name == "zenoh defaults" && shape != Shape::Mesh {
                    continue;
                }
                run_one(setup, &plan, v, shape, n);
            }
        }
    }
    println!(
        "(targets: 100 % delivered, RSS <= 30 MB per agent (mesh), <= 20 MB (routed); \
         cpu/agt is % of one core, machine is agents + routers in % of all cores; \
         router cpu is % of one core, all routers of the fleet together)"
    );
    Ok(())
}

/// One (variant, shape, N): the knowmesh fleet, then its baselines, then
/// the ratios.
fn run_one(setup: &Setup, plan: &Plan, v: &Variant, shape: Shape, n: usize) {
    let results = measure_kinds(setup, plan, v, shape, n);
    let find = |kind: Kind| results.iter().find(|(k, _)| *k == kind).map(|(_, r)| r);
    let Some(km) = find(Kind::Km) else {
        return;
    };
    for raw_kind in [Kind::Raw, Kind::RawDrop] {
        if let Some(raw) = find(raw_kind) {
            print_ratios(setup, shape, n, km, raw, raw_kind);
        }
    }
    if let Some(untimed) = find(Kind::KmUntimed) {
        print_overhead(shape, n, km, untimed);
    }
}

/// The fleets of one (variant, shape, N): knowmesh, and for the tuned
/// variants the raw baselines and the untimed knowmesh fleet if asked.
fn kinds_for(plan: &Plan, v: &Variant) -> Vec<Kind> {
    let mut kinds = vec![Kind::Km];
    if plan.raw && v.name != "zenoh defaults" {
        kinds.push(Kind::Raw);
        kinds.push(Kind::RawDrop);
    }
    if plan.overhead && v.name != "zenoh defaults" {
        kinds.push(Kind::KmUntimed);
    }
    kinds
}

/// Measures each fleet of [`kinds_for`] in turn, printing its row; a fleet
/// that fails is printed as failed and left out.
fn measure_kinds(
    setup: &Setup,
    plan: &Plan,
    v: &Variant,
    shape: Shape,
    n: usize,
) -> Vec<(Kind, Measured)> {
    let mut results = Vec::new();
    for kind in kinds_for(plan, v) {
        let label = if kind == Kind::Km {
            format!("km {}", v.name)
        } else {
            kind.name().to_string()
        };
        let spec = Spec {
            variant: v,
            shape,
            kind,
            n,
            seconds: plan.seconds,
            rate: plan.rate,
            settle: plan.settle,
            aligned: plan.aligned,
            zenohd: plan.zenohd.as_ref().map(Zenohd::path),
        };
        match measure(setup, &spec) {
            Ok(r) => {
                print_row(&label, shape, n, &r);
                print_details(kind, &r);
                json_line(setup, "scale", &r.json(&label, &spec));
                results.push((kind, r));
            }
            Err(e) => println!("{label:<16} {:<9} {n:>4} FAILED: {e:#}", shape.name()),
        }
    }
    results
}

/// knowmesh against one raw baseline: propagation, CPU and memory ratios
/// (and the routers', where there are routers).
fn print_ratios(
    setup: &Setup,
    shape: Shape,
    n: usize,
    km: &Measured,
    raw: &Measured,
    raw_kind: Kind,
) {
    // A full mesh has no router: no router ratios.
    let routers = if ratio(km.router_rss_mb, raw.router_rss_mb).is_finite() {
        format!(
            ", router cpu {:.2}x, router RSS {:.2}x",
            ratio(km.router_cpu, raw.router_cpu),
            ratio(km.router_rss_mb, raw.router_rss_mb)
        )
    } else {
        String::new()
    };
    // The headline is against raw zenoh with the agents' congestion
    // control (`Block`); the one against zenoh's default is beside it.
    let against = if raw_kind == Kind::Raw {
        "km/raw"
    } else {
        "km/raw drop"
    };
    println!(
        "{:<16} {:<9} {n:>4}   {against}: prop p50 {:.2}x, p99 {:.2}x, cpu/agt {:.2}x, RSS/agt {:.2}x, anon/agt {:.2}x{routers}",
        "",
        shape.name(),
        ratio(km.prop.p50, raw.prop.p50),
        ratio(km.prop.p99, raw.prop.p99),
        ratio(km.cpu_mean, raw.cpu_mean),
        ratio(km.rss_mean_mb, raw.rss_mean_mb),
        ratio(km.anon_mean_mb, raw.anon_mean_mb),
    );
    json_line(
        setup,
        "scale_ratio",
        &serde_json::json!({ "topology": shape.name(), "agents": n,
            "raw_congestion": if raw_kind == Kind::Raw { "block" } else { "drop" },
            "prop_p50": ratio(km.prop.p50, raw.prop.p50), "prop_p99": ratio(km.prop.p99, raw.prop.p99),
            "cpu_mean": ratio(km.cpu_mean, raw.cpu_mean), "rss_mean": ratio(km.rss_mean_mb, raw.rss_mean_mb),
            "anon_mean": ratio(km.anon_mean_mb, raw.anon_mean_mb),
            "router_cpu": ratio(km.router_cpu, raw.router_cpu), "router_rss": ratio(km.router_rss_mb, raw.router_rss_mb) }),
    );
}

/// What the bench's own timing of pushes costs each agent.
fn print_overhead(shape: Shape, n: usize, km: &Measured, untimed: &Measured) {
    println!(
        "{:<16} {:<9} {n:>4}   the bench's timing of pushes costs each agent {:+.2} % of a core ({:.2}x) and {:+.2} MB anonymous ({:+.2} MB RSS); delivered {:.3} % without it",
        "",
        shape.name(),
        km.cpu_mean - untimed.cpu_mean,
        ratio(km.cpu_mean, untimed.cpu_mean),
        km.anon_mean_mb - untimed.anon_mean_mb,
        km.rss_mean_mb - untimed.rss_mean_mb,
        untimed.delivered * 100.0,
    );
}

/// One fleet to measure.
pub struct Spec<'a> {
    pub variant: &'a Variant,
    pub shape: Shape,
    pub kind: Kind,
    pub n: usize,
    pub seconds: u64,
    pub rate: f64,
    /// Seconds between every member being ready and "go".
    pub settle: f64,
    /// Every member puts at the same instants (at "go", then every period),
    /// rather than spread evenly over the period.
    pub aligned: bool,
    pub zenohd: Option<&'a Path>,
}

/// One fleet, start to end: started and waited for until every member is
/// ready, given `spec.settle` seconds, told "go", sampled around its
/// production, heard from, stopped; then its figures.
fn measure(setup: &Setup, spec: &Spec) -> Result<Measured> {
    let n = spec.n;
    if !(2..=MAX_AGENTS).contains(&n) {
        bail!("{n} agents: must be between 2 and {MAX_AGENTS}");
    }
    let mut fleet = Members::start(setup, spec)?;
    let ready = fleet.wait_ready().context("fleet starting")?;
    let start = Start {
        ready_s: fleet.started.elapsed().as_secs_f64(),
        min_peers: ready.iter().filter_map(|r| r.peers()).min().unwrap_or(0) as u64,
    };
    let (pids, router_pids) = (fleet.pids(), fleet.router_pids());
    // Let start-up settle (catch-ups after every join) if asked.
    std::thread::sleep(Duration::from_secs_f64(spec.settle));
    let before = CpuSample::take(&pids, &router_pids);
    let t0 = std::time::Instant::now();
    fleet.go()?;
    let produced = fleet.wait_produced().context("fleet producing")?;
    let wall = t0.elapsed().as_secs_f64();
    let after = CpuSample::take(&pids, &router_pids);
    let memory = Memory::read(&pids, &router_pids);
    let reports = fleet.wait_reports().context("fleet reporting")?;
    fleet.stop();
    Ok(Measured::new(
        start,
        &CpuUse::between(&before, &after, wall),
        &memory,
        &produced,
        Tally::of(&reports),
        router_pids.len(),
    ))
}
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topologies_parse_and_shapes_are_named() {
        assert_eq!("mesh".parse::<Topology>(), Ok(Topology::Mesh));
        assert_eq!("routed".parse::<Topology>(), Ok(Topology::Routed));
        assert!("star".parse::<Topology>().unwrap_err().contains("routed"));
        assert_eq!(Shape::Routed(4).name(), "routed-4");
        assert_eq!(Shape::Mesh.name(), "mesh");
    }
}
