//! The processes of one fleet: its routers (`knowmesh_fleet`'s, in a
//! chain) and its members (`knowmesh bench-peer scale` or `raw-scale`),
//! started, told "go", heard from, and stopped.

use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use knowmesh_agent::clock::unix_now_ns;
use knowmesh_fleet::routers::{self, Links, RouterOptions, Routers};

use super::{Kind, Shape, Spec, CLIENT_WAITS_FOR_ROUTER};
use crate::reports::{Produced, Ready, Report};
use crate::{tempfile_dir, zenoh_args, Children, Setup, TempDir, CHILD_DEATH_SIGNAL};

/// Propagation is timed by each push's zenoh timestamp (one host, one
/// clock), so the bench's fleets, raw and knowmesh alike, stamp with an HLC,
/// which deployed agents do not (`mesh::config`).
const HLC_STAMPS: &str = "timestamping/enabled:{router:true,peer:true,client:true}";

/// One fleet's running processes; stopped (members, then routers) on drop.
pub struct Members {
    children: Children,
    routers: Option<Routers>,
    /// When the first member was spawned.
    pub started: Instant,
    /// How long a member waits for the others before it says it is ready.
    ready_timeout: u64,
    seconds: u64,
    n: usize,
    /// The members' data dirs (knowmesh), removed after the routers and
    /// members are gone.
    _tmp: TempDir,
}

impl Members {
    /// Starts the fleet's routers (routed) and its `spec.n` members, in a
    /// namespace of its own, each member told its production.
    pub fn start(setup: &Setup, spec: &Spec) -> Result<Members> {
        let n = spec.n;
        let tmp = tempfile_dir(&format!("scale{n}"))?;
        let routers = match spec.shape {
            Shape::Routed(r) => Some(start_routers(
                spec.zenohd.context("no zenohd for a routed fleet")?,
                r,
            )?),
            Shape::Mesh => None,
        };
        let ports = match spec.shape {
            Shape::Routed(_) => Vec::new(),
            Shape::Mesh => crate::listen_ports(n)?,
        };
        let epoch = unix_now_ns().saturating_sub(3600 * 1_000_000_000);
        // A namespace per fleet: the previous fleet's stragglers cannot interfere.
        let fleet_setup = Setup {
            namespace: format!(
                "{}/scale{n}-{}-{}-{}",
                setup.namespace,
                spec.variant.name.replace(' ', "_"),
                spec.shape.name(),
                spec.kind.name().replace(' ', "_")
            ),
            ..setup.clone()
        };
        let env: Vec<(String, String)> = spec
            .variant
            .runtime
            .iter()
            .map(|r| ("ZENOH_RUNTIME".to_string(), r.clone()))
            .collect();
        // Starting hundreds of processes on 2 cores takes a while.
        let ready_timeout = 90 + n as u64 / 2;
        let mut children = Children::new();
        let started = Instant::now();
        for i in 0..n {
            let id = member_id(i);
            let args = member_args(spec, i, epoch, &tmp, ready_timeout);
            let zenoh = member_zenoh(&fleet_setup, spec, i, &ports, routers.as_ref());
            children.spawn(&fleet_setup, &id, &zenoh, &args, &env)?;
        }
        Ok(Members {
            children,
            routers,
            started,
            ready_timeout,
            seconds: spec.seconds,
            n,
            _tmp: tmp,
        })
    }

    /// Every member's [`Ready`], in member order.
    pub fn wait_ready(&mut self) -> Result<Vec<Ready>> {
        self.children
            .wait_all(Duration::from_secs(self.ready_timeout + 60))
    }

    /// The members' pids, in member order.
    pub fn pids(&self) -> Vec<u32> {
        self.children.pids()
    }

    pub fn router_pids(&self) -> Vec<u32> {
        self.routers.as_ref().map(Routers::pids).unwrap_or_default()
    }

    /// "go" to every member: production starts.
    pub fn go(&mut self) -> Result<()> {
        for i in 0..self.n {
            self.children.send(i, "go")?;
        }
        Ok(())
    }

    /// Every member's [`Produced`], once production has ended.
    pub fn wait_produced(&mut self) -> Result<Vec<Produced>> {
        self.children
            .wait_all(Duration::from_secs(self.seconds + 120))
    }

    /// Every member's [`Report`], after its drain and catch-up.
    pub fn wait_reports(&mut self) -> Result<Vec<Report>> {
        self.children
            .wait_all(Duration::from_secs(60 + self.n as u64 / 4))
    }

    /// Members first (their stdin closed, 5 s to exit), then the routers
    /// they talk through.
    pub fn stop(mut self) {
        self.children.stop(Duration::from_secs(5));
        drop(self.routers.take());
    }
}

/// `count` zenohd routers on loopback in a chain (router k connected to
/// k - 1), tied to the bench, each waited for until it listens.
fn start_routers(zenohd: &std::path::Path, count: usize) -> Result<Routers> {
    let ports = crate::listen_ports(count)?;
    let opts = RouterOptions {
        death_signal: Some(CHILD_DEATH_SIGNAL),
        ..RouterOptions::new(Links::Chain)
    };
    Ok(Routers::start(zenohd, &ports, &opts)?)
}

