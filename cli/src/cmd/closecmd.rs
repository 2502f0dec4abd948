//! `knowmesh close` and `knowmesh open`: an operator shuts an edge for the
//! fleet, or opens it again.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Args;
use mesh::{Mesh, ZenohArgs};
use protocol::closure::{Action, Closure, Issuer, MAX_SPAN_NS};
use protocol::keys;
use protocol::signing::SigningKey;
use protocol::status::AgentStatus;

/// Close an edge for the whole fleet: robots plan around it, and each
/// `knowmesh nav2` tells its route server (closed_edges) until it expires.
///
/// Every closure expires (--for, at most a week). The closure is published
/// on closure/<origin>/<dest> as an operator's word: a robot passing the
/// edge does not open it, only `knowmesh open` (or its expiry) does. The
/// command waits until the fleet's agents report it held (their status),
/// and says which did. In a secure fleet, sign with an operator's key
/// (`knowmesh certs --operators ops1`): only an operator's closure is taken.
///
/// Examples:
///   knowmesh close p1/j_1_0 --for 30m --why "pallet in the aisle" -e tcp/127.0.0.1:7501
///   knowmesh close n3/n5 --for 2h --why "floor being mopped" --as ops1 \
///       -c /secure/fleet/ops1.json5 --signing-key /secure/fleet/ops1.signing
#[derive(Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct CloseArgs {
    /// The edge, as `<origin>/<dest>` (node ids of the fleet's map).
    pub edge: String,
    /// How long it stays closed, in the fleet's time (a simulated fleet's
    /// clock runs faster): a number and a unit, s, m, h or d (e.g. 90s, 30m, 2h).
    #[arg(long = "for", value_name = "SPAN", default_value = "30m")]
    pub span: String,
    /// Why, in a line (shown by the monitor and in every agent's status).
    #[arg(long, default_value = "")]
    pub why: String,
    #[command(flatten)]
    pub common: OperatorArgs,
}

/// Open an edge an operator, or the robots, closed: robots plan through it
/// again, and each route server is told (opened_edges).
///
/// Example:
///   knowmesh open p1/j_1_0 -e tcp/127.0.0.1:7501
#[derive(Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct OpenArgs {
    /// The edge, as `<origin>/<dest>`.
    pub edge: String,
    #[command(flatten)]
    pub common: OperatorArgs,
}

/// What `close` and `open` share.
#[derive(Args, Debug)]
pub struct OperatorArgs {
    /// The operator's id (with --signing-key, the key's).
    #[arg(long = "as", value_name = "ID", default_value = "operator")]
    pub operator: String,
    /// The operator's signing key (`knowmesh certs --operators`), in a secure fleet.
    #[arg(long, value_name = "FILE")]
    pub signing_key: Option<PathBuf>,
    /// Seconds to wait for the fleet's agents to report the change.
    #[arg(long, default_value_t = 10.0)]
    pub wait: f64,
    #[command(flatten)]
    pub zenoh: ZenohArgs,
}

/// `90s`, `30m`, `2h`, `1d` in nanoseconds.
pub fn parse_span(text: &str) -> Result<u64> {
    let t = text.trim();
    let (num, unit) = t.split_at(t.find(|c: char| c.is_ascii_alphabetic()).unwrap_or(t.len()));
    let n: f64 = num
        .parse()
        .ok()
        .filter(|n: &f64| n.is_finite() && *n > 0.0)
        .with_context(|| format!("--for {text:?}: a positive number and a unit, e.g. 30m"))?;
    let per = match unit {
        "s" => 1.0,
        "m" | "min" => 60.0,
        "h" => 3600.0,
        "d" => 86_400.0,
        _ => bail!("--for {text:?}: the unit is s, m, h or d, e.g. 30m"),
    };
    let ns = n * per * 1e9;
    if ns > MAX_SPAN_NS as f64 {
        bail!("--for {text:?}: at most a week (a permanent change is a new map)");
    }
    Ok(ns as u64)
}

fn parse_edge(text: &str) -> Result<(String, String)> {
    let (o, d) = text
        .split_once('/')
        .with_context(|| format!("{text:?}: the edge is <origin>/<dest>, e.g. p1/j_1_0"))?;
    for id in [o, d] {
        ontology::ids::check_id(id).map_err(|e| anyhow::anyhow!("{text:?}: node {id:?}: {e}"))?;
    }
    Ok((o.to_string(), d.to_string()))
}

pub fn run_close(a: CloseArgs) -> Result<ExitCode> {
    let span = parse_span(&a.span)?;
    publish(&a.edge, Action::Close, Some(span), &a.why, &a.common)
}

pub fn run_open(a: OpenArgs) -> Result<ExitCode> {
    publish(
        &a.edge,
        Action::Open,
        None,
        "opened by an operator",
        &a.common,
    )
}

