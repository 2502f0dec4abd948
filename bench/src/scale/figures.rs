//! One fleet's figures: computed from what was sampled and reported
//! ([`Measured::new`]), printed as a table row with its details, and as
//! one JSON line.

use super::sample::{CpuUse, Memory};
use super::tally::Tally;
use super::{Kind, Shape, Spec};
use crate::reports::Produced;
use crate::stats::{self, fmt_us, summarize};

/// How a fleet started: seconds until every member was ready, and the
/// fewest others a member saw then.
pub struct Start {
    pub ready_s: f64,
    pub min_peers: u64,
}

/// One fleet's figures, per member (mean, max) and for the whole fleet.
pub struct Measured {
    pub delivered: f64,
    /// knowmesh only: delivered once each agent has made one catch-up fetch
    /// after production (what it holds when it next plans).
    pub delivered_repaired: f64,
    /// Observations that fetch brought, mean per agent.
    pub repaired: f64,
    pub prop: stats::Summary,
    pub cpu_mean: f64,
    pub cpu_max: f64,
    pub cpu_machine: f64,
    pub rss_mean_mb: f64,
    pub rss_max_mb: f64,
    pub anon_mean_mb: f64,
    pub anon_max_mb: f64,
    /// The agent with the most anonymous memory.
    pub anon_max_id: String,
    /// malloc's heap: bytes in use and free but kept, mean per agent.
    pub heap_in_use_mb: f64,
    pub heap_free_mb: f64,
    /// The same for the agent with the most anonymous memory.
    pub largest_heap_mb: (f64, f64),
    pub file_mean_mb: f64,
    pub pss_mean_mb: f64,
    pub threads_mean: f64,
    pub ready_s: f64,
    pub min_peers: u64,
    pub made: u64,
    pub record_p99_us: f64,
    /// Busy share of every CPU of the host over the production window
    /// (/proc/stat: every process, the bench's and anyone else's).
    pub host_busy_pct: f64,
    pub routers: usize,
    /// All routers together, % of one core.
    pub router_cpu: f64,
    pub router_cpu_each: Vec<f64>,
    /// Router CPU time per push delivered to an agent.
    pub router_us_per_delivery: f64,
    pub router_rss_mb: f64,
    pub router_anon_mb: f64,
    pub router_file_mb: f64,
    /// knowmesh only, mean per agent: fetches sent and queries served before
    /// "go" (start-up catch-ups) and during production.
    pub fetches_start: f64,
    pub fetches_prod: f64,
    pub served_prod: f64,
    /// Peers' observations stored during production, by push and by fetch.
    pub received_prod: f64,
    pub fetched_prod: f64,
    /// Routed: joins and leaves each member saw (mean); joins above N - 1
    /// and any leave mean that presence flapped.
    pub joins: f64,
    pub leaves: f64,
}

impl Measured {
    /// The statistics of one fleet: per-member means and maxima of what
    /// /proc said (`cpu` over the production window, `memory` at its end),
    /// the members' heaps as they finished producing (`produced`, in
    /// member order), and what their reports add up to (`tally`).
    pub fn new(
        start: Start,
        cpu: &CpuUse,
        memory: &Memory,
        produced: &[Produced],
        mut tally: Tally,
        routers: usize,
    ) -> Measured {
        let n = cpu.members.len().max(1) as f64;
        let sum = |v: &[f64]| v.iter().sum::<f64>();
        let max = |v: &[f64]| v.iter().cloned().fold(0.0, f64::max);
        let largest = memory
            .anon
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(i, _)| i);
        let mib = |bytes: u64| bytes as f64 / (1024.0 * 1024.0);
        let heap_in_use: Vec<f64> = produced.iter().map(|p| mib(p.heap_in_use)).collect();
        let heap_free: Vec<f64> = produced.iter().map(|p| mib(p.heap_free)).collect();
        let router_cpu = sum(&cpu.routers);
        let ncpu = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1) as f64;
        Measured {
            delivered: tally.share(tally.got),
            delivered_repaired: tally.share(tally.got_repaired),
            repaired: tally.node.repaired,
            prop: summarize(&mut tally.latencies_us),
            cpu_mean: sum(&cpu.members) / n,
            cpu_max: max(&cpu.members),
            cpu_machine: (sum(&cpu.members) + router_cpu) / ncpu,
            rss_mean_mb: sum(&memory.rss) / n,
            rss_max_mb: max(&memory.rss),
            anon_mean_mb: sum(&memory.anon) / n,
            anon_max_mb: max(&memory.anon),
            anon_max_id: format!("a{largest}"),
            heap_in_use_mb: sum(&heap_in_use) / n,
            heap_free_mb: sum(&heap_free) / n,
            largest_heap_mb: (
                heap_in_use.get(largest).copied().unwrap_or(0.0),
                heap_free.get(largest).copied().unwrap_or(0.0),
            ),
            file_mean_mb: sum(&memory.file) / n,
            pss_mean_mb: sum(&memory.pss) / n,
            threads_mean: sum(&memory.threads) / n,
            ready_s: start.ready_s,
            min_peers: start.min_peers,
            made: tally.made,
            record_p99_us: tally.record_p99_us,
            host_busy_pct: cpu.host_busy_pct,
            routers,
            router_cpu,
            router_cpu_each: cpu.routers.clone(),
            router_us_per_delivery: if tally.got == 0 {
                0.0
            } else {
                cpu.router_seconds * 1e6 / tally.got as f64
            },
            router_rss_mb: memory.router_rss,
            router_anon_mb: memory.router_anon,
            router_file_mb: memory.router_file,
            fetches_start: tally.node.fetches_start,
            fetches_prod: tally.node.fetches_prod,
            served_prod: tally.node.served_prod,
            received_prod: tally.node.received_prod,
            fetched_prod: tally.node.fetched_prod,
            joins: tally.joins,
            leaves: tally.leaves,
        }
    }

    /// The JSON line of `--json`.
    pub fn json(&self, label: &str, spec: &Spec) -> serde_json::Value {
        let mut v = serde_json::json!({ "fleet": label, "variant": spec.variant.name,
            "topology": spec.shape.name(), "agents": spec.n, "seconds": spec.seconds,
            "rate": spec.rate, "settle_s": spec.settle, "aligned": spec.aligned, "delivered": self.delivered,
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

/// The fleet's row of the table.
pub fn print_row(label: &str, shape: Shape, n: usize, r: &Measured) {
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

/// The lines under a fleet's row.
pub fn print_details(kind: Kind, r: &Measured) {
    let pad = format!("{:<16} {:<9} {:>4}  ", "", "", "");
    println!(
        "{pad} ready after {:.1} s (fewest {} seen {}), {} made, {} p99 {}, host busy {:.0} % (all processes, others' too)",
        r.ready_s,
        if r.routers == 0 { "peers" } else { "members" },
        r.min_peers,
        r.made,
        if kind.is_raw() { "put" } else { "record" },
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
    if !kind.is_raw() {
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
