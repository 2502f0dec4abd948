//! Three sites in network namespaces, joined by zenoh's real routers, run
//! as `deploy/README.md` ("Across networks") writes them: the section's
//! commands are read from the README and run with only the site addresses
//! filled in (and the test's own flags appended: namespace, epoch, data
//! directory, tasks, and a 3 s link lease on the routers).
//!
//! Each site is a namespace with its own router and two agents (clients of
//! it); the sites' namespaces hang on a bridge in a namespace of their own
//! (10.79.0.x exists only inside them). The fleet converges, then one
//! site's link is cut: the other two go on together (r7 joins site b and
//! drives), the cut site on its own (r8 joins it and drives). Each agent
//! is asked what it holds (SPARQL, by robot and seq): exactly what was made
//! before the cut and its own side's since, none of the other side's; the
//! link heals, and each receives exactly the other side's; every agent
//! converges to the same knowledge, nothing lost, nothing twice. Then a
//! robot moves to another site (restarted there on the same data directory)
//! and continues its sequence numbers.
//!
//! Needs root, `ip` and zenohd: fails under `CI=true` without them, skips
//! loudly elsewhere.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;
use std::time::{Duration, Instant};

use common::routers::{self, Router};
use common::*;
use serde_json::Value;

const SITES: usize = 3;
const PORT: u16 = 7447;

fn site_ip(k: usize) -> String {
    format!("10.79.0.{}", k + 1)
}

/// The sites' namespaces on one bridge (`br0`), a spare bridge (`br1`) to
/// cut a site off; all removed on drop, even on panic.
struct Net {
    bridge_ns: String,
    sites: Vec<String>,
}

impl Net {
    fn new() -> Net {
        let tag = format!(
            "kms{}{}",
            std::process::id() % 100_000,
            unix_now_ns() % 1000
        );
        let net = Net {
            bridge_ns: format!("{tag}-br"),
            sites: (0..SITES).map(|k| format!("{tag}-s{k}")).collect(),
        };
        ip(&["netns", "add", &net.bridge_ns]);
        for br in ["br0", "br1"] {
            ip(&["-n", &net.bridge_ns, "link", "add", br, "type", "bridge"]);
            ip(&["-n", &net.bridge_ns, "link", "set", br, "up"]);
        }
        for (k, ns) in net.sites.iter().enumerate() {
            ip(&["netns", "add", ns]);
            let port = format!("p{k}");
            ip(&[
                "-n",
                &net.bridge_ns,
                "link",
                "add",
                &port,
                "type",
                "veth",
                "peer",
                "name",
                "eth0",
                "netns",
                ns,
            ]);
            ip(&[
                "-n",
                &net.bridge_ns,
                "link",
                "set",
                &port,
                "master",
                "br0",
                "up",
            ]);
            ip(&[
                "-n",
                ns,
                "addr",
                "add",
                &format!("{}/24", site_ip(k)),
                "dev",
                "eth0",
            ]);
            ip(&["-n", ns, "link", "set", "eth0", "up"]);
            ip(&["-n", ns, "link", "set", "lo", "up"]);
        }
        net
    }

    /// `ip netns exec <site k> <program>`: the program itself, once exec'd.
    fn exec(&self, k: usize, program: &str) -> Command {
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", &self.sites[k], program]);
        cmd
    }

    /// Moves site k's link to bridge `br` (br0: the other sites; br1: nobody).
    fn attach(&self, k: usize, br: &str) {
        ip(&[
            "-n",
            &self.bridge_ns,
            "link",
            "set",
            &format!("p{k}"),
            "master",
            br,
        ]);
    }

