//! The routed shapes of `deploy/README.md` ("Across networks") on loopback,
//! with zenoh's real router (`zenohd`, see `common::routers`): agents as
//! clients of their site's router, agents as peers with a router for
//! discovery, routers of several sites connected to each other. Every mesh
//! behaviour through routers: pushes, fetches (`QueryTarget::All` across
//! sites, `have`), a late joiner alone in its site, presence and the monitor
//! of one site seeing the whole fleet, a secure fleet (mTLS + access
//! control) through routers, a site cut off (its router down) and healed,
//! and `knowmesh launch --topology routed`.
//!
//! Without zenohd these tests fail under `CI=true` and are skipped, loudly,
//! elsewhere.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use common::routers::{self, deploy_file, Router};
use common::*;
use serde_json::Value;

const FAST: &[&str] = &["--speedup", "400", "--map", "map1"];

fn u(v: &Value, k: &str) -> u64 {
    v[k].as_u64().unwrap_or_else(|| panic!("no {k} in {v}"))
}

fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// A fleet in sites: `Fleet` for the agents' bookkeeping, one zenohd per site.
struct Sites {
    fleet: Fleet,
    zenohd: PathBuf,
    ports: Vec<u16>,
    routers: Vec<Option<Router>>,
    /// Which routers each router connects to (to restart it the same way).
    links: Vec<Vec<usize>>,
}

impl Sites {
    /// Starts one router per entry of `links`; router k connects to the
    /// routers `links[k]` lists (earlier sites).
    fn start(test: &str, zenohd: PathBuf, links: &[&[usize]]) -> Sites {
        let mut s = Sites {
            fleet: Fleet::new(test),
            zenohd,
            ports: ports(links.len()),
            routers: Vec::new(),
            links: links.iter().map(|l| l.to_vec()).collect(),
        };
        for k in 0..links.len() {
            s.routers.push(None);
            s.start_router(k);
        }
        s
    }

    fn start_router(&mut self, k: usize) {
        let connect: Vec<u16> = self.links[k].iter().map(|&j| self.ports[j]).collect();
        let name = format!("router-{}", site_name(k));
        self.routers[k] = Some(Router::start(&self.zenohd, &name, self.ports[k], &connect));
    }

    fn router(&self, k: usize) -> String {
        format!("tcp/127.0.0.1:{}", self.ports[k])
    }

    /// `knowmesh agent` of this fleet: id, epoch, namespace, data dir, and
    /// `run` (speed and map).
    fn agent(&self, id: &str, tasks: &str, run: &[&str]) -> Command {
        let f = &self.fleet;
        let mut cmd = Command::new(BIN);
        cmd.args(["agent", "--id", id, "--epoch", &f.epoch.to_string()])
            .args(["--namespace", &f.namespace, "--tasks", tasks])
            .args(run)
            .arg("--data-dir")
            .arg(f.data_dir(id));
        cmd
    }

    /// An agent as a client of site `k`'s router: deploy/routed.json5, as
    /// deploy/README.md says.
    fn client(&mut self, id: &str, k: usize, tasks: &str) -> usize {
        let mut cmd = self.agent(id, tasks, FAST);
        cmd.arg("--config")
            .arg(deploy_file("routed.json5"))
            .args(["-e", &self.router(k)]);
        self.fleet.attach(id, 0, cmd)
    }

    /// An agent as a peer of site `k`, its router for discovery:
    /// deploy/site-peer.json5, listening on a loopback port of its own.
    fn peer(&mut self, id: &str, k: usize, tasks: &str) -> usize {
        let port = ports(1)[0];
        let mut cmd = self.agent(id, tasks, FAST);
        cmd.arg("--config")
            .arg(deploy_file("site-peer.json5"))
            .args(["-l", &format!("tcp/127.0.0.1:{port}")])
            .args(["-e", &self.router(k)]);
        self.fleet.attach(id, port, cmd)
    }

