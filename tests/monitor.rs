//! Multi-process tests of `knowmesh monitor`: real agents, real monitors,
//! and the web page in a real headless Chromium.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader, Read, Write};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::*;

/// Agents that keep driving for a while (30 tasks at 100x), so that the
/// monitor sees pushes as well as what it fetches at start.
const DRIVING: &[&str] = &["--speedup", "100", "--tasks", "30", "--map", "map1"];
const IDS: [&str; 3] = ["r1", "r2", "r3"];

fn start_fleet(test: &str) -> Fleet {
    let mut fleet = Fleet::new(test);
    for id in IDS {
        fleet.spawn(id, DRIVING);
    }
    fleet
}

fn spawn_monitor(fleet: &Fleet, extra: &[&str]) -> Child {
    Command::new(BIN)
        .arg("monitor")
        .args(extra)
        .args(fleet.client_flags())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .stdin(Stdio::null())
        .spawn()
        .expect("spawn knowmesh monitor")
}

/// A running `knowmesh monitor --json`, its events read as they come.
struct JsonMonitor {
    child: Child,
    events: mpsc::Receiver<serde_json::Value>,
    seen: Vec<serde_json::Value>,
}

impl JsonMonitor {
    fn spawn(fleet: &Fleet, tag: &'static str, extra: &[&str]) -> JsonMonitor {
        let mut child = spawn_monitor(fleet, extra);
        let out = child.stdout.take().unwrap();
        let err = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                eprintln!("[{tag}] {line}");
            }
        });
        let (tx, events) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                let v: serde_json::Value = serde_json::from_str(&line)
                    .unwrap_or_else(|e| panic!("{tag}: not JSON ({e}): {line}"));
                if tx.send(v).is_err() {
                    break;
                }
            }
        });
        JsonMonitor {
            child,
            events,
            seen: Vec::new(),
        }
    }

    /// Waits until an event satisfies `pred`.
    fn wait_for(
        &mut self,
        what: &str,
        timeout: Duration,
        pred: impl Fn(&serde_json::Value) -> bool,
    ) {
        if self.seen.iter().any(&pred) {
            return;
        }
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.events.recv_timeout(left) {
                Ok(v) => {
                    let hit = pred(&v);
                    self.seen.push(v);
                    if hit {
                        return;
                    }
                }
                Err(_) => panic!("the monitor printed no {what} within {timeout:?}"),
            }
        }
    }

    /// Waits for the monitor to exit; returns every event and its status.
    fn finish(mut self, timeout: Duration) -> (Vec<serde_json::Value>, std::process::ExitStatus) {
        let status = wait_child(&mut self.child, timeout);
        // The reader ends with the pipe.
        while let Ok(v) = self.events.recv_timeout(Duration::from_secs(5)) {
            self.seen.push(v);
        }
        (self.seen, status)
    }
}

fn f(v: &serde_json::Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("no {k} in {v}"))
}

