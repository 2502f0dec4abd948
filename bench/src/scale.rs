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
//! (`bench-peer raw-scale`: plain put/sub at the same rate, payloads of an
//! observation's size, on the same keys), and with `--scale-overhead` the
//! knowmesh fleet without the bench's own timing subscriber (what measuring
//! costs each agent).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::str::FromStr;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};

use crate::stats::{self, fmt_us, json_line, ratio, summarize};
use crate::{tempfile_dir, zenoh_args, BenchArgs, Children, Setup};
use knowmesh_agent::clock::unix_now_ns;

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
    /// A knowmesh agent node with the bench's timing subscriber.
    Km,
    /// The same, without the timing subscriber: what measuring costs.
    KmUntimed,
    /// Raw zenoh: put/sub at the same rate, no knowmesh.
    Raw,
}

impl Kind {
    fn name(self) -> &'static str {
        match self {
            Kind::Km => "km",
            Kind::KmUntimed => "km untimed",
            Kind::Raw => "raw",
        }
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
    raw: bool,
    overhead: bool,
    mesh_max: usize,
    variants: Vec<Variant>,
    zenohd: Option<PathBuf>,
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
        Some(find_zenohd()?)
    } else {
        None
    };
    Ok(Plan {
        counts,
        shapes,
        seconds,
        rate,
        settle,
        raw: !args.scale_no_raw,
        overhead: args.scale_overhead,
        mesh_max: args.scale_mesh_max.unwrap_or(DEFAULT_MESH_MAX),
        variants,
        zenohd,
    })
}

/// zenoh's router: `$KNOWMESH_ZENOHD`, else the first `zenohd` on `PATH`.
pub fn find_zenohd() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("KNOWMESH_ZENOHD") {
        let p = PathBuf::from(p);
        if !p.is_file() {
            bail!("KNOWMESH_ZENOHD={}: no such file", p.display());
        }
        return Ok(p);
    }
    std::env::var_os("PATH")
        .and_then(|paths| {
            std::env::split_paths(&paths)
                .map(|d| d.join("zenohd"))
                .find(|p| p.is_file())
        })
        .context(
            "--topology routed needs zenoh's router, zenohd, on PATH or in $KNOWMESH_ZENOHD: \
             cargo install --locked zenohd --version 1.10.2",
        )
}

/// `zenohd --version`, for the header.
fn zenohd_version(zenohd: &Path) -> String {
    Command::new(zenohd)
        .arg("--version")
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_string())
        .unwrap_or_else(|e| format!("unknown ({e})"))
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
        "{} s of {} observations per second per agent (after {} s of settling), map1, durable stores; fleets: {}",
        plan.seconds,
        plan.rate,
        plan.settle,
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
            z.display(),
            zenohd_version(z)
        );
    }
    println!(
        "baselines: raw zenoh fleet of the same N and topology{}",
        if plan.overhead {
            "; km untimed: knowmesh without the bench's timing subscriber"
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
    let mut kinds = vec![Kind::Km];
    if plan.raw && v.name != "zenoh defaults" {
        kinds.push(Kind::Raw);
    }
    if plan.overhead && v.name != "zenoh defaults" {
        kinds.push(Kind::KmUntimed);
    }
    let mut results: Vec<(Kind, Measured)> = Vec::new();
    for kind in kinds {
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
            zenohd: plan.zenohd.as_deref(),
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
    let km = results.iter().find(|(k, _)| *k == Kind::Km).map(|(_, r)| r);
    if let (Some(km), Some(raw)) = (
        km,
        results
            .iter()
            .find(|(k, _)| *k == Kind::Raw)
            .map(|(_, r)| r),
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
        println!(
            "{:<16} {:<9} {n:>4}   km/raw: prop p50 {:.2}x, p99 {:.2}x, cpu/agt {:.2}x, RSS/agt {:.2}x, anon/agt {:.2}x{routers}",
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
                "prop_p50": ratio(km.prop.p50, raw.prop.p50), "prop_p99": ratio(km.prop.p99, raw.prop.p99),
                "cpu_mean": ratio(km.cpu_mean, raw.cpu_mean), "rss_mean": ratio(km.rss_mean_mb, raw.rss_mean_mb),
                "anon_mean": ratio(km.anon_mean_mb, raw.anon_mean_mb),
                "router_cpu": ratio(km.router_cpu, raw.router_cpu), "router_rss": ratio(km.router_rss_mb, raw.router_rss_mb) }),
        );
    }
    if let (Some(km), Some(untimed)) = (
        km,
        results
            .iter()
            .find(|(k, _)| *k == Kind::KmUntimed)
            .map(|(_, r)| r),
    ) {
        println!(
            "{:<16} {:<9} {n:>4}   the bench's timing subscriber costs each agent {:+.2} % of a core ({:.2}x) and {:+.2} MB anonymous ({:+.2} MB RSS); delivered {:.3} % without it",
            "",
            shape.name(),
            km.cpu_mean - untimed.cpu_mean,
            ratio(km.cpu_mean, untimed.cpu_mean),
            km.anon_mean_mb - untimed.anon_mean_mb,
            km.rss_mean_mb - untimed.rss_mean_mb,
            untimed.delivered * 100.0,
        );
    }
}