    /// Flags of a tool (monitor, query) joining site `k` as a client.
    fn tool_flags(&self, k: usize) -> Vec<String> {
        [
            "--namespace",
            &self.fleet.namespace,
            "--config",
            &deploy_file("routed.json5").display().to_string(),
            "-e",
            &self.router(k),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    }

    /// `knowmesh monitor --json` in site `k`.
    fn monitor(&self, k: usize, extra: &[&str]) -> JsonLines {
        let mut cmd = Command::new(BIN);
        cmd.args(["monitor", "--json"])
            .args(extra)
            .args(self.tool_flags(k));
        JsonLines::spawn(&format!("monitor-{}", site_name(k)), cmd)
    }

    /// A raw zenoh client session of site `k` (the test's own probe).
    async fn probe(&self, k: usize, extra_cfg: &[String]) -> mesh::Mesh {
        let args = mesh::ZenohArgs {
            config: Some(deploy_file("routed.json5")),
            connect: vec![self.router(k)],
            namespace: Some(self.fleet.namespace.clone()),
            cfg: extra_cfg.to_vec(),
            ..Default::default()
        };
        mesh::Mesh::open(args.to_config().unwrap()).await.unwrap()
    }

    fn assert_routers_alive(&mut self) {
        for r in self.routers.iter_mut().flatten() {
            r.assert_alive();
        }
    }
}

fn site_name(k: usize) -> char {
    (b'a' + k as u8) as char
}

/// Every `Ok` reply of one `edge/**` fetch, as (robot, seq) in arrival order
/// (one per reply: an observation held by four agents comes four times).
/// Waits for every agent's `done` (in `sites` order) and returns what each made.
fn made_by(fleet: &mut Fleet, sites: &[(&str, usize)], timeout: Duration) -> BTreeMap<String, u64> {
    sites
        .iter()
        .enumerate()
        .map(|(i, (id, _))| {
            (
                id.to_string(),
                u(&fleet.wait_event(i, "done", timeout), "made"),
            )
        })
        .collect()
}

/// Fetches `edge/**` until `want` replies arrive (every agent answers, no
/// consolidation) or 20 s have passed; returns the last answer.
async fn fetch_until(probe: &mesh::Mesh, want: u64) -> Vec<(String, u64)> {
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut all = fetch_all(probe, "").await;
    while all.len() as u64 != want && Instant::now() < deadline {
        tokio::time::sleep(Duration::from_millis(300)).await;
        all = fetch_all(probe, "").await;
    }
    all
}

async fn fetch_all(m: &mesh::Mesh, params: &str) -> Vec<(String, u64)> {
    let p = protocol::params::FetchParams::parse(params).unwrap();
    let reply = m
        .fetch("edge/**", &p, Duration::from_secs(5))
        .await
        .unwrap();
    assert!(reply.errors.is_empty(), "error replies: {:?}", reply.errors);
    reply
        .samples
        .iter()
        .filter_map(|s| protocol::codec::decode_owned_valid(&s.payload).ok())
        .map(|o| (o.robot.to_string(), o.seq))
        .collect()
}

/// How many replies one `edge/**` fetch gets, whatever their encoding
/// (a secure fleet's observations are signed).
async fn replies(m: &mesh::Mesh) -> usize {
    let p = protocol::params::FetchParams::parse("").unwrap();
    let reply = m
        .fetch("edge/**", &p, Duration::from_secs(5))
        .await
        .unwrap();
    assert!(reply.errors.is_empty(), "error replies: {:?}", reply.errors);
    reply.samples.len()
}

/// Waits until the monitor's newest status of every one of `ids` says
/// `stored == want`; returns when, or panics with what it saw.
fn wait_stored(mon: &mut JsonLines, ids: &[&str], want: u64, timeout: Duration) -> f64 {
    let t0 = Instant::now();
    let ok = mon.read_until(timeout, |seen| {
        let mut latest: BTreeMap<&str, u64> = BTreeMap::new();
        for e in seen.iter().filter(|e| e["event"] == "status") {
            if let (Some(id), Some(n)) = (e["id"].as_str(), e["stored"].as_u64()) {
                latest.insert(id, n);
            }
        }
        ids.iter().all(|id| latest.get(id) == Some(&want))
    });
    if !ok {
        let mut latest: BTreeMap<String, u64> = BTreeMap::new();
        for e in mon.events("status") {
            latest.insert(
                e["id"].as_str().unwrap_or("").to_string(),
                e["stored"].as_u64().unwrap_or(0),
            );
        }
        panic!("agents {ids:?} do not all hold {want} observations after {timeout:?}: {latest:?}");
    }
    t0.elapsed().as_secs_f64()
}

/// Sequence numbers 1..n per robot, nothing missing, nothing twice.
fn assert_seqs_complete(obs: &BTreeSet<(String, u64)>, made: &BTreeMap<String, u64>) {
    let mut per: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for (r, s) in obs {
        per.entry(r.clone()).or_default().push(*s);
    }
    for (r, n) in made {
        assert_eq!(
            per.get(r).cloned().unwrap_or_default(),
            (1..=*n).collect::<Vec<_>>(),
            "robot {r}'s seqs"
        );
    }
}

/// Clients of three sites, routers in a chain (a - b - c): pushes and
/// fetches cross one and two routers, `QueryTarget::All` reaches every
/// agent of every site, `have` leaves out what the asker holds, the monitor
/// of site c sees the whole fleet, and a late joiner alone in site c catches
/// up from the other sites before its first plan.
#[test]
fn clients_of_three_sites_share_pushes_fetches_and_presence() {
    let Some(zenohd) = routers::zenohd_for("clients_of_three_sites") else {
        return;
    };
    let mut s = Sites::start("routed-clients", zenohd, &[&[], &[0], &[1]]);
    // The monitor of site c watches from before the fleet starts.
    let mut mon = s.monitor(2, &[]);
    let sites = [("r1", 0), ("r2", 0), ("r3", 1), ("r4", 1)];
    for (id, k) in sites {
        s.client(id, k, "3");
    }
    let mut made = made_by(&mut s.fleet, &sites, Duration::from_secs(120));
    let total: u64 = made.values().sum();
    assert!(total >= 4, "the fleet made only {total} observations");
    let ids: Vec<&str> = sites.iter().map(|(id, _)| *id).collect();
    let took = wait_stored(&mut mon, &ids, total, Duration::from_secs(30));
    eprintln!("routed clients: every agent of sites a and b held all {total} observations {took:.2} s after the last was done");
    s.assert_routers_alive();

    // Presence and pushes seen from site c, two routers away from site a.
    let joined: BTreeSet<&str> = mon
        .events("agent_joined")
        .iter()
        .filter_map(|e| e["id"].as_str())
        .collect();
    assert_eq!(
        joined,
        ids.iter().copied().collect(),
        "site c's monitor saw every agent join"
    );
    let pushed: BTreeSet<&str> = mon
        .events("observation")
        .iter()
        .filter(|e| e["via"] == "push")
        .filter_map(|e| e["robot"].as_str())
        .collect();
    assert_eq!(
        pushed,
        ids.iter().copied().collect(),
        "site c's monitor got pushes from both other sites"
    );

    // One fetch from site b: every agent of both sites answers (target All,
    // no consolidation: four copies of each observation).
    let rt = runtime();
    let (all, rest, r1_max, r3_max) = rt.block_on(async {
        let probe = s.probe(1, &[]).await;
        let all = fetch_until(&probe, 4 * total).await;
        let (r1_max, r3_max) = (made["r1"], made["r3"]);
        // `have`: what the asker holds of r1 (site a) and r3 (site b) is left out.
        let rest = fetch_all(&probe, &format!("have=r1:1-{r1_max},r3:1-{r3_max}")).await;
        probe.close(Duration::from_secs(2)).await;
        (all, rest, r1_max, r3_max)
    });
    assert_eq!(
        all.len() as u64,
        4 * total,
        "each of the 4 agents in 2 sites answered with all {total} observations"
    );
    let distinct: BTreeSet<(String, u64)> = all.iter().cloned().collect();
    assert_eq!(distinct.len() as u64, total);
    assert_seqs_complete(&distinct, &made);
    assert!(
        rest.iter().all(|(r, _)| r != "r1" && r != "r3"),
        "have=r1:1-{r1_max},r3:1-{r3_max} left out r1's and r3's: {rest:?}"
    );
    assert_eq!(
        rest.len() as u64,
        4 * (made["r2"] + made["r4"]),
        "and every agent still sent the rest"
    );

    // A late joiner, alone in site c: every agent it can learn from is in
    // another site.
    let late = s.client("r5", 2, "1");
    let done = s.fleet.wait_event(late, "done", Duration::from_secs(60));
    assert!(
        u(&done, "caught_up") >= total,
        "r5, alone in site c, caught up {} of {total}: {done}",
        u(&done, "caught_up")
    );
    let r5 = u(&done, "made");
    made.insert("r5".into(), r5);
    let mut all_ids = ids.clone();
    all_ids.push("r5");
    wait_stored(&mut mon, &all_ids, total + r5, Duration::from_secs(30));
    assert!(
        mon.events("agent_joined").iter().any(|e| e["id"] == "r5"),
        "the monitor saw r5 join in its own site"
    );
    for i in 0..5 {
        let e = s.fleet.stop(i);
        assert_eq!(u(&e, "stored"), total + r5, "{e}");
        assert_eq!(u(&e, "rejected"), 0, "{e}");
    }
    // Gone: site c's monitor sees them leave.
    let left = mon.read_until(Duration::from_secs(20), |seen| {
        let left: BTreeSet<&str> = seen
            .iter()
            .filter(|e| e["event"] == "agent_left")
            .filter_map(|e| e["id"].as_str())
            .collect();
        all_ids.iter().all(|id| left.contains(id))
    });
    assert!(left, "site c's monitor saw every agent leave");
}

/// Agents as peers of their site, with the site's router for discovery
/// (deploy/site-peer.json5): they find each other through the router's
/// gossip, and the routers carry the rest to the other site.
#[test]
fn peers_with_a_router_for_discovery_share_across_sites() {
    let Some(zenohd) = routers::zenohd_for("peers_with_a_router") else {
        return;
    };
    let mut s = Sites::start("routed-peers", zenohd, &[&[], &[0]]);
    let mut mon = s.monitor(0, &[]);
    let sites = [("r1", 0), ("r2", 0), ("r3", 1), ("r4", 1)];
    for (id, k) in sites {
        s.peer(id, k, "3");
    }
    let made = made_by(&mut s.fleet, &sites, Duration::from_secs(120));
    let total: u64 = made.values().sum();
    let ids: Vec<&str> = sites.iter().map(|(id, _)| *id).collect();
    wait_stored(&mut mon, &ids, total, Duration::from_secs(30));
    s.assert_routers_alive();
    let rt = runtime();
    let all = rt.block_on(async {
        let probe = s.probe(1, &[]).await;
        let all = fetch_until(&probe, 4 * total).await;
        probe.close(Duration::from_secs(2)).await;
        all
    });
    assert_eq!(
        all.len() as u64,
        4 * total,
        "each of the 4 peers answered a fetch from site b's router"
    );
    assert_seqs_complete(&all.iter().cloned().collect(), &made);
    // Who is linked to whom (TCP on loopback): each peer to its own router
    // and to the other peer of its site, none across sites.
    let mut procs: Vec<(String, Vec<(u16, u16)>)> = Vec::new();
    for (i, (id, _)) in sites.iter().enumerate() {
        procs.push((id.to_string(), tcp_links(s.fleet.agents[i].child.id())));
    }
    for (k, r) in s.routers.iter().enumerate() {
        let pid = r.as_ref().unwrap().pid();
        procs.push((format!("router-{}", site_name(k)), tcp_links(pid)));
    }
    let linked = |a: &str, b: &str| {
        let la = &procs.iter().find(|(n, _)| n == a).unwrap().1;
        let lb = &procs.iter().find(|(n, _)| n == b).unwrap().1;
        la.iter().any(|(l, r)| lb.contains(&(*r, *l)))
    };
    for (a, b, want) in [
        ("r1", "r2", true),
        ("r3", "r4", true),
        ("r1", "router-a", true),
        ("r3", "router-b", true),
        ("router-a", "router-b", true),
        ("r1", "r3", false),
        ("r2", "r4", false),
        ("r1", "router-b", false),
        ("r4", "router-a", false),
    ] {
        assert_eq!(linked(a, b), want, "{a} - {b} linked: {procs:?}");
    }
    for i in 0..4 {
        let e = s.fleet.stop(i);
        assert_eq!(u(&e, "stored"), total, "{e}");
        assert!(
            u(&e, "received") + u(&e, "fetched") > 0,
            "{} learnt from its peers: {e}",
            e["id"]
        );
    }
}

/// The established TCP connections of process `pid` (IPv4), as (local
/// port, remote port): from its socket descriptors and `/proc/net/tcp`.
fn tcp_links(pid: u32) -> Vec<(u16, u16)> {
    let inodes: BTreeSet<String> = std::fs::read_dir(format!("/proc/{pid}/fd"))
        .map(|d| {
            d.filter_map(|e| e.ok())
                .filter_map(|e| std::fs::read_link(e.path()).ok())
                .filter_map(|l| {
                    let l = l.to_string_lossy().to_string();
                    Some(l.strip_prefix("socket:[")?.strip_suffix(']')?.to_string())
                })
                .collect()
        })
        .unwrap_or_default();
    let port =
        |addr: &str| u16::from_str_radix(addr.rsplit(':').next().unwrap_or("0"), 16).unwrap_or(0);
    std::fs::read_to_string("/proc/net/tcp")
        .unwrap_or_default()
        .lines()
        .skip(1)
        .filter_map(|line| {
            let f: Vec<&str> = line.split_whitespace().collect();
            // sl local_address rem_address st ... inode (field 9); 01: established.
            (f.len() > 9 && f[3] == "01" && inodes.contains(f[9])).then(|| (port(f[1]), port(f[2])))
        })
        .collect()
}

/// A site's router goes down: its agents are cut off from everyone (and
/// from each other), the other site goes on; the router comes back on the
/// same address, the clients reconnect by themselves, and every agent ends
/// with every observation, once.
///
/// Isolation is checked by (robot, seq): site b's agents are frozen
/// (SIGSTOP) until site a's hold exactly what they logged, the router dies,
/// they go on. While cut, site a's agents hold exactly site b's
/// observations from before the cut and none of those logged after; after
/// the heal they receive exactly those.
#[test]
fn a_site_cut_off_by_its_router_goes_on_and_converges_after_the_heal() {
    let Some(zenohd) = routers::zenohd_for("a_site_cut_off") else {
        return;
    };
    let mut s = Sites::start("routed-cut", zenohd, &[&[], &[0]]);
    let mut mon = s.monitor(0, &[]);
    let sites = [("r1", 0), ("r2", 0), ("r3", 1), ("r4", 1)];
    let (site_a, site_b) = (["r1", "r2"], ["r3", "r4"]);
    // Long enough to drive through the cut (about 8 s at 100x). The cut
    // lasts until every agent is done (30 to 40 s here), longer than the
    // default catch-up window (1 h of mission time, 36 s at 100x): the claim
    // is convergence after the heal, so the window covers the whole run.
    let driving = [
        "--speedup",
        "100",
        "--map",
        "map1",
        "--fetch-window",
        "86400",
        "--log-observations",
    ];
    for (id, k) in sites {
        let mut cmd = s.agent(id, "14", &driving);
        cmd.arg("--config")
            .arg(deploy_file("routed.json5"))
            .args(["-e", &s.router(k)]);
        s.fleet.attach(id, 0, cmd);
    }
    // Everyone is up and seen from site a.
    let up = mon.read_until(Duration::from_secs(60), |seen| {
        let ids: BTreeSet<&str> = seen
            .iter()
            .filter(|e| e["event"] == "status")
            .filter_map(|e| e["id"].as_str())
            .collect();
        ids.len() == 4
    });
    assert!(up, "site a's monitor does not see all four agents");
    let rt = runtime();
    let probe = rt.block_on(s.probe(0, &[]));
    // Freeze site b's agents until both of site a's hold exactly what they
    // logged (an agent logs an observation before it publishes it: one
    // frozen in between never arrives, so thaw and try again).
    let b_idx = [2, 3];
    let deadline = Instant::now() + Duration::from_secs(60);
    let before_b = loop {
        for i in b_idx {
            signal(&s.fleet.agents[i].child, libc::SIGSTOP);
        }
        let settled = Instant::now() + Duration::from_secs(3);
        let mut last = (Held::new(), Vec::new());
        while Instant::now() < settled {
            for i in b_idx {
                s.fleet.drain_events(i);
            }
            let logged: Held = b_idx.iter().flat_map(|&i| s.fleet.logged(i)).collect();
            let held: Vec<Held> = rt.block_on(async {
                let mut v = Vec::new();
                for id in site_a {
                    v.push(of_robots(&held_by(&probe, id).await, &site_b));
                }
                v
            });
            last = (logged, held);
            if last.1.iter().all(|h| *h == last.0) {
                break;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        if last.1.iter().all(|h| *h == last.0) {
            break last.0;
        }
        assert!(
            Instant::now() < deadline,
            "site a's agents never held exactly what site b's logged: logged {:?}, held {:?}",
            last.0,
            last.1
        );
        for i in b_idx {
            signal(&s.fleet.agents[i].child, libc::SIGCONT);
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    s.routers[1].as_mut().unwrap().kill();
    let cut_at = Instant::now();
    for i in b_idx {
        signal(&s.fleet.agents[i].child, libc::SIGCONT);
    }
    // Site a sees site b's agents leave (lease: 10 s, zenoh's default).
    let gone = mon.read_until(Duration::from_secs(30), |seen| {
        let left: BTreeSet<&str> = seen
            .iter()
            .filter(|e| e["event"] == "agent_left")
            .filter_map(|e| e["id"].as_str())
            .collect();
        left.contains("r3") && left.contains("r4")
    });
    assert!(gone, "site a did not see site b's agents leave");
    // Both sides drive on to the end of their tasks.
    let made = made_by(&mut s.fleet, &sites, Duration::from_secs(180));
    let total: u64 = made.values().sum();
    let all: Held = made.iter().flat_map(|(r, n)| seqs(r, *n)).collect();
    let logged: Held = (0..4).flat_map(|i| s.fleet.logged(i)).collect();
    assert_eq!(logged, all, "every agent logged each observation it made");
    let during_b: Held = of_robots(&all, &site_b)
        .difference(&before_b)
        .cloned()
        .collect();
    for r in site_b {
        assert!(
            !of_robots(&during_b, &[r]).is_empty(),
            "{r} made observations during the cut (a positive control): {made:?}, before it {before_b:?}"
        );
    }
    // While cut: site a's agents hold each other's, and of site b's exactly
    // those made before the cut.
    let cut_off: Vec<Held> = rt.block_on(async {
        let mut v = Vec::new();
        for id in site_a {
            v.push(held_by(&probe, id).await);
        }
        v
    });
    for (id, held) in site_a.iter().zip(&cut_off) {
        assert_eq!(
            of_robots(held, &site_a),
            of_robots(&all, &site_a),
            "{id} holds every observation of its own site"
        );
        assert_eq!(
            of_robots(held, &site_b),
            before_b,
            "{id}, cut off, holds exactly site b's observations from before the cut, none of the {} made during it",
            during_b.len()
        );
    }
    eprintln!(
        "routed cut: site b cut off for {:.1} s, {total} observations made ({made:?}), {} of site b's during the cut",
        cut_at.elapsed().as_secs_f64(),
        during_b.len()
    );
    // Heal: site b's router comes back on its address.
    s.start_router(1);
    let healed = Instant::now();
    let ids: Vec<&str> = sites.iter().map(|(id, _)| *id).collect();
    wait_stored(&mut mon, &ids, total, Duration::from_secs(60));
    eprintln!(
        "routed cut: every agent held all {total} observations {:.2} s after site b's router came back",
        healed.elapsed().as_secs_f64()
    );
    let after: Vec<Held> = rt.block_on(async {
        let mut v = Vec::new();
        for id in ids.iter() {
            v.push(held_by(&probe, id).await);
        }
        probe.close(Duration::from_secs(2)).await;
        v
    });
    for (id, held) in ids.iter().zip(&after) {
        assert_eq!(held, &all, "{id} holds every observation after the heal");
    }
    for (id, (held, before)) in site_a.iter().zip(after.iter().zip(&cut_off)) {
        let got: Held = held.difference(before).cloned().collect();
        assert_eq!(
            got, during_b,
            "{id} received after the heal exactly site b's observations made during the cut"
        );
    }
    s.assert_routers_alive();
    for i in 0..4 {
        let e = s.fleet.stop(i);
        assert_eq!(u(&e, "stored"), total, "every observation, once: {e}");
    }
}

/// `knowmesh certs` for the agents and the routers; the routers run the
/// generated configs as routers (mTLS, access control by common name), the
/// agents are their TLS clients with signed observations. The fleet shares
/// across sites; on the path where a member's session gets every reply, a
/// session with another CA's certificate, or with none, gets nothing.
#[test]
fn secure_fleet_through_routers() {
    let Some(zenohd) = routers::zenohd_for("secure_fleet_through_routers") else {
        return;
    };
    let fleet = Fleet::new("routed-secure");
    let certs = fleet.root.path().join("certs");
    let other = fleet.root.path().join("other");
    for (dir, ids) in [(&certs, "r1,r2,r3,site-a,site-b"), (&other, "r1,site-a")] {
        let out = Command::new(BIN)
            .args(["certs", "--agents", ids, "--namespace", &fleet.namespace])
            .args(["--operators", "ops"])
            .arg("--fleet")
            .arg(dir)
            .output()
            .unwrap();
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let ports = ports(2);
    let tls = |k: usize| format!("tls/127.0.0.1:{}", ports[k]);
    // deploy/README.md: a router runs its generated config as a router.
    let router = |k: usize, name: &str, connect: &[String]| {
        let mut cmd = Command::new(&zenohd);
        cmd.arg("-c")
            .arg(certs.join(format!("{name}.json5")))
            .args(["--cfg", "mode:\"router\"", "-l", &tls(k)]);
        for c in connect {
            cmd.args(["-e", c]);
        }
        for c in routers::ROUTER_TEST_CFG {
            cmd.args(["--cfg", c]);
        }
        let mut r = Router::spawn(name, ports[k], cmd);
        r.wait_listening(Duration::from_secs(30));
        r
    };
    let mut ra = router(0, "site-a", &[]);
    let mut rb = router(1, "site-b", &[tls(0)]);
    let mut fleet = fleet;
    let spawn = |fleet: &mut Fleet, id: &str, k: usize, tasks: &str| {
        let mut cmd = Command::new(BIN);
        cmd.args(["agent", "--id", id, "--epoch", &fleet.epoch.to_string()])
            .args(["--tasks", tasks])
            .args(FAST)
            .arg("--data-dir")
            .arg(fleet.data_dir(id))
            .arg("--config")
            .arg(certs.join(format!("{id}.json5")))
            .arg("--signing-key")
            .arg(certs.join(format!("{id}.signing")))
            .arg("--fleet-keys")
            .arg(certs.join("fleet-keys"))
            .args(["--mode", "client", "-e", &tls(k)])
            // A client needs no listener (the generated config has one).
            .args(["--cfg", "listen/endpoints:[]"]);
        fleet.attach(id, 0, cmd)
    };
    let mut mon = {
        let mut cmd = Command::new(BIN);
        cmd.args(["monitor", "--json", "--config"])
            .arg(certs.join("r3.json5"))
            .arg("--fleet-keys")
            .arg(certs.join("fleet-keys"))
            .args(["--mode", "client", "-e", &tls(1)])
            .args(["--cfg", "listen/endpoints:[]"]);
        JsonLines::spawn("monitor-b", cmd)
    };
    let r1 = spawn(&mut fleet, "r1", 0, "3");
    let r2 = spawn(&mut fleet, "r2", 1, "3");
    let m1 = u(
        &fleet.wait_event(r1, "done", Duration::from_secs(120)),
        "made",
    );
    let m2 = u(
        &fleet.wait_event(r2, "done", Duration::from_secs(120)),
        "made",
    );
    wait_stored(&mut mon, &["r1", "r2"], m1 + m2, Duration::from_secs(30));
    let verified: BTreeSet<&str> = mon
        .events("observation")
        .iter()
        .filter(|e| e["signature"] == "verified")
        .filter_map(|e| e["robot"].as_str())
        .collect();
    assert_eq!(
        verified,
        ["r1", "r2"].into_iter().collect(),
        "site b's monitor verified both robots' signatures, across the routers"
    );
    // Who gets in, all on one path: a peer session dialing site a's TLS
    // router and fetching. A member's certificate (r3's config: the
    // positive control), another CA's certificate, and the fleet's CA with
    // no certificate of its own (the routers' mTLS refuses it; it checks
    // the router's certificate as a member does).
    let rt = runtime();
    let ca = certs.join("ca.pem").display().to_string();
    let no_cert_cfg = vec![
        format!("transport/link/tls/root_ca_certificate:{ca:?}"),
        "transport/link/tls/verify_name_on_connect:false".to_string(),
    ];
    let dial = |config: Option<PathBuf>, cfg: &[String]| {
        let mut cfg = cfg.to_vec();
        cfg.extend([
            "connect/exit_on_failure:false".to_string(),
            "connect/timeout_ms:1000".to_string(),
        ]);
        let args = mesh::ZenohArgs {
            config,
            mode: Some("peer".into()),
            connect: vec![tls(0)],
            listen: vec!["tcp/127.0.0.1:0".into()],
            namespace: Some(fleet.namespace.clone()),
            no_multicast_scouting: true,
            cfg,
        };
        mesh::Mesh::open(args.to_config().unwrap())
    };
    let with_cert = |id: &str| {
        let mut cfg = no_cert_cfg.clone();
        for (what, ext) in [("certificate", "pem"), ("private_key", "key")] {
            let file = certs.join(format!("{id}.{ext}")).display().to_string();
            cfg.push(format!("transport/link/tls/connect_{what}:{file:?}"));
        }
        cfg.push("transport/link/tls/enable_mtls:true".to_string());
        cfg
    };
    // Let in: the member's own config, and the no-certificate settings
    // with only r3's certificate added.
    for (who, config, cfg) in [
        ("r3's config", Some(certs.join("r3.json5")), vec![]),
        ("the fleet's CA and r3's certificate", None, with_cert("r3")),
    ] {
        let (got, alive) = rt.block_on(async {
            let m = dial(config, &cfg).await.unwrap();
            let deadline = Instant::now() + Duration::from_secs(20);
            let (mut got, mut alive) = (0, Vec::new());
            while !(got == 2 * (m1 + m2) && alive == ["r1", "r2"]) && Instant::now() < deadline {
                got = replies(&m).await as u64;
                alive = m.alive_agents(Duration::from_millis(300)).await.unwrap();
                alive.sort();
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            m.close(Duration::from_secs(2)).await;
            (got, alive)
        });
        assert_eq!(
            (got, alive),
            (2 * (m1 + m2), vec!["r1".to_string(), "r2".to_string()]),
            "a session with {who} dialing site a's router fetches all {} observations from both agents and sees them",
            m1 + m2
        );
    }
    let mut outsiders: Vec<(&str, usize, Vec<String>)> = Vec::new();
    for (who, config, cfg) in [
        (
            "another CA's certificate",
            Some(other.join("r1.json5")),
            vec![],
        ),
        ("the fleet's CA, no certificate", None, no_cert_cfg),
    ] {
        let (got, alive) = rt.block_on(async {
            let m = dial(config, &cfg).await.unwrap();
            // A refusal cannot be waited for: keep trying for 3 s (the
            // member above got everything on the same path within that).
            let (mut got, mut alive) = (0, Vec::new());
            for _ in 0..6 {
                got += replies(&m).await;
                alive.extend(m.alive_agents(Duration::from_millis(300)).await.unwrap());
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            m.close(Duration::from_secs(2)).await;
            (got, alive)
        });
        outsiders.push((who, got, alive));
    }
    // Access control in the routers: a member's puts outside the fleet's
    // keys stop at the routers (these two sessions have a member's
    // certificate and no access control of their own); on agent/** they
    // cross both.
    let (outside, inside) = rt.block_on(async {
        let member = |k: usize| {
            let args = mesh::ZenohArgs {
                config: Some(certs.join("r3.json5")),
                mode: Some("client".into()),
                connect: vec![tls(k)],
                namespace: Some(fleet.namespace.clone()),
                cfg: vec![
                    "listen/endpoints:[]".into(),
                    "access_control/enabled:false".into(),
                ],
                ..Default::default()
            };
            mesh::Mesh::open(args.to_config().unwrap())
        };
        let (sender, receiver) = (member(0).await.unwrap(), member(1).await.unwrap());
        let count = |key: &'static str| {
            let n = std::sync::Arc::new(std::sync::atomic::AtomicU64::new(0));
            let c = n.clone();
            let sub = receiver
                .session()
                .declare_subscriber(key)
                .callback(move |_| {
                    c.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                });
            (sub, n)
        };
        let (outside_sub, outside) = count("elsewhere/**");
        let (inside_sub, inside) = count("agent/r9/status");
        let (_o, _i) = (outside_sub.await.unwrap(), inside_sub.await.unwrap());
        let load = |c: &std::sync::atomic::AtomicU64| c.load(std::sync::atomic::Ordering::Relaxed);
        let deadline = Instant::now() + Duration::from_secs(20);
        while load(&inside) == 0 && Instant::now() < deadline {
            sender
                .put_raw("elsewhere/x", b"secret".to_vec())
                .await
                .unwrap();
            sender
                .put_raw("agent/r9/status", b"{}".to_vec())
                .await
                .unwrap();
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
        for _ in 0..5 {
            sender
                .put_raw("elsewhere/x", b"secret".to_vec())
                .await
                .unwrap();
        }
        // Then one more inside: it takes the same links, in order, so once
        // it has arrived the five outside ones would have too.
        let before = load(&inside);
        let deadline = Instant::now() + Duration::from_secs(20);
        while load(&inside) == before && Instant::now() < deadline {
            sender
                .put_raw("agent/r9/status", b"{}".to_vec())
                .await
                .unwrap();
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        assert!(
            load(&inside) > before,
            "the last put on agent/** crossed the routers"
        );
        (load(&outside), load(&inside))
    });
    assert!(inside > 0, "a member's put on agent/** crossed the routers");
    assert_eq!(
        outside, 0,
        "the routers' access control stops puts outside edge/** and agent/**"
    );
    for (who, got, alive) in &outsiders {
        assert_eq!(
            (*got, alive.len()),
            (0, 0),
            "an outsider with {who} fetched {got} observations and saw agents {alive:?}"
        );
    }
    // An operator closes an edge: both sites hold it, through the routers;
    // another CA's operator reaches nobody.
    let close = |dir: &std::path::Path, edge: &str| -> std::process::Output {
        Command::new(BIN)
            .args([
                "close", edge, "--for", "6h", "--why", "pallet", "--as", "ops",
            ])
            .arg("--signing-key")
            .arg(dir.join("ops.signing"))
            .arg("--config")
            .arg(dir.join("ops.json5"))
            .args([
                "--namespace",
                &fleet.namespace,
                "--mode",
                "client",
                "-e",
                &tls(0),
            ])
            .args(["--cfg", "listen/endpoints:[]", "--wait", "5"])
            .output()
            .unwrap()
    };
    let out = close(&certs, "j_2_1/j_3_1");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let line: serde_json::Value =
        serde_json::from_str(String::from_utf8_lossy(&out.stdout).trim()).unwrap();
    assert_eq!(
        line["agents_holding"],
        serde_json::json!(["r1", "r2"]),
        "{line}"
    );
    // The same command with another CA's operator certificate: the router
    // refuses its TLS link, so it closes nothing, and says why.
    let out = close(&other, "j_3_1/j_2_1");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("cannot open the zenoh session"),
        "another CA's operator: {} {stderr}",
        out.status
    );
    ra.assert_alive();
    rb.assert_alive();
    for i in [r1, r2] {
        let e = fleet.stop(i);
        assert_eq!(u(&e, "stored"), m1 + m2, "{e}");
        assert_eq!(u(&e, "rejected"), 0, "{e}");
        assert_eq!(
            u(&e, "closures"),
            1,
            "only the member operator's closure: {e}"
        );
    }
}

/// `knowmesh launch --topology routed --sites 2`: the launcher starts the
/// routers itself, deals the agents out, and every agent learns everything.
#[test]
fn launch_routed_starts_its_routers_and_the_fleet_shares() {
    let Some(zenohd) = routers::zenohd_for("launch_routed") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(BIN)
        .args(["launch", "--topology", "routed", "--sites", "2"])
        .args([
            "--agents",
            "4",
            "--tasks",
            "2",
            "--speedup",
            "400",
            "--json",
        ])
        .arg("--data-root")
        .arg(dir.path())
        .env("KNOWMESH_ZENOHD", &zenohd)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "launch failed: {stderr}");
    let v: Value = serde_json::from_slice(&out.stdout).expect("one JSON summary");
    assert_eq!(v["topology"], "routed");
    let sites = v["sites"].as_array().unwrap();
    assert_eq!(sites.len(), 2, "{v}");
    assert_eq!(sites[0]["agents"], serde_json::json!(["r1", "r3"]));
    assert_eq!(sites[1]["agents"], serde_json::json!(["r2", "r4"]));
    let agents = v["agents"].as_array().unwrap();
    let made: u64 = agents.iter().map(|a| u(a, "made")).sum();
    assert!(made >= 4, "{v}");
    for a in agents {
        assert_eq!(u(a, "tasks_done"), 2, "{a}");
        assert_eq!(
            u(a, "stored"),
            made,
            "{} learnt every observation: {a}",
            a["id"]
        );
    }
    let endpoints: Vec<&str> = sites.iter().filter_map(|s| s["router"].as_str()).collect();
    assert_eq!(endpoints.len(), 2, "{v}");
    assert_no_router_left(&endpoints);
}

/// Without zenohd, `--topology routed` stops before starting anything and
/// says how to install it.
#[test]
fn launch_routed_without_zenohd_says_how_to_install_it() {
    let empty = tempfile::tempdir().unwrap();
    let out = Command::new(BIN)
        .args(["launch", "--topology", "routed", "--agents", "2"])
        .env("PATH", empty.path())
        .env_remove("KNOWMESH_ZENOHD")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(
        err.contains("zenohd") && err.contains("cargo install --locked zenohd --version"),
        "{err}"
    );
    assert_eq!(err.lines().count(), 1, "one error line: {err}");
    let mesh_sites = Command::new(BIN)
        .args(["launch", "--sites", "2", "--agents", "2"])
        .output()
        .unwrap();
    assert!(!mesh_sites.status.success());
    assert!(String::from_utf8_lossy(&mesh_sites.stderr).contains("--topology routed"));
}

/// No process is left listening as one of the launch's routers: the
/// launcher stopped them before it exited.
fn assert_no_router_left(endpoints: &[&str]) {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let left: Vec<String> = std::fs::read_dir("/proc")
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().parse::<u32>().is_ok())
            .filter_map(|e| {
                let cmdline = std::fs::read(e.path().join("cmdline")).ok()?;
                let cmdline = String::from_utf8_lossy(&cmdline).replace('\0', " ");
                (cmdline.contains("zenohd") && endpoints.iter().any(|ep| cmdline.contains(ep)))
                    .then_some(cmdline)
            })
            .collect();
        if left.is_empty() {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "the launch's routers outlived it: {left:?}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}