#[test]
fn json_monitor_started_after_the_fleet_shows_every_agent_at_once() {
    let mut fleet = start_fleet("monjson");
    // The fleet has found itself and driven a few edges: every agent made
    // observations and holds some of its peers'.
    let mut watch = StatusWatch::new(&fleet);
    watch.wait(
        "every agent drove and heard its peers",
        Duration::from_secs(60),
        |latest| {
            ["r1", "r2", "r3"].iter().all(|id| {
                latest.get(*id).is_some_and(|v| {
                    let made = v["counters"]["made"].as_u64().unwrap_or(0);
                    made >= 1 && v["stored"].as_u64().unwrap_or(0) > made
                })
            })
        },
    );
    drop(watch);
    // Two monitors at once: each must see the three agents and not the other
    // monitor (a monitor declares nothing an agent, or a monitor, takes for an agent).
    // They run until the test has seen what it waits for (the duration is
    // a safety net); a third one checks that --duration ends a monitor.
    let flags = ["--json", "--duration", "120"];
    let mut a = JsonMonitor::spawn(&fleet, "monitor-a", &flags);
    let mut b = JsonMonitor::spawn(&fleet, "monitor-b", &flags);
    let timed = JsonMonitor::spawn(&fleet, "monitor-timed", &["--json", "--duration", "3"]);
    // While they watch: r2 freezes (its token stays, its statuses stop: it
    // must turn stale) and r3 stops cleanly (it must be seen leaving).
    let r2_status = |e: &serde_json::Value| e["event"] == "status" && e["id"] == "r2";
    a.wait_for("status of r2", Duration::from_secs(5), r2_status);
    b.wait_for("status of r2", Duration::from_secs(5), r2_status);
    signal(&fleet.agents[1].child, libc::SIGSTOP);
    std::thread::sleep(Duration::from_millis(500));
    fleet.stop(2);
    let settled = |e: &serde_json::Value| {
        e["event"] == "summary"
            && (
                e["agents_alive"].as_u64(),
                e["agents_stale"].as_u64(),
                e["agents_left"].as_u64(),
            ) == (Some(1), Some(1), Some(1))
    };
    a.wait_for(
        "a summary: r1 alive, r2 stale, r3 left",
        Duration::from_secs(30),
        settled,
    );
    b.wait_for(
        "a summary: r1 alive, r2 stale, r3 left",
        Duration::from_secs(30),
        settled,
    );
    for m in [&a, &b] {
        signal(&m.child, libc::SIGINT);
    }
    let (events, status) = a.finish(Duration::from_secs(30));
    let (events_b, status_b) = b.finish(Duration::from_secs(30));
    let (events_t, status_t) = timed.finish(Duration::from_secs(30));
    signal(&fleet.agents[1].child, libc::SIGCONT);
    assert!(
        status.success() && status_b.success() && status_t.success(),
        "monitors exited with {status}, {status_b} and {status_t}"
    );
    // --duration 3 ends a monitor after 3 s, saying so.
    let last = events_t.last().expect("the timed monitor printed nothing");
    assert_eq!(
        (last["event"].as_str(), last["reason"].as_str()),
        (Some("exit"), Some("duration")),
        "{last}"
    );
    let t_end = f(last, "t") - f(&events_t[0], "t");
    assert!((3.0..10.0).contains(&t_end), "--duration 3 ran {t_end} s");

    for (name, events) in [("a", &events), ("b", &events_b)] {
        assert_eq!(
            events.first().map(|e| e["event"].clone()),
            Some("start".into()),
            "monitor {name} starts with a start event"
        );
        assert_eq!(
            events.last().map(|e| e["event"].clone()),
            Some("exit".into())
        );
        assert_eq!(events.last().unwrap()["reason"], "interrupted");
        let joined: BTreeSet<&str> = events
            .iter()
            .filter(|e| e["event"] == "agent_joined")
            .filter_map(|e| e["id"].as_str())
            .collect();
        assert_eq!(
            joined,
            IDS.into_iter().collect(),
            "monitor {name} saw exactly the agents join"
        );
    }

    // Every agent shown (joined and its status) within 2 s of the monitor's start.
    let t0 = f(&events[0], "t");
    let mut first_joined: BTreeMap<&str, f64> = BTreeMap::new();
    let mut first_status: BTreeMap<&str, f64> = BTreeMap::new();
    for e in &events {
        let Some(id) = e["id"].as_str() else { continue };
        let t = f(e, "t") - t0;
        match e["event"].as_str() {
            Some("agent_joined") => {
                first_joined.entry(id).or_insert(t);
            }
            Some("status") => {
                first_status.entry(id).or_insert(t);
            }
            _ => {}
        }
    }
    let mut worst: f64 = 0.0;
    for id in IDS {
        let j = *first_joined
            .get(id)
            .unwrap_or_else(|| panic!("no agent_joined for {id}"));
        let s = *first_status
            .get(id)
            .unwrap_or_else(|| panic!("no status for {id}"));
        eprintln!("monitor started after the fleet: {id} joined after {j:.3} s, first status after {s:.3} s");
        worst = worst.max(j).max(s);
    }
    eprintln!("monitor started after the fleet shows all agents within {worst:.3} s");
    assert!(
        worst <= 2.0,
        "the monitor took {worst:.3} s to show every agent"
    );

    // Statuses carry what the views show.
    let st = events.iter().find(|e| e["event"] == "status").unwrap();
    for k in [
        "position",
        "battery_soc",
        "task",
        "path",
        "tasks_done",
        "counters",
        "map",
    ] {
        assert!(st.get(k).is_some(), "status without {k}: {st}");
    }
    // A robot on its way carries its ETA's p10-p90 interval.
    let driving = events
        .iter()
        .find(|e| e["event"] == "status" && e["path"].as_array().is_some_and(|p| !p.is_empty()))
        .expect("a status with a planned path");
    let (lo, hi) = (f(driving, "path_eta_p10_s"), f(driving, "path_eta_p90_s"));
    assert!(
        0.0 < lo && lo <= hi,
        "ETA interval p10 {lo} .. p90 {hi} in {driving}"
    );
    assert!(
        events
            .iter()
            .any(|e| e["event"] == "map" && e["name"] == "map1"),
        "the map is loaded from the statuses"
    );

    // Observations: what the fleet had made before (by fetch) and new ones (by push).
    let obs: Vec<&serde_json::Value> = events
        .iter()
        .filter(|e| e["event"] == "observation")
        .collect();
    let fetched = obs.iter().filter(|e| e["via"] == "fetch").count();
    let pushed = obs.iter().filter(|e| e["via"] == "push").count();
    eprintln!(
        "monitor saw {} observations: {fetched} fetched at start, {pushed} pushed",
        obs.len()
    );
    assert!(
        fetched > 0,
        "the monitor fetched the fleet's observations at start"
    );
    assert!(pushed > 0, "the monitor followed the fleet's pushes");
    let distinct: BTreeSet<(String, u64)> = obs
        .iter()
        .map(|e| {
            (
                e["robot"].as_str().unwrap().to_string(),
                e["seq"].as_u64().unwrap(),
            )
        })
        .collect();
    assert_eq!(distinct.len(), obs.len(), "no observation reported twice");
    // The fetch at start waits for a first status, which names the map: so
    // every fetched observation comes after the map, and every observation
    // after the map is compared with the distance heuristic (a push may beat
    // the first status).
    let map_at = events.iter().position(|e| e["event"] == "map").unwrap();
    for (i, e) in events
        .iter()
        .enumerate()
        .filter(|(_, e)| e["event"] == "observation")
    {
        assert!(IDS.contains(&e["robot"].as_str().unwrap()), "{e}");
        assert!(f(e, "travel_time_s") > 0.0, "{e}");
        if e["via"] == "fetch" {
            assert!(i > map_at, "fetched observation before the map: {e}");
        }
        if i > map_at {
            assert!(f(e, "heuristic_s") > 0.0 && f(e, "slowdown") > 0.0, "{e}");
        }
    }
    assert!(
        !events.iter().any(|e| e["event"] == "rejected"),
        "a correct fleet sends nothing the monitor rejects"
    );

    // A summary once a second.
    let summaries: Vec<&serde_json::Value> =
        events.iter().filter(|e| e["event"] == "summary").collect();
    let span = f(events.last().unwrap(), "t") - t0;
    assert!(
        summaries.len() as f64 >= span.floor() - 1.0,
        "{} summaries in {span:.1} s",
        summaries.len()
    );
    let last = summaries.last().unwrap();
    assert_eq!(
        (
            last["agents_alive"].as_u64(),
            last["agents_stale"].as_u64(),
            last["agents_left"].as_u64()
        ),
        (Some(1), Some(1), Some(1)),
        "r1 alive, r2 stale, r3 left: {last}"
    );
    for (name, events) in [("a", &events), ("b", &events_b)] {
        let left: Vec<&serde_json::Value> = events
            .iter()
            .filter(|e| e["event"] == "agent_left")
            .collect();
        assert!(
            left.len() == 1 && left[0]["id"] == "r3",
            "monitor {name}: left events {left:?}"
        );
        let stale: Vec<&serde_json::Value> = events
            .iter()
            .filter(|e| e["event"] == "agent_stale")
            .collect();
        assert!(
            stale.len() == 1 && stale[0]["id"] == "r2",
            "monitor {name}: stale events {stale:?}"
        );
        // Stale means no status for more than 3 s: not before 3 s after its last one.
        let last_status = events
            .iter()
            .filter(|e| e["event"] == "status" && e["id"] == "r2")
            .map(|e| f(e, "t"))
            .fold(0.0, f64::max);
        let gap = f(stale[0], "t") - last_status;
        assert!(
            (3.0..5.0).contains(&gap),
            "monitor {name}: r2 marked stale {gap:.2} s after its last status"
        );
    }
    assert_eq!(
        last["observations"].as_u64().unwrap() as usize,
        obs.len(),
        "{last}"
    );
    // Counters come from statuses (once a second), so they lag the pushes a little.
    assert!(
        last["made"].as_u64().unwrap() > 0 && last["received"].as_u64().unwrap() > 0,
        "{last}"
    );
    assert!(
        last["fetches"].as_u64().unwrap() > 0,
        "agents' fetch counters are summed: {last}"
    );
    assert!(f(last, "obs_per_s") > 0.0, "{last}");
}

