//! `knowmesh monitor`: watch a fleet through zenoh (the `monitor` crate does the work).

use std::net::SocketAddr;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{anyhow, Result};
use clap::Args;
use mesh::ZenohArgs;
use monitor::{Face, MonitorOptions};

/// Watch a fleet through zenoh: a terminal UI, NDJSON or a web page.
///
/// The monitor joins the mesh as a passive session (it declares no
/// liveliness token and no queryable, so no agent takes it for a peer),
/// fetches what the fleet knows at start and then follows presence,
/// statuses and observations. Agents that stop reporting for 3 s are
/// marked stale; edges are compared with the distance heuristic
/// (length / 0.5 m/s), so a slow zone stands out.
///
/// Terminal keys: a agents, e edges, m mesh, Tab next view, q / Esc / Ctrl-C quit.
///
/// Examples:
///   knowmesh monitor -e tcp/127.0.0.1:7501 --no-multicast-scouting
///   knowmesh monitor --json --duration 10 | jq -c 'select(.event=="summary")'
///   knowmesh monitor --web 127.0.0.1:8080      then open http://127.0.0.1:8080/
///   knowmesh monitor --json -c fleet/r1.json5 --fleet-keys fleet/fleet-keys   (a secure fleet)
#[derive(Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct MonitorArgs {
    /// Print one JSON object per event on stdout (NDJSON) instead of the terminal UI.
    #[arg(long)]
    pub json: bool,
    /// Serve a live web page (SVG map) on this address, e.g. 127.0.0.1:8080.
    #[arg(long, value_name = "ADDR", conflicts_with = "json")]
    pub web: Option<SocketAddr>,
    /// Exit (status 0) after this many seconds.
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// The fleet's map (built-in name or file; a Nav2 route graph as `knowmesh nav2 --graph` takes it)
    /// [default: the one named in the agents' statuses].
    #[arg(long)]
    pub map: Option<String>,
    /// Newest observations per edge fetched at start.
    #[arg(long, default_value_t = 5)]
    pub limit: usize,
    /// The fleet's public keys (`fleet-keys`, from `knowmesh certs`): verify
    /// signed observations [default: show them, marked unverified].
    #[arg(long, value_name = "FILE")]
    pub fleet_keys: Option<std::path::PathBuf>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

pub fn run(args: MonitorArgs) -> Result<ExitCode> {
    let duration = match args.duration {
        None => None,
        Some(s) if s.is_finite() && s > 0.0 && s <= 7.0 * 86_400.0 => {
            Some(Duration::from_secs_f64(s))
        }
        Some(s) => {
            return Err(anyhow!(
                "--duration {s}: must be a number of seconds between 0 and 604800"
            ))
        }
    };
    if args.limit == 0 || args.limit > protocol::params::MAX_LIMIT {
        return Err(anyhow!(
            "--limit {}: must be between 1 and {}",
            args.limit,
            protocol::params::MAX_LIMIT
        ));
    }
    let map = match &args.map {
        // The monitor only draws the map: a Nav2 fleet's route graph is
        // taken as `knowmesh nav2` takes it, dead ends and all.
        Some(spec) => Some(Arc::new(ontology::map::load_for(
            spec,
            ontology::map::Use::Nav2,
        )?)),
        None => None,
    };
    let face = match (args.json, args.web) {
        (true, _) => Face::Json,
        (false, Some(addr)) => Face::Web(addr),
        (false, None) => Face::Tui,
    };
    let title = args
        .zenoh
        .namespace
        .clone()
        .unwrap_or_else(|| protocol::keys::DEFAULT_NAMESPACE.to_string());
    let trust = super::query::trust(args.fleet_keys.as_ref())?;
    let zenoh = args.zenoh.to_config()?;
    let opts = MonitorOptions {
        trust,
        duration,
        map,
        fetch_limit: args.limit,
        title,
        ..MonitorOptions::new(zenoh, face)
    };
    super::runtime()?.block_on(monitor::run(opts))?;
    Ok(ExitCode::SUCCESS)
}
