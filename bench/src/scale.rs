//! Scale: N real agent processes on this one machine (`bench-peer scale`:
//! an [`knowmesh_agent::node::AgentNode`] with a durable store, recording two
//! observations a second on map1 edges), connected as `knowmesh launch`
//! connects them (every agent to a seed, gossip for the rest). Per fleet:
//! the fraction of observations in every other agent's store, propagation
//! (put to arrival in each peer process), CPU (`/proc/<pid>/stat`) and RSS
//! (`/proc/<pid>/status`) per agent, split into anonymous memory (the agent's
//! own) and file pages (the binary's, shared by all agents), with PSS
//! (`/proc/<pid>/smaps_rollup`: shared pages divided among their processes).

use std::time::{Duration, Instant};

use anyhow::{Context, Result};

use crate::stats::{self, fmt_us, json_line, summarize};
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

pub fn run(setup: &Setup, args: &BenchArgs) -> Result<()> {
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
    for v in &variants {
        println!(
            "variant {:?}: cfg [{}], ZENOH_RUNTIME {}",
            v.name,
            v.cfg.join(" "),
            v.runtime
                .as_deref()
                .unwrap_or(mesh::config::AGENT_ZENOH_RUNTIME)
        );
    }
    println!("{seconds} s of 2 observations per second per agent, map1, durable stores, full mesh on loopback");
    println!(
        "{:<16} {:>4} {:>10} {:>10} {:>10} {:>9} {:>9} {:>9} {:>9} {:>8} {:>8}",
        "variant",
        "N",
        "delivered",
        "prop p50",
        "prop p99",
        "cpu/agt",
        "cpu max",
        "machine",
        "RSS/agt",
        "RSS max",
        "threads"
    );
    for &n in &counts {
        for v in &variants {
            match measure(setup, v, n, seconds) {
                Ok(r) => {
                    println!(
                        "{:<16} {n:>4} {:>9.3}% {:>10} {:>10} {:>8.1}% {:>8.1}% {:>8.1}% {:>6.1} MB {:>5.1} MB {:>8.0}",
                        v.name,
                        r.delivered * 100.0,
                        fmt_us(r.prop.p50),
                        fmt_us(r.prop.p99),
                        r.cpu_mean,
                        r.cpu_max,
                        r.cpu_machine,
                        r.rss_mean_mb,
                        r.rss_max_mb,
                        r.threads_mean
                    );
                    json_line(
                        setup,
                        "scale",
                        &serde_json::json!({ "variant": v.name, "agents": n, "seconds": seconds, "delivered": r.delivered,
                            "prop_p50_us": r.prop.p50, "prop_p99_us": r.prop.p99, "cpu_mean_pct": r.cpu_mean,
                            "cpu_max_pct": r.cpu_max, "cpu_machine_pct": r.cpu_machine, "rss_mean_mb": r.rss_mean_mb,
                            "rss_max_mb": r.rss_max_mb, "anon_mean_mb": r.anon_mean_mb, "anon_max_mb": r.anon_max_mb, "anon_max_id": r.anon_max_id,
                            "heap_in_use_mb": r.heap_in_use_mb, "heap_free_mb": r.heap_free_mb,
                            "file_mean_mb": r.file_mean_mb, "pss_mean_mb": r.pss_mean_mb, "threads": r.threads_mean, "ready_s": r.ready_s,
                            "min_peers": r.min_peers, "made": r.made, "record_p99_us": r.record_p99_us }),
                    );
                    println!(
                        "{:<16} {:>4}   ready after {:.1} s (fewest peers seen {}), {} made, record p99 {}",
                        "", "", r.ready_s, r.min_peers, r.made, fmt_us(r.record_p99_us)
                    );
                    println!(
                        "{:<16} {:>4}   RSS = anon {:.1} MB (max {:.1}, {}) + file {:.1} MB (the binary's pages, shared by all agents); PSS {:.1} MB",
                        "", "", r.anon_mean_mb, r.anon_max_mb, r.anon_max_id, r.file_mean_mb, r.pss_mean_mb
                    );
                    println!(
                        "{:<16} {:>4}   malloc heap: {:.1} MB in use + {:.1} MB free (kept by malloc); {}: {:.1} + {:.1} MB",
                        "", "", r.heap_in_use_mb, r.heap_free_mb, r.anon_max_id, r.largest_heap_mb.0, r.largest_heap_mb.1
                    );
                }
                Err(e) => println!("{:<16} {n:>4} FAILED: {e:#}", v.name),
            }
        }
    }
    println!("(targets: 100 % delivered, RSS <= 30 MB per agent; cpu/agt is % of one core, machine is % of all cores)");
    Ok(())
}

struct Measured {
    delivered: f64,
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
}

