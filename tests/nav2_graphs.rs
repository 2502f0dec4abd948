//! Route graphs by use: `knowmesh nav2 --graph` and `map check --for nav2`
//! take what Nav2's route server loads, the simulator keeps its rules.
//!
//! `tests/graphs/dead_ends.geojson` is shaped like Nav2's own test graph
//! `nav2_route/test/test_graphs/error_codes.geojson`: a two-way ring of
//! nodes 1 to 4, a one-way edge from node 3 into the dead end 9, nodes
//! 20 to 22 without any edge, and a two-way pair (30, 31) that no edge
//! from the ring reaches.

mod common;

use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;

fn dead_ends() -> String {
    workspace_root()
        .join("tests/graphs/dead_ends.geojson")
        .display()
        .to_string()
}

#[test]
fn map_check_for_nav2_accepts_isolated_nodes_and_a_dead_end_and_says_what_it_cannot_learn() {
    let out = Command::new(BIN)
        .args(["map", "check", "--for", "nav2", &dead_ends()])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("ok for nav2: map dead_ends with 10 nodes, 11 directed edges"),
        "{stdout}"
    );
    for said in [
        "note: 3 nodes without any edge (n20, n21, n22)",
        "note: 1 dead end (n9)",
        "parts that robots cannot drive both ways between",
        "every edge is still priced",
    ] {
        assert!(stdout.contains(said), "no {said:?} in:\n{stdout}");
    }
}

#[test]
fn the_simulator_refuses_the_same_graph_with_its_own_rule() {
    let file = dead_ends();
    let out = Command::new(BIN)
        .args(["map", "check", &file])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(
        stderr.contains(
            "node \"n9\": unreachable: no path from it to \"n1\" (the map declares no ports, so every node is a task target)"
        ),
        "{stderr}"
    );
    assert!(
        stderr.contains(&format!("knowmesh map check --for nav2 {file}")),
        "the error points to the Nav2 rules: {stderr}"
    );
    assert_eq!(stderr.lines().count(), 1, "one line: {stderr}");
    // A simulated agent on it is refused before it starts.
    let out = Command::new(BIN)
        .args(["agent", "--id", "r1", "--in-memory", "--map", &file])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stderr}");
    assert!(stderr.contains("unreachable: no path from it"), "{stderr}");
}

#[test]
fn map_check_for_nav2_refuses_what_nav2_refuses() {
    let dir = tempfile::tempdir().unwrap();
    let no_edges = dir.path().join("no_edges.geojson");
    std::fs::write(
        &no_edges,
        r#"{"type":"FeatureCollection","features":[{"type":"Feature","properties":{"id":1},"geometry":{"type":"Point","coordinates":[0,0]}}]}"#,
    )
    .unwrap();
    let toml = dir.path().join("floor.toml");
    std::fs::write(&toml, "name = \"floor\"\n").unwrap();
    for (file, said) in [
        (no_edges.display().to_string(), "has no edges"),
        (toml.display().to_string(), "not a Nav2 GeoJSON route graph"),
    ] {
        let out = Command::new(BIN)
            .args(["map", "check", "--for", "nav2", &file])
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{file}: {stderr}");
        assert!(stderr.contains(said), "{file}: {stderr}");
        assert_eq!(stderr.lines().count(), 1, "one line: {stderr}");
    }
}

/// `knowmesh nav2 --graph` starts on the graph beside no robot at all (no
/// ROS router listens): it joins the fleet, says what it cannot learn,
/// and stops cleanly on SIGINT.
#[test]
fn knowmesh_nav2_starts_on_a_graph_with_isolated_nodes_and_a_dead_end() {
    let namespace = unique_namespace("nav2_dead_ends");
    let (mesh_port, ros_port) = (free_port(), free_port());
    let mut child = Command::new(BIN)
        .args(["nav2", "--id", "g1", "--graph", &dead_ends(), "--in-memory"])
        .args(["--ros-connect", &format!("tcp/127.0.0.1:{ros_port}")])
        .args(["--namespace", &namespace])
        .args(["-l", &format!("tcp/127.0.0.1:{mesh_port}")])
        .arg("--no-multicast-scouting")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn knowmesh nav2");
    let stdout = child.stdout.take().unwrap();
    let stdout = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut { stdout }, &mut s);
        s
    });
    let stderr = child.stderr.take().unwrap();
    let stderr = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = std::io::Read::read_to_string(&mut { stderr }, &mut s);
        s
    });
    let mut watch = StatusWatch::join(mesh::ZenohArgs {
        namespace: Some(namespace),
        connect: vec![format!("tcp/127.0.0.1:{mesh_port}")],
        no_multicast_scouting: true,
        ..Default::default()
    });
    watch.wait(
        "the nav2 agent on dead_ends.geojson reports its status",
        Duration::from_secs(60),
        |latest| {
            latest
                .get("g1")
                .is_some_and(|s| s["map"] == "dead_ends" && s["robot_link"]["state"] == "waiting")
        },
    );
    drop(watch);
    signal(&child, libc::SIGINT);
    let status = wait_child(&mut child, Duration::from_secs(30));
    let (stdout, stderr) = (stdout.join().unwrap(), stderr.join().unwrap());
    eprintln!("{stderr}");
    assert!(
        status.success(),
        "knowmesh nav2 exited with {status}: {stderr}"
    );
    assert!(
        stdout.lines().any(|l| l.contains("\"event\":\"exit\"")),
        "no exit line after SIGINT: {stdout}"
    );
    for said in ["3 nodes without any edge", "1 dead end (n9)"] {
        assert!(
            stderr.contains(said),
            "no {said:?} in its warnings: {stderr}"
        );
    }
}

/// The monitor draws the graph a `knowmesh nav2` fleet runs on.
#[test]
fn the_monitor_takes_the_graph_as_knowmesh_nav2_does() {
    let out = Command::new(BIN)
        .args([
            "monitor",
            "--json",
            "--duration",
            "1",
            "--map",
            &dead_ends(),
        ])
        .args(["--namespace", &unique_namespace("monitor_dead_ends")])
        .args(["-l", "tcp/127.0.0.1:0", "--no-multicast-scouting"])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("\"event\":\"exit\""), "{stdout}");
}
