//! The `knowmesh` subcommands.

pub mod agent;
pub mod bench;
pub mod certs;
pub mod closecmd;
pub mod experiment;
pub mod launch;
pub mod maps;
pub mod monitor;
pub mod nav2;
pub mod query;
pub mod store;
pub mod worldcmd;

use std::process::ExitCode;

use anyhow::Result;
use clap::{Parser, Subcommand};

/// knowmesh: a peer-to-peer knowledge mesh for fleets of mobile robots.
///
/// Each agent records the edges its robot drives, shares them over zenoh
/// (no broker, no coordinator), estimates every edge's travel time with a
/// Kalman filter and plans with Dijkstra on those estimates.
///
/// Start here:
///   knowmesh launch                 4 agents on map1, a few tasks each
///   knowmesh monitor                watch a running fleet
///   knowmesh experiment             reproduce the paper's experiments
///   knowmesh map list               the built-in floor maps
#[derive(Parser, Debug)]
#[command(
    name = "knowmesh",
    version,
    verbatim_doc_comment,
    propagate_version = true
)]
pub struct Cli {
    /// More logging on stderr (-v info, -vv debug); RUST_LOG overrides.
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    pub verbose: u8,
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand, Debug)]
pub enum Command {
    /// Run one agent: a zenoh peer driving a simulated robot through its tasks.
    Agent(agent::AgentArgs),
    /// Run an agent beside a ROS 2 Nav2 robot: learn from its routes, push the fleet's costs.
    Nav2(nav2::Nav2Args),
    /// Start a fleet of agents on loopback and print what each did.
    Launch(launch::LaunchArgs),
    /// Floor maps: list, show, check a file, export.
    #[command(subcommand)]
    Map(maps::MapCommand),
    /// Plan a path on a map and print it with per-edge estimates and drive commands.
    Plan(maps::PlanArgs),
    /// The simulated world: print true travel times.
    #[command(subcommand)]
    World(worldcmd::WorldCommand),
    /// Ask the mesh for observations, like zenoh's z_get.
    Query(query::QueryArgs),
    /// Run a SPARQL SELECT on one agent's ontology.
    Sparql(query::SparqlArgs),
    /// Reproduce the paper's Experiments I and II, with honest figures.
    Experiment(experiment::ExperimentArgs),
    /// Watch a fleet through zenoh: terminal UI, NDJSON or a web page.
    Monitor(monitor::MonitorArgs),
    /// Measure knowmesh against raw zenoh (and petgraph) in one run.
    Bench(bench::BenchArgs),
    /// Generate a secure fleet: CA, per-agent certificates, signing keys, zenoh configs.
    Certs(certs::CertsArgs),
    /// An agent's data dir, offline: what it holds, and migrating an old one.
    #[command(subcommand)]
    Store(store::StoreCommand),
    /// Close an edge for the whole fleet, for a while (an operator's word).
    Close(closecmd::CloseArgs),
    /// Open an edge that was closed.
    Open(closecmd::OpenArgs),
    /// Child process of `knowmesh bench`.
    #[command(hide = true)]
    BenchPeer(bench::BenchPeerArgs),
}