fn measure(setup: &Setup, v: &Variant, n: usize, seconds: u64) -> Result<Measured> {
    let tmp = tempfile_dir(&format!("scale{n}"))?;
    let ports = crate::listen_ports(n)?;
    let epoch = unix_now_ns().saturating_sub(3600 * 1_000_000_000);
    // A namespace per fleet: the previous fleet's stragglers cannot interfere.
    let fleet_setup = Setup {
        namespace: format!("{}/scale{n}-{}", setup.namespace, v.name.replace(' ', "_")),
        ..setup.clone()
    };
    let env: Vec<(String, String)> = v
        .runtime
        .iter()
        .map(|r| ("ZENOH_RUNTIME".to_string(), r.clone()))
        .collect();
    let mut children = Children::new();
    let t_start = Instant::now();
    for i in 0..n {
        let id = format!("a{i}");
        let seed = if i == 0 { ports[1] } else { ports[0] };
        let a = vec![
            "scale".to_string(),
            "--id".into(),
            id.clone(),
            "--epoch".into(),
            epoch.to_string(),
            "--data-dir".into(),
            tmp.0.join(&id).display().to_string(),
            "--peers".into(),
            (n - 1).to_string(),
            "--seconds".into(),
            seconds.to_string(),
        ];
        children.spawn(
            &fleet_setup,
            &id,
            &zenoh_args(&fleet_setup, Some(ports[i]), &[seed], &v.cfg),
            &a,
            &env,
        )?;
    }
    let ready = children
        .wait_all("ready", Duration::from_secs(150))
        .context("agents starting")?;
    let ready_s = t_start.elapsed().as_secs_f64();
    let min_peers = ready
        .iter()
        .filter_map(|r| r["peers"].as_u64())
        .min()
        .unwrap_or(0);
    let pids = children.pids();
    let cpu0: Vec<f64> = pids
        .iter()
        .map(|&p| stats::cpu_seconds(p).unwrap_or(0.0))
        .collect();
    let t0 = Instant::now();
    for i in 0..n {
        children.send(i, "go")?;
    }
    let produced = children
        .wait_all("produced", Duration::from_secs(seconds + 120))
        .context("agents producing")?;
    let wall = t0.elapsed().as_secs_f64();
    let cpu1: Vec<f64> = pids
        .iter()
        .map(|&p| stats::cpu_seconds(p).unwrap_or(0.0))
        .collect();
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
    let reports = children
        .wait_all("report", Duration::from_secs(60))
        .context("agents reporting")?;
    children.stop(Duration::from_secs(5));

    let made: Vec<u64> = reports
        .iter()
        .map(|r| r["made"].as_u64().unwrap_or(0))
        .collect();
    let ids: Vec<String> = reports
        .iter()
        .map(|r| r["id"].as_str().unwrap_or("").to_string())
        .collect();
    let (mut want, mut got) = (0u64, 0u64);
    let mut lat = Vec::new();
    for r in &reports {
        let me = r["id"].as_str().unwrap_or("");
        for (j, other) in ids.iter().enumerate() {
            if other == me {
                continue;
            }
            want += made[j];
            got += r["per_robot"][other].as_u64().unwrap_or(0).min(made[j]);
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
    let cpu: Vec<f64> = cpu0
        .iter()
        .zip(&cpu1)
        .map(|(a, b)| (b - a) / wall * 100.0)
        .collect();
    let ncpu = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1) as f64;
    let record_p99_us = reports
        .iter()
        .filter_map(|r| r["record_p99_us"].as_f64())
        .fold(0.0, f64::max);
    Ok(Measured {
        delivered: if want == 0 {
            0.0
        } else {
            got as f64 / want as f64
        },
        prop: summarize(&mut lat),
        cpu_mean: cpu.iter().sum::<f64>() / n as f64,
        cpu_max: cpu.iter().cloned().fold(0.0, f64::max),
        cpu_machine: cpu.iter().sum::<f64>() / ncpu,
        rss_mean_mb: rss.iter().sum::<f64>() / n as f64,
        rss_max_mb: rss.iter().cloned().fold(0.0, f64::max),
        anon_mean_mb: anon.iter().sum::<f64>() / n as f64,
        anon_max_mb: anon.iter().cloned().fold(0.0, f64::max),
        anon_max_id: format!("a{largest}"),
        heap_in_use_mb: heap("heap_in_use").iter().sum::<f64>() / n as f64,
        heap_free_mb: heap("heap_free").iter().sum::<f64>() / n as f64,
        largest_heap_mb: (heap("heap_in_use")[largest], heap("heap_free")[largest]),
        file_mean_mb: file.iter().sum::<f64>() / n as f64,
        pss_mean_mb: pss.iter().sum::<f64>() / n as f64,
        threads_mean: threads.iter().sum::<f64>() / n as f64,
        ready_s,
        min_peers,
        made: made.iter().sum(),
        record_p99_us,
    })
}