    /// Waits until `addr:port` accepts TCP connections, seen from inside site k.
    fn wait_listening(&self, k: usize, addr: &str, timeout: Duration) {
        let path = format!("/var/run/netns/{}", self.sites[k]);
        let target: std::net::SocketAddr = format!("{addr}:{PORT}").parse().unwrap();
        // A thread of our own enters the namespace; the test's other threads stay.
        let ok = std::thread::spawn(move || {
            use std::os::fd::AsRawFd;
            let f = std::fs::File::open(&path).expect("open netns");
            // SAFETY: setns on this thread only, with a namespace fd we hold open.
            let rc = unsafe { libc::setns(f.as_raw_fd(), libc::CLONE_NEWNET) };
            assert_eq!(rc, 0, "setns {path}");
            let deadline = Instant::now() + timeout;
            while Instant::now() < deadline {
                if std::net::TcpStream::connect_timeout(&target, Duration::from_millis(200)).is_ok()
                {
                    return true;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            false
        })
        .join()
        .unwrap();
        assert!(
            ok,
            "nothing listens on {addr}:{PORT} in site {k} after {timeout:?}"
        );
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        for ns in self.sites.iter().chain([&self.bridge_ns]) {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

/// The "Across networks" section's commands, from deploy/README.md.
struct Readme {
    /// `zenohd ...` lines, one per site, in order.
    routers: Vec<Vec<String>>,
    /// The agent of a site, as a client of its router.
    client: Vec<String>,
    /// The monitor of a site.
    monitor: Vec<String>,
}

impl Readme {
    fn load() -> Readme {
        let text = std::fs::read_to_string(workspace_root().join("deploy/README.md")).unwrap();
        let section = text
            .split("\n## ")
            .find(|s| s.starts_with("Across networks"))
            .expect("deploy/README.md has an \"Across networks\" section");
        let lines: Vec<Vec<String>> = section
            .lines()
            .map(str::trim)
            .filter(|l| l.starts_with("zenohd ") || l.starts_with("knowmesh "))
            .map(|l| l.split_whitespace().map(String::from).collect())
            .collect();
        let routers: Vec<Vec<String>> = lines
            .iter()
            .filter(|l| l[0] == "zenohd" && l.iter().any(|a| a == "deploy/router.json5"))
            .cloned()
            .collect();
        let find = |what: &str, with: &str| {
            lines
                .iter()
                .find(|l| l.get(1).map(String::as_str) == Some(what) && l.iter().any(|a| a == with))
                .unwrap_or_else(|| panic!("no `knowmesh {what} ... {with}` line in the section"))
                .clone()
        };
        Readme {
            routers,
            client: find("agent", "deploy/routed.json5"),
            monitor: find("monitor", "deploy/routed.json5"),
        }
    }

    /// A README command line for real: `<site-x-router>` filled in with
    /// the sites' addresses, `deploy/` files from this workspace, `--id`
    /// set (agents).
    /// `here`: the site of an agent or a tool, whose router is the one the
    /// line names (the README shows one site's); `None` for the routers'
    /// own lines, whose placeholders name other sites.
    fn fill(line: &[String], id: Option<&str>, here: Option<usize>) -> Vec<String> {
        let mut out = Vec::new();
        let mut it = line.iter().skip(1).peekable();
        while let Some(a) = it.next() {
            if a == "--id" {
                it.next();
                out.extend(["--id".to_string(), id.expect("an id").to_string()]);
                continue;
            }
            let mut a = a.clone();
            for k in 0..SITES {
                let placeholder = format!("<site-{}-router>", (b'a' + k as u8) as char);
                a = a.replace(&placeholder, &site_ip(here.unwrap_or(k)));
            }
            assert!(!a.contains('<'), "unfilled placeholder in {a:?}");
            if let Some(file) = a.strip_prefix("deploy/") {
                a = workspace_root()
                    .join("deploy")
                    .join(file)
                    .display()
                    .to_string();
            }
            out.push(a);
        }
        out
    }
}

/// The newest `stored` of each agent in a monitor's lines.
fn stored_of(seen: &[Value]) -> BTreeMap<String, u64> {
    let mut out = BTreeMap::new();
    for e in seen.iter().filter(|e| e["event"] == "status") {
        if let (Some(id), Some(n)) = (e["id"].as_str(), e["stored"].as_u64()) {
            out.insert(id.to_string(), n);
        }
    }
    out
}

fn latest_stored(mon: &JsonLines) -> BTreeMap<String, u64> {
    stored_of(&mon.seen)
}

/// Reads the monitor until every one of `ids` has a status whose `stored`
/// satisfies `ok`.
fn wait_stored(
    mon: &mut JsonLines,
    ids: &[&str],
    timeout: Duration,
    ok: impl Fn(u64) -> bool,
) -> bool {
    mon.read_until(timeout, |seen| {
        let s = stored_of(seen);
        ids.iter().all(|id| s.get(*id).is_some_and(|n| ok(*n)))
    })
}

fn u(v: &Value, k: &str) -> u64 {
    v[k].as_u64().unwrap_or_else(|| panic!("no {k} in {v}"))
}

/// Observations of `knowmesh query --json` run inside site k.
fn query(net: &Net, k: usize, readme: &Readme, ns: &str, selector: &str) -> BTreeSet<String> {
    let mut cmd = net.exec(k, BIN);
    let mut args = Readme::fill(&readme.monitor, None, Some(k));
    args[0] = "query".into();
    cmd.args(&args)
        .args([selector, "--json", "--settle", "1.5", "--timeout", "5"])
        .args(["--namespace", ns]);
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter(|l| l.starts_with('{'))
        .map(String::from)
        .collect()
}

/// What each of `ids` holds, by `knowmesh sparql` run inside site k (one
/// process per agent, all at once).
fn held_in(net: &Net, k: usize, readme: &Readme, ns: &str, ids: &[&str]) -> BTreeMap<String, Held> {
    ask_each(net, k, readme, ns, ids)
        .into_iter()
        .map(|(id, held)| {
            let held = held.unwrap_or_else(|e| panic!("knowmesh sparql {id} in site {k}: {e}"));
            (id, held)
        })
        .collect()
}

/// [`held_in`], with each agent's answer or why there was none.
fn ask_each(
    net: &Net,
    k: usize,
    readme: &Readme,
    ns: &str,
    ids: &[&str],
) -> Vec<(String, Result<Held, String>)> {
    let children: Vec<(String, std::process::Child)> = ids
        .iter()
        .map(|id| {
            let mut cmd = net.exec(k, BIN);
            let mut args = Readme::fill(&readme.monitor, None, Some(k));
            args[0] = "sparql".into();
            cmd.args(&args)
                .args([id, HELD_SPARQL, "--settle", "1.5", "--timeout", "5"])
                .args(["--namespace", ns])
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped());
            (id.to_string(), cmd.spawn().unwrap())
        })
        .collect();
    children
        .into_iter()
        .map(|(id, c)| {
            let out = c.wait_with_output().unwrap();
            let held = if out.status.success() {
                Ok(parse_held(&String::from_utf8_lossy(&out.stdout)))
            } else {
                Err(String::from_utf8_lossy(&out.stderr).trim().to_string())
            };
            (id, held)
        })
        .collect()
}

/// Why a wait for convergence failed: how many observations each agent
/// holds, asked from inside every site, beside what site a's monitor last
/// heard. It tells a fleet whose knowledge did not spread from a monitor
/// that stopped hearing some agents' status, and which sites reach whom.
fn convergence_report(
    net: &Net,
    readme: &Readme,
    ns: &str,
    ids: &[&str],
    mon: &JsonLines,
) -> String {
    let mut out = format!(
        "site a's monitor last heard (stored): {:?}",
        latest_stored(mon)
    );
    for k in 0..SITES {
        let held: Vec<String> = ask_each(net, k, readme, ns, ids)
            .into_iter()
            .map(|(id, h)| match h {
                Ok(h) => format!("{id}: {}", h.len()),
                Err(e) => format!("{id}: no answer ({})", e.lines().last().unwrap_or("")),
            })
            .collect();
        out += &format!("\nasked from site {k}: {}", held.join(", "));
    }
    out
}

fn robot_seq(line: &str) -> (String, u64) {
    let v: Value = serde_json::from_str(line).unwrap();
    (
        v["robot"].as_str().unwrap().to_string(),
        v["seq"].as_u64().unwrap(),
    )
}

#[test]
fn three_sites_cut_heal_converge_and_a_robot_moves_site() {
    let test = "three_sites";
    if unsafe { libc::geteuid() } != 0 {
        prerequisite_missing(test, "root (network namespaces)");
        return;
    }
    if !Command::new("ip")
        .arg("-V")
        .output()
        .is_ok_and(|o| o.status.success())
    {
        prerequisite_missing(test, "the `ip` command (iproute2)");
        return;
    }
    let Some(zenohd) = routers::zenohd_for(test) else {
        return;
    };
    let readme = Readme::load();
    assert_eq!(
        readme.routers.len(),
        SITES,
        "one zenohd line per site: {:?}",
        readme.routers
    );

    let net = Net::new();
    let ns = unique_namespace("sites");
    let mut fleet = Fleet::new("sites");
    fleet.namespace = ns.clone();

    // The routers, as the README starts them.
    let mut rs: Vec<Router> = Vec::new();
    for k in 0..SITES {
        let mut cmd = net.exec(k, &zenohd.display().to_string());
        cmd.args(Readme::fill(&readme.routers[k], None, None));
        for c in routers::ROUTER_TEST_CFG {
            cmd.args(["--cfg", c]);
        }
        rs.push(Router::spawn(&format!("router-{k}"), 0, cmd));
        net.wait_listening(k, &site_ip(k), Duration::from_secs(30));
    }

    // Site a's monitor watches the whole fleet; site c's its own site.
    let monitor = |k: usize| {
        let mut cmd = net.exec(k, BIN);
        cmd.args(Readme::fill(&readme.monitor, None, Some(k)))
            .args(["--json", "--namespace", &ns]);
        JsonLines::spawn(&format!("monitor-{k}"), cmd)
    };
    let mut mon_a = monitor(0);
    let mut mon_c = monitor(2);

    let placement = [
        ("r1", 0),
        ("r2", 0),
        ("r3", 1),
        ("r4", 1),
        ("r5", 2),
        ("r6", 2),
    ];
    let spawn_agent = |fleet: &mut Fleet, id: &str, k: usize, tasks: &str| -> usize {
        let mut cmd = net.exec(k, BIN);
        cmd.args(Readme::fill(&readme.client, Some(id), Some(k)))
            .args(["--namespace", &ns, "--epoch", &fleet.epoch.to_string()])
            .args(["--map", "map1", "--speedup", "60", "--tasks", tasks])
            .arg("--data-dir")
            .arg(fleet.data_dir(id));
        fleet.attach(id, 0, cmd)
    };
    for (id, k) in placement {
        spawn_agent(&mut fleet, id, k, "6");
    }
    let ids: Vec<&str> = placement.iter().map(|(id, _)| *id).collect();
    // Before the cut the fleet converges: every agent holds what all made.
    let mut made: BTreeMap<String, u64> = BTreeMap::new();
    for (i, id) in ids.iter().enumerate() {
        let done = fleet.wait_event(i, "done", Duration::from_secs(240));
        made.insert(id.to_string(), u(&done, "made"));
    }
    let total1: u64 = made.values().sum();
    let before: Held = made.iter().flat_map(|(r, n)| seqs(r, *n)).collect();
    let up = wait_stored(&mut mon_a, &ids, Duration::from_secs(60), |n| n == total1);
    assert!(
        up,
        "site a's monitor does not see the whole fleet hold all {total1}: {:?}",
        latest_stored(&mon_a)
    );

    // Cut site c off.
    net.attach(2, "br1");
    let cut_at = Instant::now();
    let (cut_a, cut_c) = (mon_a.seen.len(), mon_c.seen.len());
    // Each side sees the other's agents leave (router lease 3 s).
    let left_since = |mon: &mut JsonLines, from: usize, who: &[&str]| {
        mon.read_until(Duration::from_secs(30), |seen| {
            let left: BTreeSet<&str> = seen[from..]
                .iter()
                .filter(|e| e["event"] == "agent_left")
                .filter_map(|e| e["id"].as_str())
                .collect();
            who.iter().all(|id| left.contains(id))
        })
    };
    assert!(
        left_since(&mut mon_a, cut_a, &["r5", "r6"]),
        "site a did not see site c's agents leave"
    );
    assert!(
        left_since(&mut mon_c, cut_c, &["r1", "r2", "r3", "r4"]),
        "site c did not see the other sites' agents leave"
    );
    // While cut, each side makes observations of its own: r7, new in site
    // b, and r8, new in site c. Everything they make, they make cut off.
    let (ab, c) = (["r1", "r2", "r3", "r4", "r7"], ["r5", "r6", "r8"]);
    let r7 = spawn_agent(&mut fleet, "r7", 1, "3");
    let r8 = spawn_agent(&mut fleet, "r8", 2, "3");
    for (i, id) in [(r7, "r7"), (r8, "r8")] {
        let done = fleet.wait_event(i, "done", Duration::from_secs(120));
        let n = u(&done, "made");
        assert!(n >= 1, "{id} made observations during the cut: {done}");
        made.insert(id.to_string(), n);
    }
    let (during_ab, during_c) = (seqs("r7", made["r7"]), seqs("r8", made["r8"]));
    let total: u64 = made.values().sum();
    // Each side shares among itself: every agent of it holds the
    // observations from before the cut and its side's from during it.
    let side_ab = wait_stored(&mut mon_a, &ab, Duration::from_secs(30), |n| {
        n == total1 + made["r7"]
    });
    assert!(
        side_ab,
        "sites a and b do not hold each other's: {:?} (want {total1} + r7's {})",
        latest_stored(&mon_a),
        made["r7"]
    );
    let side_c = wait_stored(&mut mon_c, &c, Duration::from_secs(30), |n| {
        n == total1 + made["r8"]
    });
    assert!(
        side_c,
        "site c's agents do not hold each other's: {:?} (want {total1} + r8's {})",
        latest_stored(&mon_c),
        made["r8"]
    );
    let pushes_across = mon_a.seen[cut_a..]
        .iter()
        .filter(|e| e["event"] == "observation" && e["via"] == "push")
        .filter(|e| e["robot"] == "r7")
        .count();
    assert!(
        pushes_across > 0,
        "no push from site b reached site a during the cut"
    );
    // Exactly: the cut-off side lacks the other side's, by (robot, seq).
    let mut cut_off: BTreeMap<String, Held> = held_in(&net, 0, &readme, &ns, &ab);
    cut_off.extend(held_in(&net, 2, &readme, &ns, &c));
    for (side, own, other) in [
        (&ab[..], &during_ab, &during_c),
        (&c[..], &during_c, &during_ab),
    ] {
        let want: Held = before.union(own).cloned().collect();
        for id in side {
            assert_eq!(
                cut_off[*id], want,
                "{id}, cut off, holds exactly what all made before the cut and its side made during it, \
                 none of the other side's {other:?}"
            );
        }
    }
    eprintln!(
        "sites: site c cut off for {:.1} s; {total} observations made ({made:?})",
        cut_at.elapsed().as_secs_f64()
    );

    // Heal.
    net.attach(2, "br0");
    let healed = Instant::now();
    let ids: Vec<&str> = ab.iter().chain(c.iter()).copied().collect();
    let converged = wait_stored(&mut mon_a, &ids, Duration::from_secs(60), |n| n == total);
    assert!(
        converged,
        "no convergence 60 s after the heal, of {total}:\n{}",
        convergence_report(&net, &readme, &ns, &ids, &mon_a)
    );
    eprintln!(
        "sites: every agent of the 3 sites held all {total} observations {:.2} s after the heal",
        healed.elapsed().as_secs_f64()
    );
    let all: Held = made.iter().flat_map(|(r, n)| seqs(r, *n)).collect();
    let healed_held = held_in(&net, 0, &readme, &ns, &ids);
    for (side, other) in [(&ab[..], &during_c), (&c[..], &during_ab)] {
        for id in side {
            assert_eq!(
                healed_held[*id], all,
                "{id} holds every observation after the heal"
            );
            let got: Held = healed_held[*id]
                .difference(&cut_off[*id])
                .cloned()
                .collect();
            assert_eq!(
                &got, other,
                "{id} received after the heal exactly the other side's observations made during the cut"
            );
        }
    }
    for r in &mut rs {
        r.assert_alive();
    }
    // The same knowledge seen from every site: nothing lost, nothing twice.
    let unions: Vec<BTreeSet<String>> = (0..SITES)
        .map(|k| query(&net, k, &readme, &ns, "edge/**"))
        .collect();
    for (k, u) in unions.iter().enumerate() {
        assert_eq!(
            u, &unions[0],
            "site {k} is served the same observations as site a"
        );
    }
    let keys: BTreeSet<(String, u64)> = unions[0].iter().map(|l| robot_seq(l)).collect();
    assert_eq!(keys, all, "the (robot, seq) served are those made");

    // A robot moves: r1 stops in site a and restarts in site c, same data dir.
    let exit = fleet.stop(0);
    assert_eq!(u(&exit, "stored"), total, "{exit}");
    let moved = spawn_agent(&mut fleet, "r1", 2, "2");
    let done = fleet.wait_event(moved, "done", Duration::from_secs(120));
    let more = u(&done, "made");
    assert!(more >= 1, "{done}");
    let total2 = total + more;
    let converged = wait_stored(&mut mon_a, &ids, Duration::from_secs(60), |n| n == total2);
    assert!(
        converged,
        "after r1 moved, of {total2}:\n{}",
        convergence_report(&net, &readme, &ns, &ids, &mon_a)
    );
    let r1_seqs: Vec<u64> = query(&net, 1, &readme, &ns, "edge/**?robot=r1")
        .iter()
        .map(|l| robot_seq(l).1)
        .collect::<BTreeSet<u64>>()
        .into_iter()
        .collect();
    assert_eq!(
        r1_seqs,
        (1..=made["r1"] + more).collect::<Vec<_>>(),
        "r1 continued its seqs in site c, no repeat"
    );
    for i in 1..fleet.agents.len() {
        let e = fleet.stop(i);
        assert_eq!(u(&e, "stored"), total2, "{e}");
        assert_eq!(u(&e, "rejected"), 0, "{e}");
    }
}