fn print_row(label: &str, shape: Shape, n: usize, r: &Measured) {
    let (router_cpu, router_rss) = if r.routers == 0 {
        ("-".to_string(), "-".to_string())
    } else {
        (
            format!("{:.1}%", r.router_cpu),
            format!("{:.1} MB", r.router_rss_mb),
        )
    };
    let prop = |us: f64| {
        if r.prop.n == 0 {
            "-".to_string()
        } else {
            fmt_us(us)
        }
    };
    println!(
        "{label:<16} {:<9} {n:>4} {:>9.3}% {:>10} {:>10} {:>7.1}% {:>7.1}% {:>7.1}% {:>5.1} MB {:>5.1} MB {:>5.1} MB {:>9} {:>9}",
        shape.name(),
        r.delivered * 100.0,
        prop(r.prop.p50),
        prop(r.prop.p99),
        r.cpu_mean,
        r.cpu_max,
        r.cpu_machine,
        r.rss_mean_mb,
        r.anon_mean_mb,
        r.rss_max_mb,
        router_cpu,
        router_rss,
    );
}

fn print_details(kind: Kind, r: &Measured) {
    let pad = format!("{:<16} {:<9} {:>4}  ", "", "", "");
    println!(
        "{pad} ready after {:.1} s (fewest {} seen {}), {} made, {} p99 {}, host busy {:.0} % (all processes, others' too)",
        r.ready_s,
        if r.routers == 0 { "peers" } else { "members" },
        r.min_peers,
        r.made,
        if kind == Kind::Raw { "put" } else { "record" },
        fmt_us(r.record_p99_us),
        r.host_busy_pct
    );
    println!(
        "{pad} RSS = anon {:.1} MB (max {:.1}, {}) + file {:.1} MB (the binary's pages, shared by all); PSS {:.1} MB; threads {:.0}",
        r.anon_mean_mb, r.anon_max_mb, r.anon_max_id, r.file_mean_mb, r.pss_mean_mb, r.threads_mean
    );
    println!(
        "{pad} malloc heap: {:.1} MB in use + {:.1} MB free (kept by malloc); {}: {:.1} + {:.1} MB",
        r.heap_in_use_mb, r.heap_free_mb, r.anon_max_id, r.largest_heap_mb.0, r.largest_heap_mb.1
    );
    if kind != Kind::Raw {
        println!(
            "{pad} per agent: {:.1} fetches before go (start-up catch-ups); during production {:.1} fetches sent, {:.1} queries served, peers' observations stored {:.0} by push + {:.0} by fetch",
            r.fetches_start, r.fetches_prod, r.served_prod, r.received_prod, r.fetched_prod
        );
        println!(
            "{pad} after production, one catch-up fetch each (as before a plan): {:.3} % delivered, {:.1} observations brought per agent",
            r.delivered_repaired * 100.0,
            r.repaired
        );
    }
    if r.routers > 0 {
        println!(
            "{pad} presence: each member saw {:.1} joins and {:.1} leaves (of {} others)",
            r.joins, r.leaves, r.min_peers
        );
        println!(
            "{pad} routers: {} x zenohd, cpu {} % of a core (busiest {:.1} %), {:.2} µs per delivered push; RSS {:.1} MB = anon {:.1} + file {:.1} MB",
            r.routers,
            r.router_cpu_each
                .iter()
                .map(|c| format!("{c:.1}"))
                .collect::<Vec<_>>()
                .join(" + "),
            r.router_cpu_each.iter().cloned().fold(0.0, f64::max),
            r.router_us_per_delivery,
            r.router_rss_mb,
            r.router_anon_mb,
            r.router_file_mb
        );
    }
}