fn publish(
    edge: &str,
    action: Action,
    span: Option<u64>,
    why: &str,
    args: &OperatorArgs,
) -> Result<ExitCode> {
    let (origin, dest) = parse_edge(edge)?;
    ontology::ids::check_id(&args.operator)
        .map_err(|e| anyhow::anyhow!("--as {:?}: {e}", args.operator))?;
    if !(args.wait.is_finite() && (0.0..=600.0).contains(&args.wait)) {
        bail!("--wait {}: seconds between 0 and 600", args.wait);
    }
    let key = match &args.signing_key {
        Some(p) => {
            let k = SigningKey::load(p).context("--signing-key")?;
            if k.robot() != args.operator && args.operator != "operator" {
                bail!(
                    "--as {} with the signing key of {}: give the key's own id (or leave --as out)",
                    args.operator,
                    k.robot()
                );
            }
            Some(k)
        }
        None => None,
    };
    let by = key
        .as_ref()
        .map_or(args.operator.clone(), |k| k.robot().to_string());
    let config = args.zenoh.to_config()?;
    let wait = Duration::from_secs_f64(args.wait);
    let (origin, dest, why) = (origin, dest, why.to_string());
    super::runtime()?.block_on(async move {
        let mesh = Mesh::open(config).await?;
        let statuses = mesh.subscribe(keys::STATUS_ALL).await?;
        // The fleet's time, as its agents report it (a real fleet's is UNIX
        // time; a simulated one's runs faster): a status arrives every
        // second, so wait for one, then routes to the agents are up too.
        let settle = Instant::now() + Duration::from_secs(3);
        let mut fleet_now = None;
        while fleet_now.is_none() && Instant::now() < settle {
            if let Ok(Ok(s)) =
                tokio::time::timeout(Duration::from_millis(200), statuses.recv_async()).await
            {
                fleet_now = AgentStatus::from_json(&s.payload().to_bytes()).map(|st| st.mission_time);
            }
        }
        // An operator's seq is the UNIX time of the command, which no later
        // command of the same operator repeats.
        let unix = knowmesh_agent::clock::unix_now_ns();
        let now = fleet_now.unwrap_or(unix);
        let c = Closure {
            origin,
            dest,
            by,
            seq: unix,
            issuer: Issuer::Operator,
            action,
            since: now,
            until: now + span.unwrap_or(0),
            why,
        };
        c.validate().map_err(|e| anyhow::anyhow!("{edge}: {e}"))?;
        let (payload, encoding) = match &key {
            Some(k) => (
                k.sign_closure(&c).context("--signing-key")?,
                protocol::closure::SIGNED_ENCODING,
            ),
            None => (c.encode(), protocol::closure::PLAIN_ENCODING),
        };
        mesh.publish_closure(&c.key(), payload, encoding).await?;
        let verb = match action {
            Action::Close => "closed",
            _ => "opened",
        };
        // Who holds it now, by their statuses (each reports every second,
        // and at once when it takes a closure).
        let published = Instant::now();
        let deadline = published + wait;
        let mut agreed = std::collections::BTreeSet::new();
        let mut seen = std::collections::BTreeSet::new();
        while Instant::now() < deadline {
            match tokio::time::timeout(Duration::from_millis(200), statuses.recv_async()).await {
                Ok(Ok(s)) => {
                    let Some(st) = AgentStatus::from_json(&s.payload().to_bytes()) else {
                        continue;
                    };
                    seen.insert(st.id.clone());
                    let holds = st
                        .closed
                        .iter()
                        .any(|e| e.origin == c.origin && e.dest == c.dest && e.by == c.by);
                    if holds == (action == Action::Close) {
                        agreed.insert(st.id);
                    } else {
                        agreed.remove(&st.id);
                    }
                }
                Ok(Err(_)) => break,
                Err(_) => {}
            }
            let everyone_reported = published.elapsed() > Duration::from_millis(1500);
            if everyone_reported && !seen.is_empty() && agreed.len() == seen.len() {
                break;
            }
        }
        mesh.close(Duration::from_secs(3)).await;
        let line = serde_json::json!({
            "event": verb,
            "edge": format!("{}/{}", c.origin, c.dest),
            "by": c.by,
            "since": c.since,
            "until": c.until,
            "agents_seen": seen,
            "agents_holding": agreed,
        });
        super::agent::print_line(&line.to_string());
        if seen.is_empty() {
            eprintln!("knowmesh: no agent reported within {wait:?}: {verb} {}/{} was published, but nobody was seen to take it", c.origin, c.dest);
        } else if agreed.len() < seen.len() {
            let missing: Vec<&String> = seen.difference(&agreed).collect();
            eprintln!(
                "knowmesh: {verb} {}/{}: {} of {} agents report it; not yet {missing:?} \
                 (is it an edge of their map? their `rejects` say)",
                c.origin,
                c.dest,
                agreed.len(),
                seen.len()
            );
        }
        Ok(ExitCode::SUCCESS)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spans_take_a_unit_and_stay_below_a_week() {
        assert_eq!(parse_span("90s").unwrap(), 90_000_000_000);
        assert_eq!(parse_span("30m").unwrap(), 1_800_000_000_000);
        assert_eq!(parse_span("1.5h").unwrap(), 5_400_000_000_000);
        for bad in ["", "30", "0m", "-5m", "3w", "8d", "m"] {
            assert!(parse_span(bad).is_err(), "{bad}");
        }
        assert!(parse_edge("p1/j_1_0").is_ok());
        for bad in ["p1", "p1/", "/p1", "p1/a/b", "p 1/x"] {
            assert!(parse_edge(bad).is_err(), "{bad}");
        }
    }
}