/// `GET path` on 127.0.0.1:port; the body, or `None` when it cannot connect.
fn http_get(port: u16, path: &str) -> Option<String> {
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut text = String::new();
    s.read_to_string(&mut text).ok()?;
    text.split_once("\r\n\r\n")
        .map(|(_, body)| body.to_string())
}

fn run_chromium(args: &[String], timeout: Duration) -> (String, std::process::ExitStatus) {
    let mut child = Command::new(CHROMIUM)
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .stdin(Stdio::null())
        .spawn()
        .expect("spawn chromium");
    let mut out = child.stdout.take().unwrap();
    let mut err = child.stderr.take().unwrap();
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = out.read_to_string(&mut s);
        s
    });
    std::thread::spawn(move || {
        let mut s = String::new();
        let _ = err.read_to_string(&mut s);
        for line in s.lines().filter(|l| !l.trim().is_empty()).take(20) {
            eprintln!("[chromium] {line}");
        }
    });
    let status = wait_child(&mut child, timeout);
    (reader.join().unwrap(), status)
}

const CHROMIUM: &str = "/usr/bin/chromium";

/// A child process killed when dropped (a panicking test drops it too).
struct KillOnDrop(Child);

impl std::ops::Deref for KillOnDrop {
    type Target = Child;
    fn deref(&self) -> &Child {
        &self.0
    }
}