/// One fleet to measure.
struct Spec<'a> {
    variant: &'a Variant,
    shape: Shape,
    kind: Kind,
    n: usize,
    seconds: u64,
    rate: f64,
    /// Seconds between every member being ready and "go".
    settle: f64,
    zenohd: Option<&'a Path>,
}

struct Measured {
    delivered: f64,
    /// knowmesh only: delivered once each agent has made one catch-up fetch
    /// after production (what it holds when it next plans).
    delivered_repaired: f64,
    /// Observations that fetch brought, mean per agent.
    repaired: f64,
    prop: stats::Summary,
    cpu_mean: f64,
    cpu_max: f64,
    cpu_machine: f64,
    rss_mean_mb: f64,
    rss_max_mb: f64,
    anon_mean_mb: f64,
    anon_max_mb: f64,
    /// The agent with the most anonymous memory.
    anon_max_id: String,
    /// malloc's heap: bytes in use and free but kept, mean per agent.
    heap_in_use_mb: f64,
    heap_free_mb: f64,
    /// The same for the agent with the most anonymous memory.
    largest_heap_mb: (f64, f64),
    file_mean_mb: f64,
    pss_mean_mb: f64,
    threads_mean: f64,
    ready_s: f64,
    min_peers: u64,
    made: u64,
    record_p99_us: f64,
    /// Busy share of every CPU of the host over the production window
    /// (/proc/stat: every process, the bench's and anyone else's).
    host_busy_pct: f64,
    routers: usize,
    /// All routers together, % of one core.
    router_cpu: f64,
    router_cpu_each: Vec<f64>,
    /// Router CPU time per push delivered to an agent.
    router_us_per_delivery: f64,
    router_rss_mb: f64,
    router_anon_mb: f64,
    router_file_mb: f64,
    /// knowmesh only, mean per agent: fetches sent and queries served before
    /// "go" (start-up catch-ups) and during production.
    fetches_start: f64,
    fetches_prod: f64,
    served_prod: f64,
    /// Peers' observations stored during production, by push and by fetch.
    received_prod: f64,
    fetched_prod: f64,
    /// Routed: joins and leaves each member saw (mean); joins above N - 1
    /// and any leave mean that presence flapped.
    joins: f64,
    leaves: f64,
}

impl Measured {
    fn json(&self, label: &str, spec: &Spec) -> serde_json::Value {
        let mut v = serde_json::json!({ "fleet": label, "variant": spec.variant.name,
            "topology": spec.shape.name(), "agents": spec.n, "seconds": spec.seconds,
            "rate": spec.rate, "settle_s": spec.settle, "delivered": self.delivered,
            "delivered_repaired": self.delivered_repaired, "repaired": self.repaired,
            "prop_p50_us": self.prop.p50, "prop_p99_us": self.prop.p99,
            "cpu_mean_pct": self.cpu_mean, "cpu_max_pct": self.cpu_max,
            "cpu_machine_pct": self.cpu_machine, "host_busy_pct": self.host_busy_pct,
            "rss_mean_mb": self.rss_mean_mb, "rss_max_mb": self.rss_max_mb,
            "anon_mean_mb": self.anon_mean_mb, "anon_max_mb": self.anon_max_mb,
            "anon_max_id": self.anon_max_id, "file_mean_mb": self.file_mean_mb,
            "pss_mean_mb": self.pss_mean_mb, "heap_in_use_mb": self.heap_in_use_mb,
            "heap_free_mb": self.heap_free_mb, "threads": self.threads_mean });
        let more = serde_json::json!({ "ready_s": self.ready_s, "min_peers": self.min_peers,
            "made": self.made, "record_p99_us": self.record_p99_us, "routers": self.routers,
            "router_cpu_pct": self.router_cpu, "router_cpu_each_pct": self.router_cpu_each,
            "router_us_per_delivery": self.router_us_per_delivery,
            "router_rss_mb": self.router_rss_mb, "router_anon_mb": self.router_anon_mb,
            "router_file_mb": self.router_file_mb, "fetches_start": self.fetches_start,
            "fetches_prod": self.fetches_prod, "served_prod": self.served_prod,
            "received_prod": self.received_prod, "fetched_prod": self.fetched_prod,
            "joins": self.joins, "leaves": self.leaves });
        if let (Some(o), serde_json::Value::Object(m)) = (v.as_object_mut(), more) {
            o.extend(m);
        }
        v
    }
}