/// Fleet member `i`'s id: `a<i>`.
fn member_id(i: usize) -> String {
    format!("a{i}")
}

/// The `bench-peer` arguments of member `i` ([`member_id`]): its mode, then its
/// production; unless `spec.aligned`, its puts come `i / n` of a period
/// after "go", so that the fleet's puts are spread evenly over the period.
fn member_args(
    spec: &Spec,
    i: usize,
    epoch: u64,
    tmp: &TempDir,
    ready_timeout: u64,
) -> Vec<String> {
    let id = member_id(i);
    let mut a = match spec.kind {
        Kind::Raw | Kind::RawDrop => vec![
            "raw-scale".to_string(),
            "--id".into(),
            id.clone(),
            "--congestion".into(),
            if spec.kind == Kind::Raw {
                "block"
            } else {
                "drop"
            }
            .into(),
        ],
        Kind::Km | Kind::KmUntimed => vec![
            "scale".to_string(),
            "--id".into(),
            id.clone(),
            "--epoch".into(),
            epoch.to_string(),
            "--data-dir".into(),
            tmp.0.join(&id).display().to_string(),
        ],
    };
    a.extend([
        "--peers".into(),
        (spec.n - 1).to_string(),
        "--seconds".into(),
        spec.seconds.to_string(),
        "--rate".into(),
        spec.rate.to_string(),
        "--phase".into(),
        member_phase(spec, i).to_string(),
        "--ready-timeout".into(),
        ready_timeout.to_string(),
    ]);
    if matches!(spec.shape, Shape::Routed(_)) {
        a.push("--routed".into());
    }
    if spec.kind == Kind::KmUntimed {
        a.push("--untimed".into());
    }
    a
}

/// When in the period member `i` puts (a fraction of it): `i / n`, or 0
/// for every member when `spec.aligned`. Members `i` of a knowmesh and a
/// raw fleet get the same.
pub fn member_phase(spec: &Spec, i: usize) -> f64 {
    if spec.aligned {
        0.0
    } else {
        i as f64 / spec.n.max(1) as f64
    }
}

/// The zenoh flags of fleet member `i`.
fn member_zenoh(
    fleet_setup: &Setup,
    spec: &Spec,
    i: usize,
    ports: &[u16],
    routers: Option<&Routers>,
) -> mesh::ZenohArgs {
    match (spec.shape, routers) {
        (Shape::Routed(_), Some(r)) => mesh::ZenohArgs {
            mode: Some("client".into()),
            connect: vec![r.endpoint(routers::site_of(i, r.count()))],
            no_multicast_scouting: true,
            namespace: Some(fleet_setup.namespace.clone()),
            // As deploy/routed.json5: wait for the router, redialling (a
            // router takes at most 100 handshakes at once, zenoh's
            // `accept_pending`, and hundreds of clients start together).
            cfg: [CLIENT_WAITS_FOR_ROUTER.to_string(), HLC_STAMPS.to_string()]
                .into_iter()
                .chain(spec.variant.cfg.iter().cloned())
                .collect(),
            ..Default::default()
        },
        _ => {
            let seed = if i == 0 { ports[1] } else { ports[0] };
            let cfg: Vec<String> = std::iter::once(HLC_STAMPS.to_string())
                .chain(spec.variant.cfg.iter().cloned())
                .collect();
            zenoh_args(fleet_setup, Some(ports[i]), &[seed], &cfg)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scale::{tuned, Variant};

    fn spec(variant: &Variant, kind: Kind, n: usize, aligned: bool) -> Spec<'_> {
        Spec {
            variant,
            shape: Shape::Routed(1),
            kind,
            n,
            seconds: 10,
            rate: 2.0,
            settle: 0.0,
            aligned,
            zenohd: None,
        }
    }

    /// The value of `flag` in `args`.
    fn flag(args: &[String], flag: &str) -> String {
        let at = args.iter().position(|a| a == flag).expect(flag);
        args[at + 1].clone()
    }

    #[test]
    fn members_put_spread_over_the_period_and_each_fleet_alike_unless_aligned() {
        let v = tuned();
        let tmp = crate::tempfile_dir("phase-test").unwrap();
        for kind in [Kind::Km, Kind::Raw, Kind::RawDrop] {
            let s = spec(&v, kind, 4, false);
            let phases: Vec<String> = (0..4)
                .map(|i| flag(&member_args(&s, i, 0, &tmp, 90), "--phase"))
                .collect();
            assert_eq!(phases, ["0", "0.25", "0.5", "0.75"], "{kind:?}");
            assert_eq!(flag(&member_args(&s, 3, 0, &tmp, 90), "--id"), "a3");
            let aligned = spec(&v, kind, 4, true);
            for i in 0..4 {
                assert_eq!(member_phase(&aligned, i), 0.0, "{kind:?} member {i}");
            }
        }
    }
}