impl std::ops::DerefMut for KillOnDrop {
    fn deref_mut(&mut self) -> &mut Child {
        &mut self.0
    }
}

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Window sizes the web page must fit: common laptop and desktop screens.
const WINDOW_SIZES: [(u32, u32); 3] = [(1280, 800), (1400, 900), (1920, 1080)];

/// Added to the page by [`fit_probe_proxy`]: once the agents table has
/// rows, it measures what would be cut or scroll sideways (the page, the
/// side panel, each table column against the panel's edge, the map), as
/// drawn and again with the widest row a fleet shows (a Nav2 robot's link
/// line, an ETA with its interval, a position between long node names),
/// and writes the result on `<body data-fit>` for `--dump-dom`.
const FIT_PROBE: &str = r##"
(function () {
  function check(label, problems) {
    const root = document.documentElement;
    const vw = root.clientWidth, vh = root.clientHeight;
    if (root.scrollWidth > vw) problems.push(`${label}: the page is ${root.scrollWidth} px wide in ${vw}`);
    if (root.scrollHeight > vh) problems.push(`${label}: the page is ${root.scrollHeight} px high in ${vh}`);
    const aside = document.querySelector("aside");
    if (aside.scrollWidth > aside.clientWidth)
      problems.push(`${label}: the side panel scrolls sideways (${aside.scrollWidth} > ${aside.clientWidth} px)`);
    const st = getComputedStyle(aside);
    const edge = aside.getBoundingClientRect().right - parseFloat(st.borderRightWidth) - parseFloat(st.paddingRight);
    for (const table of aside.querySelectorAll("table")) {
      for (const th of table.querySelectorAll("th")) {
        const r = th.getBoundingClientRect();
        if (r.right > edge + 0.5 || r.width < 1)
          problems.push(`${label}: column ${th.textContent} of #${table.id} spans ${Math.round(r.left)}..${Math.round(r.right)} px, the panel ends at ${Math.round(edge)}`);
      }
    }
    const map = document.getElementById("map").getBoundingClientRect();
    if (map.width < 300 || map.height < 300 || map.right > vw || map.bottom > vh)
      problems.push(`${label}: the map is ${Math.round(map.width)}x${Math.round(map.height)} at ${Math.round(map.left)},${Math.round(map.top)}`);
  }
  function measure() {
    const tbody = document.querySelector("#agents tbody");
    if (tbody.rows.length === 0) return;
    const problems = [];
    check("as drawn", problems);
    const widest = tbody.rows[0].cloneNode(true);
    ["r256", "alive", "j_12_10\u2192\u200bj_12_11", "p12", "999/1000", "100%",
     "nav2 pushing, pushed 23:59:59 UTC (12345 ok, 678 unanswered)"]
      .forEach((v, i) => { widest.cells[i].textContent = v; });
    widest.cells[7].innerHTML = '1234 s <span class="interval">(1000\u20131500)</span>';
    tbody.appendChild(widest);
    check("with the widest row", problems);
    // Each column's width then, to see which one a failure is about.
    const columns = Array.from(document.querySelectorAll("#agents th"),
      th => `${th.textContent} ${Math.round(th.getBoundingClientRect().width)}`);
    widest.remove();
    const root = document.documentElement;
    document.body.setAttribute("data-fit", JSON.stringify(
      { width: root.clientWidth, height: root.clientHeight, rows: tbody.rows.length, columns, problems }));
  }
  setInterval(measure, 300);
})();
"##;

