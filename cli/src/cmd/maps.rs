//! `knowmesh map ...` and `knowmesh plan`.

use std::process::ExitCode;
use std::sync::Arc;

use anyhow::{anyhow, Result};
use clap::{Args, Subcommand, ValueEnum};
use ontology::map::{self, builtin};
use ontology::NodeKind;
use store::{Retention, Store};

use knowmesh_agent::brain::{Brain, BrainConfig};

#[derive(Subcommand, Debug)]
pub enum MapCommand {
    /// List the built-in maps.
    List,
    /// Show a map: nodes, edges, ports, zones.
    Show {
        /// Built-in name (map1, map2, map3) or file.
        map: String,
    },
    /// Check a map file and report what is wrong, or its size.
    ///
    /// Each use has its rules. For the simulator (knowmesh agent, launch,
    /// experiment) every port must reach every other, as robots are sent
    /// from port to port. For nav2 (knowmesh nav2 --graph) any graph that
    /// Nav2's route server loads is accepted, and notes say what knowmesh
    /// cannot learn or push on it (isolated nodes, dead ends, parts robots
    /// cannot drive between).
    ///
    /// Examples:
    ///   knowmesh map check maps/floor.toml
    ///   knowmesh map check --for nav2 /opt/ros/maps/route_graph.geojson
    #[command(verbatim_doc_comment)]
    Check {
        /// Map file (.toml, .json, Nav2 .geojson).
        file: String,
        /// What the map is for: simulator or nav2.
        #[arg(long = "for", value_name = "USE", value_enum, default_value_t = CheckFor::Simulator)]
        for_use: CheckFor,
    },
    /// Export a map as GeoJSON (Nav2), TOML (knowmesh) or Turtle (RDF).
    Export {
        map: String,
        #[arg(long, value_enum, default_value = "toml")]
        format: ExportFormat,
    },
}

/// `map check --for`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CheckFor {
    /// The simulator: knowmesh agent, launch, experiment, plan.
    #[value(alias = "sim")]
    Simulator,
    /// A route graph beside a Nav2 robot: knowmesh nav2 --graph.
    Nav2,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub enum ExportFormat {
    Geojson,
    Toml,
    Json,
    Turtle,
}

pub fn run_map(cmd: MapCommand) -> Result<ExitCode> {
    match cmd {
        MapCommand::List => {
            println!(
                "{:<6} {:>6} {:>6} {:>6}  description",
                "name", "nodes", "edges", "ports"
            );
            for name in builtin::NAMES {
                let m = builtin::load(name)?;
                println!(
                    "{:<6} {:>6} {:>6} {:>6}  {}",
                    name,
                    m.node_count(),
                    m.edge_count(),
                    port_count(&m),
                    builtin::describe(name).unwrap_or("")
                );
            }
        }
        MapCommand::Show { map } => {
            let m = super::load_map(&map)?;
            let (x0, y0, x1, y1) = m.bounds();
            println!(
                "map {}: {} nodes, {} directed edges, {} ports, {:.1} m x {:.1} m",
                m.name(),
                m.node_count(),
                m.edge_count(),
                port_count(&m),
                x1 - x0,
                y1 - y0
            );
            println!("nodes:");
            for n in m.nodes() {
                let kind = match n.kind {
                    NodeKind::Port => "port",
                    NodeKind::Charger => "charger",
                    NodeKind::Junction => "junction",
                };
                println!(
                    "  {:<10} {:<8} ({:>6.2}, {:>6.2}){}",
                    n.id,
                    kind,
                    n.x,
                    n.y,
                    n.zone
                        .as_ref()
                        .map(|z| format!(" zone {z}"))
                        .unwrap_or_default()
                );
            }
            println!("edges:");
            for (i, e) in m.edges().iter().enumerate() {
                let (o, d) = m.edge_ids(i as u32);
                println!(
                    "  {o} -> {d}  {:.2} m{}",
                    e.length,
                    m.edge_zone(i as u32)
                        .map(|z| format!("  zone {z}"))
                        .unwrap_or_default()
                );
            }
        }
        MapCommand::Check { file, for_use } => check(&file, for_use)?,
        MapCommand::Export { map, format } => {
            let m = super::load_map(&map)?;
            let text = match format {
                ExportFormat::Geojson => map::to_geojson(&m),
                ExportFormat::Toml => map::to_toml(&m),
                ExportFormat::Json => map::to_json(&m),
                ExportFormat::Turtle => rdf::to_turtle(&m, &Store::in_memory(Retention::default())),
            };
            print!("{text}");
        }
    }
    Ok(ExitCode::SUCCESS)
}