/// The zenohd routers of one fleet, in a chain; killed on drop.
struct Routers {
    ports: Vec<u16>,
    procs: Vec<Child>,
}

impl Routers {
    fn start(zenohd: &Path, count: usize) -> Result<Routers> {
        let ports = crate::listen_ports(count)?;
        let mut routers = Routers {
            ports: ports.clone(),
            procs: Vec::new(),
        };
        for (k, port) in ports.iter().enumerate() {
            let mut cmd = Command::new(zenohd);
            cmd.args(["-l", &format!("tcp/127.0.0.1:{port}")])
                .arg("--no-multicast-scouting");
            if k > 0 {
                cmd.args(["-e", &format!("tcp/127.0.0.1:{}", ports[k - 1])]);
            }
            if std::env::var_os("RUST_LOG").is_none() {
                cmd.env("RUST_LOG", "error");
            }
            cmd.stdin(Stdio::null())
                .stdout(Stdio::null())
                .stderr(Stdio::inherit());
            routers.procs.push(
                cmd.spawn()
                    .with_context(|| format!("cannot start {}", zenohd.display()))?,
            );
            let deadline = Instant::now() + Duration::from_secs(20);
            let addr = std::net::SocketAddr::from(([127, 0, 0, 1], *port));
            while std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_err() {
                if let Some(status) = routers.procs[k].try_wait()? {
                    bail!("zenohd on port {port} exited at start: {status}");
                }
                if Instant::now() > deadline {
                    bail!("zenohd does not listen on port {port} after 20 s");
                }
                std::thread::sleep(Duration::from_millis(50));
            }
        }
        Ok(routers)
    }

    fn pids(&self) -> Vec<u32> {
        self.procs.iter().map(|c| c.id()).collect()
    }
}