/// A loopback server that serves the monitor's page (on `monitor`) with
/// [`FIT_PROBE`] added, and passes every other request through to the
/// monitor, so the page runs as it does for a user; returns its port.
fn fit_probe_proxy(monitor: u16) -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = listener.local_addr().unwrap().port();
    std::thread::spawn(move || {
        for client in listener.incoming().map_while(Result::ok) {
            std::thread::spawn(move || proxy_one(client, monitor));
        }
    });
    port
}

fn proxy_one(mut client: std::net::TcpStream, monitor: u16) {
    // The request head (a browser's GETs carry no body).
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        match client.read(&mut byte) {
            Ok(1) => head.push(byte[0]),
            _ => return,
        }
    }
    if head.starts_with(b"GET / ") {
        let page = http_get(monitor, "/")
            .unwrap_or_default()
            .replace("</body>", &format!("<script>{FIT_PROBE}</script></body>"));
        let _ = write!(
            client,
            "HTTP/1.1 200 OK\r\nContent-Type: text/html; charset=utf-8\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{page}",
            page.len()
        );
        return;
    }
    let Ok(mut upstream) = std::net::TcpStream::connect(("127.0.0.1", monitor)) else {
        return;
    };
    if upstream.write_all(&head).is_err() {
        return;
    }
    let (Ok(mut from_up), Ok(mut to_client)) = (upstream.try_clone(), client.try_clone()) else {
        return;
    };
    std::thread::spawn(move || {
        let _ = std::io::copy(&mut from_up, &mut to_client);
        let _ = to_client.shutdown(std::net::Shutdown::Both);
    });
    let _ = std::io::copy(&mut client, &mut upstream);
    let _ = upstream.shutdown(std::net::Shutdown::Both);
}

/// The probe's report from a dumped DOM: `<body data-fit="{...}">`.
fn fit_report(dom: &str) -> Option<serde_json::Value> {
    let at = dom.find("data-fit=\"")? + "data-fit=\"".len();
    let raw = &dom[at..at + dom[at..].find('"')?];
    let json = raw
        .replace("&quot;", "\"")
        .replace("&lt;", "<")
        .replace("&gt;", ">")
        .replace("&amp;", "&");
    serde_json::from_str(&json).ok()
}