/// `knowmesh map check`: the map by `for_use`'s rules, its size, and for a
/// Nav2 graph what `knowmesh nav2` does with its ids.
fn check(file: &str, for_use: CheckFor) -> Result<()> {
    let path = std::path::Path::new(file);
    let is_nav2 = file.ends_with(".geojson")
        || map::nav2::looks_like_feature_collection(
            &std::fs::read_to_string(path).unwrap_or_default(),
        );
    let (m, notes) = match for_use {
        CheckFor::Nav2 => {
            if path.exists() && !is_nav2 {
                return Err(anyhow!(
                    "--for nav2: {file} is not a Nav2 GeoJSON route graph, which is all Nav2's route \
                     server reads (`knowmesh map export <map> --format geojson` writes one)"
                ));
            }
            let g = knowmesh_nav2::Graph::load(path)?;
            let notes = g.warnings();
            (g.into_map(), notes)
        }
        CheckFor::Simulator => {
            let m = map::load(file).map_err(|e| {
                // A route graph for a Nav2 robot is checked by Nav2's rules.
                let nav2_ok = is_nav2 && knowmesh_nav2::Graph::load(path).is_ok();
                let hint = if nav2_ok {
                    format!(" (Nav2's rules accept it, for `knowmesh nav2 --graph`: `knowmesh map check --for nav2 {file}`)")
                } else {
                    String::new()
                };
                anyhow!("{e}{hint}")
            })?;
            // A Nav2 graph: what knowmesh nav2 would do with its ids.
            let notes = match is_nav2 {
                true => knowmesh_nav2::Graph::load(path)
                    .map(|g| g.warnings())
                    .unwrap_or_default(),
                false => Vec::new(),
            };
            (m, notes)
        }
    };
    println!(
        "{file}: ok for {}: map {} with {} nodes, {} directed edges, {} ports",
        match for_use {
            CheckFor::Simulator => "the simulator",
            CheckFor::Nav2 => "nav2",
        },
        m.name(),
        m.node_count(),
        m.edge_count(),
        port_count(&m)
    );
    for n in notes {
        println!("{file}: note: {n}");
    }
    Ok(())
}

fn port_count(m: &ontology::Map) -> usize {
    m.nodes()
        .iter()
        .filter(|n| n.kind == NodeKind::Port)
        .count()
}

/// Plan a path on a map.
///
/// With no observations at all every estimator falls back to the distance
/// heuristic; give --store to plan on what an agent's store knows.
///
/// Example:
///   knowmesh plan --map map1 --from p1 --to p6
#[derive(Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct PlanArgs {
    #[arg(long, default_value = "map1")]
    pub map: String,
    /// Start node id.
    #[arg(long)]
    pub from: String,
    /// Goal node id.
    #[arg(long)]
    pub to: String,
    /// static, last, bilinear, fleet or spatial.
    #[arg(long, default_value = "static")]
    pub estimator: String,
    #[arg(long, default_value_t = 4)]
    pub regression: usize,
    /// An agent's data directory: plan on what it knows.
    #[arg(long, value_name = "DIR")]
    pub store: Option<std::path::PathBuf>,
    /// Plan as this robot (whose factors the estimator learns).
    #[arg(long, default_value = "r1")]
    pub robot: String,
    /// Departure, mission seconds [default: just after the newest observation].
    #[arg(long)]
    pub at: Option<f64>,
}

pub fn run_plan(args: PlanArgs) -> Result<ExitCode> {
    let m = Arc::new(super::load_map(&args.map)?);
    let node = |id: &str, flag: &str| {
        m.node_idx(id).ok_or_else(|| {
            anyhow!(
                "--{flag} {id:?}: no such node in map {} (see `knowmesh map show {}`)",
                m.name(),
                args.map
            )
        })
    };
    let (from, to) = (node(&args.from, "from")?, node(&args.to, "to")?);
    let est = super::agent::estimator_config(&args.estimator, args.regression)?;
    let store = match &args.store {
        Some(dir) => Store::open(dir, Retention::default())
            .map_err(|e| anyhow!("--store {}: {e}", dir.display()))?,
        None => Store::in_memory(Retention::default()),
    };
    let newest = store.iter().map(|o| o.finished_at).max().unwrap_or(0);
    let now = args.at.map(|s| (s * 1e9) as u64).unwrap_or(newest);
    let mut brain = Brain::new(BrainConfig::new(&args.robot, est, true), m.clone(), store)?;
    let plan = brain.plan(from, to, now)?;
    let commands = planner::drive_commands(&m, &plan.path, None);
    print!("{}", planner::format_plan(&m, &plan.path, &commands));
    if !plan.path.edges.is_empty() {
        println!(
            "ETA {:.1} s, p10-p90 {:.1} to {:.1} s (from the estimates' variances, scaled to this robot's own past errors)",
            plan.eta.mean_s, plan.eta.p10_s, plan.eta.p90_s
        );
    }
    Ok(ExitCode::SUCCESS)
}
