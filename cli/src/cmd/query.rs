//! `knowmesh query` and `knowmesh sparql`: ask the mesh.

use std::process::ExitCode;
use std::time::Duration;

use std::path::PathBuf;

use anyhow::{anyhow, Context, Result};
use clap::Args;
use mesh::{Mesh, ZenohArgs};
use ontology::Observation;
use protocol::keys;
use protocol::params::FetchParams;
use protocol::receive::{Receiver, Trust};
use protocol::signing::FleetKeys;

/// Ask the mesh for observations, like zenoh's z_get.
///
/// Every agent answers from its own store; replies are merged by (robot, seq)
/// and checked as an agent checks them. In a secure fleet (signed
/// observations), give --fleet-keys to verify each signature; without it,
/// signed observations are shown and counted as not verified.
///
/// Examples:
///   knowmesh query 'edge/**?limit=5' -e tcp/127.0.0.1:7501 --no-multicast-scouting
///   knowmesh query 'edge/p1/*?since=0;robot=r2' --json
///   knowmesh query 'edge/**' -c fleet/r1.json5 --fleet-keys fleet/fleet-keys
#[derive(Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct QueryArgs {
    /// Selector: key expression under edge/, with optional ?since=..;until=..;limit=..;robot=..
    #[arg(default_value = "edge/**")]
    pub selector: String,
    /// Print JSON lines instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Seconds to wait for replies.
    #[arg(long, default_value_t = 3.0)]
    pub timeout: f64,
    /// Seconds to wait for peers to be discovered before asking.
    #[arg(long, default_value_t = 1.0)]
    pub settle: f64,
    /// The fleet's public keys (`fleet-keys`, from `knowmesh certs`): verify
    /// signed observations, and refuse those that do not verify.
    #[arg(long, value_name = "FILE")]
    pub fleet_keys: Option<PathBuf>,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// How a tool treats signatures: verified against `--fleet-keys` when
/// given, else decoded and marked unverified.
pub fn trust(fleet_keys: Option<&PathBuf>) -> Result<Trust> {
    Ok(match fleet_keys {
        Some(p) => Trust::Fleet(FleetKeys::load(p).context("--fleet-keys")?),
        None => Trust::Unverified,
    })
}

/// Run a SPARQL SELECT on one agent's ontology (agent/<id>/onto).
///
/// Example:
///   knowmesh sparql r1 'PREFIX km: <https://knowmesh.dev/ontology#>
///     SELECT ?o ?tt WHERE { ?o a km:Observation ; km:tt ?tt } LIMIT 5'
#[derive(Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct SparqlArgs {
    /// The agent to ask.
    pub agent: String,
    /// The SELECT query; omit to get the agent's whole ontology as Turtle.
    pub query: Option<String>,
    #[arg(long, default_value_t = 5.0)]
    pub timeout: f64,
    #[arg(long, default_value_t = 1.0)]
    pub settle: f64,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

fn seconds(flag: &str, s: f64) -> Result<Duration> {
    if !(s.is_finite() && (0.0..=3600.0).contains(&s)) {
        return Err(anyhow!("--{flag} {s}: must be between 0 and 3600 seconds"));
    }
    Ok(Duration::from_secs_f64(s))
}

pub fn run_query(args: QueryArgs) -> Result<ExitCode> {
    let (key, params) = args
        .selector
        .split_once('?')
        .unwrap_or((&args.selector, ""));
    if !key.starts_with("edge/") && key != "edge/**" {
        return Err(anyhow!(
            "selector {:?}: the key must be under edge/ (e.g. edge/** or edge/<o>/<d>)",
            args.selector
        ));
    }
    zenoh::key_expr::KeyExpr::try_from(key.to_string())
        .map_err(|e| anyhow!("selector {:?}: bad key expression: {e}", args.selector))?;
    let params =
        FetchParams::parse(params).map_err(|e| anyhow!("selector {:?}: {e}", args.selector))?;
    let timeout = seconds("timeout", args.timeout)?;
    let settle = seconds("settle", args.settle)?;
    let trust = trust(args.fleet_keys.as_ref())?;
    let config = args.zenoh.to_config()?;
    super::runtime()?.block_on(async move {
        let mesh = Mesh::open(config).await?;
        tokio::time::sleep(settle).await;
        let reply = mesh.fetch(key, &params, timeout).await?;
        let mut receiver = Receiver::new(trust);
        let mut seen = std::collections::HashSet::new();
        let mut rows: Vec<Observation> = Vec::new();
        let (mut signed, mut unverified) = (0, 0);
        for s in &reply.samples {
            match receiver.check(&s.key, &s.payload, None, None) {
                Ok(r) if seen.insert((r.observation.robot, r.observation.seq)) => {
                    signed += r.signature.is_some() as usize;
                    unverified += (r.signature.is_some() && !r.verified) as usize;
                    rows.push(r.observation.to_owned());
                }
                Ok(_) => {}
                Err(e) => receiver.reject("reply", &e),
            }
        }
        rows.sort_by(|a, b| {
            (a.finished_at, &a.robot, a.seq).cmp(&(b.finished_at, &b.robot, b.seq))
        });
        for e in &reply.errors {
            eprintln!("a peer refused the query: {e}");
        }
        if args.json {
            for o in &rows {
                println!("{}", serde_json::to_string(o)?);
            }
        } else {
            println!(
                "{:<8} {:>6} {:<22} {:>14} {:>10} {:>8}",
                "robot", "seq", "edge", "finished_s", "tt_s", "held_s"
            );
            for o in &rows {
                println!(
                    "{:<8} {:>6} {:<22} {:>14.3} {:>10.3} {:>8.3}",
                    o.robot,
                    o.seq,
                    format!("{}->{}", o.origin, o.dest),
                    o.finished_at as f64 / 1e9,
                    o.travel_time_s,
                    o.held_s
                );
            }
        }
        let refused: Vec<String> = receiver
            .counts()
            .iter()
            .map(|(reason, n)| format!("{n} {reason}"))
            .collect();
        eprintln!(
            "{} observations ({} replies, {} refused{}){}",
            rows.len(),
            reply.samples.len(),
            receiver.rejected(),
            if refused.is_empty() {
                String::new()
            } else {
                format!(": {}", refused.join(", "))
            },
            match (signed, unverified) {
                (0, _) => String::new(),
                (n, 0) => format!("; {n} signed, every signature verified"),
                (n, u) =>
                    format!("; {n} signed, {u} not verified (give --fleet-keys to verify them)"),
            }
        );
        mesh.close(Duration::from_secs(2)).await;
        Ok(ExitCode::SUCCESS)
    })
}

pub fn run_sparql(args: SparqlArgs) -> Result<ExitCode> {
    ontology::ids::check_id(&args.agent).map_err(|e| anyhow!("agent id {:?}: {e}", args.agent))?;
    let timeout = seconds("timeout", args.timeout)?;
    let settle = seconds("settle", args.settle)?;
    let config = args.zenoh.to_config()?;
    super::runtime()?.block_on(async move {
        let mesh = Mesh::open(config).await?;
        tokio::time::sleep(settle).await;
        let answer = mesh
            .ask_text(&keys::onto_key(&args.agent), args.query.clone(), timeout)
            .await?;
        mesh.close(Duration::from_secs(2)).await;
        match answer {
            Ok(text) => {
                println!("{text}");
                Ok(ExitCode::SUCCESS)
            }
            Err(e) => Err(anyhow!("agent {}: {e}", args.agent)),
        }
    })
}