#[test]
fn web_page_draws_the_map_and_every_robot_in_headless_chromium() {
    if !std::path::Path::new(CHROMIUM).exists() {
        prerequisite_missing(
            "web_page_draws_the_map_and_every_robot_in_headless_chromium",
            &format!("{CHROMIUM} (Debian's `chromium` package)"),
        );
        return;
    }
    let fleet = start_fleet("monweb");
    let port = free_port();
    let addr = format!("127.0.0.1:{port}");
    // Killed if an assertion fails on the way: no monitor outlives the test.
    let mut monitor = KillOnDrop(spawn_monitor(&fleet, &["--web", &addr]));
    let err = monitor.stderr.take().unwrap();
    std::thread::spawn(move || {
        for line in BufReader::new(err).lines().map_while(Result::ok) {
            eprintln!("[monitor] {line}");
        }
    });

    // The API first: every robot placed on the map.
    let deadline = Instant::now() + Duration::from_secs(30);
    let state = loop {
        if let Some(body) = http_get(port, "/api/state") {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&body) {
                let placed = v["agents"]
                    .as_array()
                    .map(|a| a.iter().filter(|a| a["x"].is_number()).count())
                    .unwrap_or(0);
                if placed == IDS.len() {
                    break v;
                }
            }
        }
        assert!(
            Instant::now() < deadline,
            "the monitor did not place every robot within 30 s"
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    assert_eq!(state["map"], "map1");
    let map: serde_json::Value =
        serde_json::from_str(&http_get(port, "/api/map").unwrap()).unwrap();
    let nodes = map["nodes"].as_array().unwrap().len();
    assert!(nodes > 10, "{map}");
    assert!(http_get(port, "/events").unwrap().contains("event: state"));

    let profile = tempfile::tempdir().unwrap();
    let common_flags = |profile: &std::path::Path| -> Vec<String> {
        [
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--virtual-time-budget=8000",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([format!("--user-data-dir={}", profile.display())])
        .collect()
    };
    let url = format!("http://{addr}/");
    let mut args = common_flags(&profile.path().join("dom"));
    args.extend(["--dump-dom".to_string(), url.clone()]);
    let (dom, status) = run_chromium(&args, Duration::from_secs(90));
    assert!(status.success(), "chromium --dump-dom exited with {status}");
    for id in IDS {
        let marker = format!("<g class=\"robot\" data-id=\"{id}\"");
        assert!(
            dom.contains(&marker),
            "no robot marker {marker} in the page's DOM:\n{}",
            &dom[..dom.len().min(3000)]
        );
    }
    let drawn_nodes = dom.matches("class=\"node ").count();
    assert_eq!(drawn_nodes, nodes, "every map node is drawn");
    assert!(
        dom.matches("class=\"edge\"").count() >= nodes,
        "edges are drawn"
    );
    assert!(
        dom.contains("class=\"agent\" data-id=\"r1\""),
        "the agents table is filled"
    );

    // At common window sizes: a screenshot of the page, and the page's own
    // measurements (FIT_PROBE, served beside it) of whether everything fits.
    let probe = fit_probe_proxy(port);
    for (w, h) in WINDOW_SIZES {
        let shot = profile.path().join(format!("monitor-{w}x{h}.png"));
        let mut args = common_flags(&profile.path().join(format!("shot-{w}")));
        args.extend([
            format!("--screenshot={}", shot.display()),
            format!("--window-size={w},{h}"),
            url.clone(),
        ]);
        let (_, status) = run_chromium(&args, Duration::from_secs(90));
        assert!(
            status.success(),
            "chromium --screenshot at {w}x{h} exited with {status}"
        );
        let png = std::fs::read(&shot).expect("the screenshot was written");
        assert!(png.starts_with(b"\x89PNG"), "not a PNG");
        eprintln!("screenshot at {w}x{h}: {} bytes", png.len());
        assert!(
            png.len() > 20_000,
            "a near-empty screenshot at {w}x{h} ({} bytes)",
            png.len()
        );
        let _ = std::fs::write(format!("/tmp/knowmesh-monitor-{w}x{h}.png"), &png);

        let mut args = common_flags(&profile.path().join(format!("fit-{w}")));
        args.extend([
            format!("--window-size={w},{h}"),
            "--dump-dom".to_string(),
            format!("http://127.0.0.1:{probe}/"),
        ]);
        let (dom, status) = run_chromium(&args, Duration::from_secs(90));
        assert!(
            status.success(),
            "chromium --dump-dom at {w}x{h} exited with {status}"
        );
        let fit = fit_report(&dom).unwrap_or_else(|| {
            panic!(
                "no fit report in the page at {w}x{h}:\n{}",
                &dom[..dom.len().min(3000)]
            )
        });
        eprintln!("fit at {w}x{h}: {fit}");
        // Headless Chromium's window keeps some of its height for its own
        // bars, as a browser window does: the page gets the rest.
        let (width, height) = (fit["width"].as_u64(), fit["height"].as_u64());
        assert!(
            width == Some(w as u64) && height.is_some_and(|v| v <= h as u64 && v + 200 >= h as u64),
            "the page was laid out in a {w}x{h} window: {fit}"
        );
        assert!(fit["rows"].as_u64() >= Some(IDS.len() as u64), "{fit}");
        assert_eq!(
            fit["problems"],
            serde_json::json!([]),
            "at {w}x{h} something does not fit"
        );
    }

    signal(&monitor, libc::SIGTERM);
    let status = wait_child(&mut monitor, Duration::from_secs(15));
    assert!(status.success(), "monitor exited with {status} on SIGTERM");
    drop(fleet);
}