impl Drop for Routers {
    fn drop(&mut self) {
        for c in &mut self.procs {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// Busy and total jiffies of all CPUs (`/proc/stat`'s first line).
fn host_jiffies() -> Option<(u64, u64)> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let line = stat.lines().next()?;
    let v: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    // user nice system idle iowait irq softirq steal ...
    let total: u64 = v.iter().take(8).sum();
    let idle = v.get(3)? + v.get(4).copied().unwrap_or(0);
    Some((total - idle, total))
}

/// Propagation is timed by each push's zenoh timestamp (one host, one
/// clock), so the bench's fleets, raw and knowmesh alike, stamp with an HLC,
/// which deployed agents do not (`mesh::config`).
const HLC_STAMPS: &str = "timestamping/enabled:{router:true,peer:true,client:true}";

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
            connect: vec![format!("tcp/127.0.0.1:{}", r.ports[i % r.ports.len()])],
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

fn measure(setup: &Setup, spec: &Spec) -> Result<Measured> {
    let n = spec.n;
    if !(2..=MAX_AGENTS).contains(&n) {
        bail!("{n} agents: must be between 2 and {MAX_AGENTS}");
    }
    let tmp = tempfile_dir(&format!("scale{n}"))?;
    let routed = matches!(spec.shape, Shape::Routed(_));
    let routers = match spec.shape {
        Shape::Routed(r) => Some(Routers::start(
            spec.zenohd.context("no zenohd for a routed fleet")?,
            r,
        )?),
        Shape::Mesh => None,
    };
    let ports = if routed {
        Vec::new()
    } else {
        crate::listen_ports(n)?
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
    let t_start = Instant::now();
    for i in 0..n {
        let id = format!("a{i}");
        let mut a = match spec.kind {
            Kind::Raw => vec!["raw-scale".to_string(), "--id".into(), id.clone()],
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
            (n - 1).to_string(),
            "--seconds".into(),
            spec.seconds.to_string(),
            "--rate".into(),
            spec.rate.to_string(),
            "--ready-timeout".into(),
            ready_timeout.to_string(),
        ]);
        if routed {
            a.push("--routed".into());
        }
        if spec.kind == Kind::KmUntimed {
            a.push("--untimed".into());
        }
        let zenoh = member_zenoh(&fleet_setup, spec, i, &ports, routers.as_ref());
        children.spawn(&fleet_setup, &id, &zenoh, &a, &env)?;
    }
    let ready = children
        .wait_all("ready", Duration::from_secs(ready_timeout + 60))
        .context("fleet starting")?;
    let ready_s = t_start.elapsed().as_secs_f64();
    let min_peers = ready
        .iter()
        .filter_map(|r| r["peers"].as_u64())
        .min()
        .unwrap_or(0);
    let pids = children.pids();
    let router_pids = routers.as_ref().map(Routers::pids).unwrap_or_default();
    let cpu_of = |pids: &[u32]| -> Vec<f64> {
        pids.iter()
            .map(|&p| stats::cpu_seconds(p).unwrap_or(0.0))
            .collect()
    };
    // Let start-up settle (catch-ups after every join) if asked.
    std::thread::sleep(Duration::from_secs_f64(spec.settle));
    let (cpu0, rcpu0, host0) = (cpu_of(&pids), cpu_of(&router_pids), host_jiffies());
    let t0 = Instant::now();
    for i in 0..n {
        children.send(i, "go")?;
    }
    let produced = children
        .wait_all("produced", Duration::from_secs(spec.seconds + 120))
        .context("fleet producing")?;
    let wall = t0.elapsed().as_secs_f64();
    let (cpu1, rcpu1, host1) = (cpu_of(&pids), cpu_of(&router_pids), host_jiffies());
    let mb = |p: u32, field: &str| stats::status_kb(p, field).unwrap_or(0) as f64 / 1024.0;
    let rss: Vec<f64> = pids.iter().map(|&p| mb(p, "VmRSS")).collect();
    // RSS = anonymous (the agent's own heap and stacks) + file (pages of the
    // binary and libraries, shared by every agent), + shmem.
    let anon: Vec<f64> = pids.iter().map(|&p| mb(p, "RssAnon")).collect();
    let file: Vec<f64> = pids.iter().map(|&p| mb(p, "RssFile")).collect();
    // Proportional: each shared page divided among the processes mapping it.
    let pss: Vec<f64> = pids
        .iter()
        .map(|&p| stats::smaps_kb(p, "Pss").unwrap_or(0) as f64 / 1024.0)
        .collect();
    let threads: Vec<f64> = pids
        .iter()
        .map(|&p| stats::threads(p).unwrap_or(0) as f64)
        .collect();
    let router_mem = |field: &str| router_pids.iter().map(|&p| mb(p, field)).sum::<f64>();
    let (router_rss_mb, router_anon_mb, router_file_mb) = (
        router_mem("VmRSS"),
        router_mem("RssAnon"),
        router_mem("RssFile"),
    );
    let reports = children
        .wait_all("report", Duration::from_secs(60 + n as u64 / 4))
        .context("fleet reporting")?;
    children.stop(Duration::from_secs(5));
    drop(routers);

    let made: Vec<u64> = reports
        .iter()
        .map(|r| r["made"].as_u64().unwrap_or(0))
        .collect();
    let ids: Vec<String> = reports
        .iter()
        .map(|r| r["id"].as_str().unwrap_or("").to_string())
        .collect();
    let (mut want, mut got, mut got_repaired) = (0u64, 0u64, 0u64);
    let mut lat = Vec::new();
    for r in &reports {
        let me = r["id"].as_str().unwrap_or("");
        for (j, other) in ids.iter().enumerate() {
            if other == me {
                continue;
            }
            want += made[j];
            let held = |k: &str| r[k][other].as_u64().unwrap_or(0).min(made[j]);
            got += held("per_robot");
            got_repaired += held("per_robot_repaired");
        }
        if let Some(a) = r["latency_us"].as_array() {
            lat.extend(a.iter().filter_map(|x| x.as_f64()));
        }
    }
    let largest = anon
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map_or(0, |(i, _)| i);
    // The allocator's own account, taken as each agent finished producing.
    let heap = |field: &str| -> Vec<f64> {
        produced
            .iter()
            .map(|p| p[field].as_f64().unwrap_or(0.0) / (1024.0 * 1024.0))
            .collect()
    };
    let pct = |a: &[f64], b: &[f64]| -> Vec<f64> {
        a.iter()
            .zip(b)
            .map(|(a, b)| (b - a) / wall * 100.0)
            .collect()
    };
    let cpu = pct(&cpu0, &cpu1);
    let router_cpu_each = pct(&rcpu0, &rcpu1);
    let router_cpu: f64 = router_cpu_each.iter().sum();
    let ncpu = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1) as f64;
    let record_p99_us = reports
        .iter()
        .filter_map(|r| r["record_p99_us"].as_f64())
        .fold(0.0, f64::max);
    let host_busy_pct = match (host0, host1) {
        (Some((b0, t0)), Some((b1, t1))) if t1 > t0 => (b1 - b0) as f64 / (t1 - t0) as f64 * 100.0,
        _ => f64::NAN,
    };
    let router_s: f64 = rcpu0.iter().zip(&rcpu1).map(|(a, b)| b - a).sum();
    let sum = |v: &[f64]| v.iter().sum::<f64>();
    // knowmesh's own counters (absent from raw reports: zeros).
    let mean_of =
        |f: &dyn Fn(&serde_json::Value) -> f64| reports.iter().map(f).sum::<f64>() / n as f64;
    let num = |r: &serde_json::Value, k: &str| r[k].as_f64().unwrap_or(0.0);
    let share = |got: u64| {
        if want == 0 {
            0.0
        } else {
            got as f64 / want as f64
        }
    };
    let fetches_start = mean_of(&|r| num(r, "fetches_before"));
    let fetches_prod = mean_of(&|r| num(r, "fetches") - num(r, "fetches_before"));
    let served_prod = mean_of(&|r| num(r, "queries_served") - num(r, "queries_served_before"));
    let received_prod = mean_of(&|r| num(r, "received") - num(r, "received_before"));
    let fetched_prod = mean_of(&|r| num(r, "fetched") - num(r, "fetched_before"));
    let joins = mean_of(&|r| num(r, "joins"));
    let leaves = mean_of(&|r| num(r, "leaves"));
    Ok(Measured {
        delivered: share(got),
        delivered_repaired: share(got_repaired),
        repaired: mean_of(&|r| num(r, "repaired")),
        prop: summarize(&mut lat),
        cpu_mean: sum(&cpu) / n as f64,
        cpu_max: cpu.iter().cloned().fold(0.0, f64::max),
        cpu_machine: (sum(&cpu) + router_cpu) / ncpu,
        rss_mean_mb: sum(&rss) / n as f64,
        rss_max_mb: rss.iter().cloned().fold(0.0, f64::max),
        anon_mean_mb: sum(&anon) / n as f64,
        anon_max_mb: anon.iter().cloned().fold(0.0, f64::max),
        anon_max_id: format!("a{largest}"),
        heap_in_use_mb: sum(&heap("heap_in_use")) / n as f64,
        heap_free_mb: sum(&heap("heap_free")) / n as f64,
        largest_heap_mb: (heap("heap_in_use")[largest], heap("heap_free")[largest]),
        file_mean_mb: sum(&file) / n as f64,
        pss_mean_mb: sum(&pss) / n as f64,
        threads_mean: sum(&threads) / n as f64,
        ready_s,
        min_peers,
        made: made.iter().sum(),
        record_p99_us,
        host_busy_pct,
        routers: router_pids.len(),
        router_cpu,
        router_cpu_each,
        router_us_per_delivery: if got == 0 {
            0.0
        } else {
            router_s * 1e6 / got as f64
        },
        router_rss_mb,
        router_anon_mb,
        router_file_mb,
        fetches_start,
        fetches_prod,
        served_prod,
        received_prod,
        fetched_prod,
        joins,
        leaves,
    })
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

    #[test]
    fn host_jiffies_are_read() {
        let (busy, total) = host_jiffies().unwrap();
        assert!(total > 0 && busy <= total);
    }
}
