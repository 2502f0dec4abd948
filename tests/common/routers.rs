//! zenoh's own router, `zenohd`, for the routed tests: the binary in
//! `$KNOWMESH_ZENOHD`, else the one on `PATH`, of the project's zenoh
//! version (`knowmesh_fleet::zenohd`, as `knowmesh launch` finds it;
//! `.ci/run` installs it with `cargo install --locked zenohd`). No
//! stand-in: a test that cannot find it fails under `CI=true` and is
//! skipped, loudly, elsewhere ([`super::prerequisite_missing`]).
//!
//! Routers start from `deploy/router.json5`, as `deploy/README.md` says,
//! with the listen and connect endpoints given as `zenohd`'s own flags and
//! the test settings ([`ROUTER_TEST_CFG`]) after them
//! (`knowmesh_fleet::routers`).
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use knowmesh_fleet::routers::{self, Links, RouterOptions, Settings, Stderr};
use knowmesh_fleet::zenohd::Zenohd;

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
    Zenohd::find()
        .map(|z| z.path().to_path_buf())
        .map_err(|e| e.to_string())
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

/// `deploy/<name>` of this workspace.
pub fn deploy_file(name: &str) -> PathBuf {
    super::workspace_root().join("deploy").join(name)
}

/// How a test router runs: `RUST_LOG=warn` unless the test has one, its
/// stderr tagged with its name on the test's, not tied to the test process
/// (tests run on threads of their own; a router is killed when dropped).
fn options() -> RouterOptions {
    RouterOptions {
        settings: Settings::File(deploy_file("router.json5")),
        cfg: ROUTER_TEST_CFG.iter().map(|c| c.to_string()).collect(),
        log: "warn",
        stderr: Stderr::Tagged,
        death_signal: None,
        listen_timeout: Duration::from_secs(30),
        ..RouterOptions::new(Links::ToEveryEarlier)
    }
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
    let o = options();
    routers::router_args(cmd, &o.settings, listen, connect, &o.cfg);
}

/// A running `zenohd`, killed (and waited for) when dropped.
pub struct Router(routers::Router);

impl Router {
    /// A router of this host listening on `tcp/127.0.0.1:<port>` and
    /// connecting to the routers on `connect` (loopback ports); returns once
    /// it accepts connections.
    pub fn start(zenohd: &Path, name: &str, port: u16, connect: &[u16]) -> Router {
        let connect: Vec<String> = connect.iter().map(|&p| routers::loopback(p)).collect();
        let cmd = router_command(zenohd, &[routers::loopback(port)], &connect);
        let mut r = Router::spawn(name, port, cmd);
        r.wait_listening(options().listen_timeout);
        r
    }

    /// Spawns a prepared router command, its stderr's lines tagged with
    /// `name` on the test's stderr.
    pub fn spawn(name: &str, port: u16, cmd: Command) -> Router {
        Router(
            routers::Router::spawn(name, port, cmd, &options()).unwrap_or_else(|e| panic!("{e}")),
        )
    }

    /// `tcp/127.0.0.1:<port>`.
    pub fn endpoint(&self) -> String {
        self.0.endpoint()
    }

    pub fn pid(&self) -> u32 {
        self.0.pid()
    }

    /// Waits until the router accepts TCP connections on its loopback port.
    pub fn wait_listening(&mut self, timeout: Duration) {
        self.0
            .wait_listening(timeout, None)
            .unwrap_or_else(|e| panic!("{e}"));
    }

    /// Fails the test if the router has exited on its own.
    pub fn assert_alive(&mut self) {
        if let Some(status) = self.0.exited() {
            panic!("router {} exited on its own: {status}", self.0.name());
        }
    }

    /// SIGKILL, and wait.
    pub fn kill(&mut self) {
        self.0.kill();
    }
}