/// glibc malloc, tuned for a long-lived agent process:
/// - **One arena**, unless the user set `MALLOC_ARENA_MAX`. glibc gives each
///   of an agent's ~9 threads (tokio workers, zenoh's runtimes) an arena of
///   its own, and the pages they keep add up, at no measurable CPU cost for
///   one arena (BENCHMARKS.md, scale).
/// - **Free memory goes back to the system**: every [`HEAP_TRIM_PERIOD`] a
///   thread calls `malloc_trim(0)`. glibc returns only the top of its heap
///   by itself; a burst (a backlog of pushes when the host is saturated, a
///   catch-up's answers) leaves free pages scattered below, which an agent
///   kept for the rest of its life.
///
/// Call before any thread is spawned.
pub fn lean_malloc(command: &Command) {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    if matches!(
        command,
        Command::Agent(_) | Command::Nav2(_) | Command::BenchPeer(_)
    ) {
        if std::env::var_os("MALLOC_ARENA_MAX").is_none() {
            // SAFETY: mallopt only sets an allocator parameter; no thread runs yet.
            unsafe {
                libc::mallopt(libc::M_ARENA_MAX, 1);
            }
        }
        let trimmer = std::thread::Builder::new()
            .name("heap-trim".into())
            .stack_size(64 * 1024)
            .spawn(|| loop {
                std::thread::sleep(HEAP_TRIM_PERIOD);
                let t = std::time::Instant::now();
                // SAFETY: malloc_trim only releases free pages of the heap.
                unsafe {
                    libc::malloc_trim(0);
                }
                tracing::trace!("malloc_trim took {:?}", t.elapsed());
            });
        if let Err(e) = trimmer {
            tracing::debug!("no heap-trim thread: {e}");
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    let _ = command;
}

/// How often an agent process returns its free heap pages ([`lean_malloc`]).
pub const HEAP_TRIM_PERIOD: std::time::Duration = std::time::Duration::from_secs(10);

/// Gives an agent process (and a bench peer, which plays one) the agents'
/// zenoh runtime ([`mesh::config::AGENT_ZENOH_RUNTIME`]) unless
/// `ZENOH_RUNTIME` is set. zenoh reads it when its first runtime starts:
/// call before any session is opened, and before any thread is spawned.
pub fn lean_zenoh_runtime(command: &Command) {
    if matches!(
        command,
        Command::Agent(_) | Command::Nav2(_) | Command::BenchPeer(_)
    ) {
        mesh::config::use_agent_runtime_unless_set();
    }
}

/// Logging to stderr; stdout is for results.
///
/// Unless RUST_LOG says otherwise, and below -vv, zenoh's admin space is
/// kept to errors: its only warning, "Unable to find transport for link
/// event", is a race inside zenoh when a link closes as its session goes
/// (seen when a fleet stops mid-run), which no user can act on.
pub fn init_tracing(verbose: u8) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter(verbose)));
    let _ = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_target(false)
        .try_init();
}

/// The log filter of `-v` repeated `verbose` times, when RUST_LOG is unset.
fn default_filter(verbose: u8) -> &'static str {
    match verbose {
        0 => "warn,zenoh::api::admin=error",
        1 => "info,zenoh=warn,zenoh::api::admin=error",
        _ => "debug,zenoh=info",
    }
}

/// Runs a parsed command line.
pub fn run(cli: Cli) -> Result<ExitCode> {
    match cli.command {
        Command::Agent(a) => agent::run(a),
        Command::Nav2(a) => nav2::run(a),
        Command::Launch(a) => launch::run(a),
        Command::Map(m) => maps::run_map(m),
        Command::Plan(p) => maps::run_plan(p),
        Command::World(w) => worldcmd::run(w),
        Command::Query(q) => query::run_query(q),
        Command::Sparql(s) => query::run_sparql(s),
        Command::Experiment(e) => experiment::run(e),
        Command::Monitor(m) => monitor::run(m),
        Command::Bench(b) => bench::run(b),
        Command::Certs(c) => certs::run(c),
        Command::Close(c) => closecmd::run_close(c),
        Command::Open(o) => closecmd::run_open(o),
        Command::Store(s) => store::run(s),
        Command::BenchPeer(b) => bench::run_peer(b),
    }
}

/// A multi-threaded tokio runtime (zenoh panics on a current-thread one).
pub fn runtime() -> Result<tokio::runtime::Runtime> {
    Ok(knowmesh_agent::runtime()?)
}

/// Loads a map by built-in name or path, with the error naming it.
pub fn load_map(spec: &str) -> Result<ontology::Map> {
    Ok(ontology::map::load(spec)?)
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_default_log_filters_parse() {
        for verbose in 0..3 {
            let f = super::default_filter(verbose);
            assert!(tracing_subscriber::EnvFilter::try_new(f).is_ok(), "{f}");
        }
    }
}
