//! zenoh's own router, `zenohd`, for the routed tests: the binary in
//! `$KNOWMESH_ZENOHD`, else the one on `PATH` (`.ci/run` installs it with
//! `cargo install --locked zenohd` at the project's zenoh version). No
//! stand-in: a test that cannot find it fails under `CI=true` and is skipped,
//! loudly, elsewhere ([`super::prerequisite_missing`]).
//!
//! Routers start from `deploy/router.json5`, as `deploy/README.md` says,
//! with the listen and connect endpoints given as `zenohd`'s own flags.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The zenoh minor version of the project (its Cargo.lock): a router of
/// another minor version is refused, not tried.
pub const ZENOH_MINOR: &str = "1.10";

/// Settings of every test router on top of `deploy/router.json5`: a lost
/// link is declared gone after 3 s instead of 10, and a lost router is
/// redialled at least every second.
pub const ROUTER_TEST_CFG: [&str; 2] = [
    "transport/link/tx/lease:3000",
    "connect/retry:{period_init_ms:250,period_max_ms:1000,period_increase_factor:2}",
];

/// `zenohd`: `$KNOWMESH_ZENOHD`, else the first on `PATH`, checked to be of
/// the project's zenoh minor version; `Err` says what is missing.
pub fn find_zenohd() -> Result<PathBuf, String> {
    let path = match std::env::var_os("KNOWMESH_ZENOHD") {
        Some(p) => {
            let p = PathBuf::from(p);
            if !p.is_file() {
                return Err(format!("KNOWMESH_ZENOHD={} is not a file", p.display()));
            }
            p
        }
        None => std::env::var_os("PATH")
            .and_then(|paths| {
                std::env::split_paths(&paths)
                    .map(|d| d.join("zenohd"))
                    .find(|p| p.is_file())
            })
            .ok_or_else(|| {
                format!(
                    "zenohd (zenoh's router) is neither in $KNOWMESH_ZENOHD nor on PATH; \
                     install it with `cargo install --locked zenohd --version {ZENOH_MINOR}.2`"
                )
            })?,
    };
    let out = Command::new(&path)
        .arg("--version")
        .output()
        .map_err(|e| format!("{}: cannot run: {e}", path.display()))?;
    let version = String::from_utf8_lossy(&out.stdout).trim().to_string();
    // "zenohd v1.10.2" (cargo install builds it outside a git checkout).
    if !version.contains(&format!("v{ZENOH_MINOR}.")) {
        return Err(format!(
            "{} is {version:?}, not zenoh {ZENOH_MINOR}.x like this project",
            path.display()
        ));
    }
    Ok(path)
}

/// [`find_zenohd`], or `None` after [`super::prerequisite_missing`] (which
/// panics under `CI=true`).
pub fn zenohd_for(test: &str) -> Option<PathBuf> {
    match find_zenohd() {
        Ok(p) => Some(p),
        Err(what) => {
            super::prerequisite_missing(test, &what);
            None
        }
    }
}

/// `n` loopback ports for routers and agents, from `mesh::ports::listen_ports`
/// (below the ephemeral range), never handed out twice in one test process
/// (tests of one binary run in parallel, and a port is only free until
/// someone listens on it).
pub fn ports(n: usize) -> Vec<u16> {
    static HANDED_OUT: std::sync::Mutex<Vec<u16>> = std::sync::Mutex::new(Vec::new());
    let mut out = HANDED_OUT.lock().unwrap_or_else(|p| p.into_inner());
    let fresh: Vec<u16> = mesh::ports::listen_ports(n + out.len())
        .expect("free loopback ports")
        .into_iter()
        .filter(|p| !out.contains(p))
        .take(n)
        .collect();
    assert_eq!(fresh.len(), n, "not enough free loopback ports");
    out.extend(&fresh);
    fresh
}

/// `deploy/<name>` of this workspace.
pub fn deploy_file(name: &str) -> PathBuf {
    super::workspace_root().join("deploy").join(name)
}

/// `zenohd -c deploy/router.json5 -l <listen> -e <connect>... --cfg ...`:
/// the router of `deploy/README.md`, with the test settings.
pub fn router_command(zenohd: &Path, listen: &[String], connect: &[String]) -> Command {
    let mut cmd = Command::new(zenohd);
    router_args(&mut cmd, listen, connect);
    cmd
}

/// Appends a router's arguments to `cmd` (e.g. `ip netns exec <ns> zenohd`).
pub fn router_args(cmd: &mut Command, listen: &[String], connect: &[String]) {
    cmd.arg("-c").arg(deploy_file("router.json5"));
    for l in listen {
        cmd.args(["-l", l]);
    }
    for c in connect {
        cmd.args(["-e", c]);
    }
    for c in ROUTER_TEST_CFG {
        cmd.args(["--cfg", c]);
    }
}

/// A running `zenohd`, killed (and waited for) when dropped.
pub struct Router {
    pub name: String,
    /// The loopback port it listens on (0: not on this host's loopback).
    pub port: u16,
    pub child: Child,
}

impl Router {
    /// A router of this host listening on `tcp/127.0.0.1:<port>` and
    /// connecting to the routers on `connect` (loopback ports); returns once
    /// it accepts connections.
    pub fn start(zenohd: &Path, name: &str, port: u16, connect: &[u16]) -> Router {
        let connect: Vec<String> = connect
            .iter()
            .map(|p| format!("tcp/127.0.0.1:{p}"))
            .collect();
        let cmd = router_command(zenohd, &[format!("tcp/127.0.0.1:{port}")], &connect);
        let mut r = Router::spawn(name, port, cmd);
        r.wait_listening(Duration::from_secs(30));
        r
    }

    /// Spawns a prepared router command, its stderr's warnings and errors
    /// tagged with `name` on the test's stderr.
    pub fn spawn(name: &str, port: u16, mut cmd: Command) -> Router {
        if std::env::var_os("RUST_LOG").is_none() {
            cmd.env("RUST_LOG", "warn");
        }
        cmd.stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped());
        let mut child = cmd.spawn().expect("spawn zenohd");
        let err = child.stderr.take().unwrap();
        let tag = name.to_string();
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                eprintln!("[{tag}] {line}");
            }
        });
        Router {
            name: name.to_string(),
            port,
            child,
        }
    }

    /// `tcp/127.0.0.1:<port>`.
    pub fn endpoint(&self) -> String {
        format!("tcp/127.0.0.1:{}", self.port)
    }

    /// Waits until the router accepts TCP connections on its loopback port.
    pub fn wait_listening(&mut self, timeout: Duration) {
        let deadline = Instant::now() + timeout;
        loop {
            if let Ok(Some(status)) = self.child.try_wait() {
                panic!("router {} exited at start: {status}", self.name);
            }
            let addr = std::net::SocketAddr::from(([127, 0, 0, 1], self.port));
            if std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_ok() {
                return;
            }
            assert!(
                Instant::now() < deadline,
                "router {} does not listen on port {} after {timeout:?}",
                self.name,
                self.port
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Fails the test if the router has exited on its own.
    pub fn assert_alive(&mut self) {
        if let Ok(Some(status)) = self.child.try_wait() {
            panic!("router {} exited on its own: {status}", self.name);
        }
    }

    /// SIGKILL, and wait.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Drop for Router {
    fn drop(&mut self) {
        self.kill();
    }
}
