//! Real `zenohd` routers through `knowmesh_fleet::routers`: started on
//! free loopback ports, linked, listening, and stopped, a router that died
//! on the way reported as such.
//!
//! Needs zenohd (`$KNOWMESH_ZENOHD` or `PATH`): without it this fails under
//! `CI=true` and is skipped, loudly, elsewhere.

use std::process::Command;
use std::time::{Duration, Instant};

use knowmesh_fleet::routers::{Links, RouterOptions, Routers};
use knowmesh_fleet::signals;
use knowmesh_fleet::zenohd::Zenohd;

fn zenohd(test: &str) -> Option<Zenohd> {
    match Zenohd::find() {
        Ok(z) => Some(z),
        Err(e) if std::env::var("CI").is_ok_and(|v| v == "true" || v == "1") => {
            panic!("{test}: prerequisite missing under CI=true: {e}")
        }
        Err(e) => {
            use std::io::Write;
            let _ = writeln!(
                std::io::stderr().lock(),
                "SKIPPED {test}: prerequisite missing: {e}"
            );
            None
        }
    }
}

/// `n` loopback ports free now (the kernel's picks, all held at once so
/// that they differ).
fn free_ports(n: usize) -> Vec<u16> {
    let held: Vec<std::net::TcpListener> = (0..n)
        .map(|_| std::net::TcpListener::bind("127.0.0.1:0").unwrap())
        .collect();
    held.iter()
        .map(|l| l.local_addr().unwrap().port())
        .collect()
}

fn connects(port: u16) -> bool {
    let addr = std::net::SocketAddr::from(([127, 0, 0, 1], port));
    std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(500)).is_ok()
}

/// Whether process `pid` is gone (reaped: no /proc entry).
fn gone(pid: u32) -> bool {
    !std::path::Path::new(&format!("/proc/{pid}")).exists()
}

/// Whether process `pid` has exited and waits to be reaped (a zombie).
fn exited(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .ok()
        .and_then(|s| s.rsplit_once(") ").map(|(_, rest)| rest.starts_with('Z')))
        .unwrap_or(true)
}

/// The TCP connections of `pid` to loopback `port` (its established links).
fn links_to(pid: u32, port: u16) -> usize {
    let out = Command::new("ss")
        .args(["-Htnp", "state", "established"])
        .output()
        .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
        .unwrap_or_default();
    out.lines()
        .filter(|l| l.contains(&format!("pid={pid},")) && l.contains(&format!("127.0.0.1:{port} ")))
        .count()
}

#[test]
fn routers_start_in_a_chain_listen_and_stop_saying_which_died() {
    let Some(z) = zenohd("routers_start_in_a_chain_listen_and_stop_saying_which_died") else {
        return;
    };
    assert!(
        z.version().contains(knowmesh_fleet::zenohd::zenoh_minor()),
        "{}",
        z.version()
    );
    let ports = free_ports(3);
    let mut routers = Routers::start(z.path(), &ports, &RouterOptions::new(Links::Chain)).unwrap();
    assert_eq!(routers.count(), 3);
    assert_eq!(routers.ports(), ports);
    assert_eq!(routers.endpoint(1), format!("tcp/127.0.0.1:{}", ports[1]));
    assert_eq!(
        (0..4).map(|a| routers.site_of(a)).collect::<Vec<_>>(),
        [0, 1, 2, 0]
    );
    for &p in &ports {
        assert!(connects(p), "a router listens on {p}");
    }
    // Router 2 dials router 1 (the chain), not router 0; `ss` may be
    // missing, in which case the link is not checked.
    let pids = routers.pids();
    if Command::new("ss").arg("-V").output().is_ok() {
        let deadline = Instant::now() + Duration::from_secs(30);
        while links_to(pids[2], ports[1]) == 0 {
            assert!(
                Instant::now() < deadline,
                "router 3 never linked to router 2"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
        assert_eq!(
            links_to(pids[2], ports[0]),
            0,
            "a chain: router 3 dials router 2 only"
        );
    }
    signals::send(pids[1], libc::SIGKILL);
    let deadline = Instant::now() + Duration::from_secs(10);
    while !exited(pids[1]) {
        assert!(Instant::now() < deadline, "router 2 survived SIGKILL");
        std::thread::sleep(Duration::from_millis(20));
    }
    let died = routers.stop();
    assert_eq!(died.len(), 1, "{died:?}");
    assert_eq!(died[0].0, 1);
    for pid in pids {
        assert!(gone(pid), "router {pid} stopped and reaped");
    }
}
