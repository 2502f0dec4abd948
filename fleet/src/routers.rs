//! zenoh's routers (`zenohd`) on this host, one per site: started with
//! `deploy/router.json5`'s settings on the loopback ports they are given,
//! linked to each other, waited for until they listen, and stopped.
//!
//! The ports come from the caller (`mesh::ports::listen_ports`, or a test's
//! own that never hands a port out twice), as do the router's settings:
//! [`Settings::Flags`] for a binary that may run far from the workspace's
//! `deploy/` folder, [`Settings::File`] for `deploy/router.json5` itself.

use std::io;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use crate::{output, signals};

/// `deploy/router.json5`'s settings as `zenohd` flags: no multicast
/// scouting, and a connect attempt given up after 1 s (a lost router is
/// then redialled at once after a heal). Its other settings are zenohd's
/// defaults (router mode, an HLC in routers only); its listen endpoint is
/// each router's own.
pub const DEPLOY_ROUTER_FLAGS: [&str; 3] = [
    "--no-multicast-scouting",
    "--cfg",
    "transport/unicast/open_timeout:1000",
];

/// How long a router that has been asked to stop (SIGTERM) has to close
/// its links before it is killed.
pub const STOP_GRACE: Duration = Duration::from_secs(3);

/// Where a router's settings come from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Settings {
    /// [`DEPLOY_ROUTER_FLAGS`].
    Flags,
    /// A config file (`zenohd -c <file>`), e.g. `deploy/router.json5`.
    File(PathBuf),
}

/// Which routers each router connects to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Links {
    /// Router k to router k - 1: a chain, zenoh routing over every hop.
    Chain,
    /// Router k to every router before it.
    ToEveryEarlier,
}

impl Links {
    /// The routers that router `k` connects to.
    pub fn of(self, k: usize) -> std::ops::Range<usize> {
        match self {
            Links::Chain => k.saturating_sub(1)..k,
            Links::ToEveryEarlier => 0..k,
        }
    }
}

/// Where a router's stderr goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stderr {
    /// This process's stderr, as it is.
    Inherit,
    /// This process's stderr, each line prefixed with `[<router name>]`.
    Tagged,
}

/// How routers are started.
#[derive(Debug, Clone)]
pub struct RouterOptions {
    pub links: Links,
    pub settings: Settings,
    /// Further `--cfg KEY:VALUE` settings, after [`RouterOptions::settings`].
    pub cfg: Vec<String>,
    /// `RUST_LOG` of the routers unless this process has one.
    pub log: &'static str,
    pub stderr: Stderr,
    /// `Some(signal)`: each router is [tied to this process](signals::spawn_tied)
    /// and gets `signal` when it ends (then routers must be started from
    /// the main thread). `None`: a router outlives a process killed outright.
    pub death_signal: Option<libc::c_int>,
    /// How long a router has to listen once started.
    pub listen_timeout: Duration,
    /// Asked while waiting for a router to listen, with its name: `Some`
    /// (the error's message) gives up, e.g. when a stop signal came.
    pub interrupted: Option<fn(&str) -> Option<String>>,
}

impl RouterOptions {
    /// [`Settings::Flags`], `RUST_LOG=error`, stderr inherited, not tied,
    /// 20 s to listen.
    pub fn new(links: Links) -> RouterOptions {
        RouterOptions {
            links,
            settings: Settings::Flags,
            cfg: Vec::new(),
            log: "error",
            stderr: Stderr::Inherit,
            death_signal: None,
            listen_timeout: Duration::from_secs(20),
            interrupted: None,
        }
    }
}

/// Why a router did not come up.
#[derive(Debug, thiserror::Error)]
pub enum RouterError {
    #[error("cannot start {} ({name}): {source}", .program.display())]
    Spawn {
        name: String,
        program: PathBuf,
        source: io::Error,
    },
    #[error("{name} (zenohd on port {port}) exited at start: {status}")]
    ExitedAtStart {
        name: String,
        port: u16,
        status: ExitStatus,
    },
    #[error("{name} (zenohd) does not listen on port {port} after {timeout:?}")]
    NotListening {
        name: String,
        port: u16,
        timeout: Duration,
    },
    #[error("{name}: cannot check on it: {source}")]
    Lost { name: String, source: io::Error },
    /// [`RouterOptions::interrupted`] said so, in these words.
    #[error("{0}")]
    Interrupted(String),
}

/// Appends a router's arguments to `cmd` (`zenohd`, or e.g. `ip netns exec
/// <ns> zenohd`): its settings, listen and connect endpoints, then `cfg`.
pub fn router_args(
    cmd: &mut Command,
    settings: &Settings,
    listen: &[String],
    connect: &[String],
    cfg: &[String],
) {
    match settings {
        Settings::File(f) => {
            cmd.arg("-c").arg(f);
        }
        Settings::Flags => {
            cmd.args(DEPLOY_ROUTER_FLAGS);
        }
    }
    for l in listen {
        cmd.args(["-l", l]);
    }
    for c in connect {
        cmd.args(["-e", c]);
    }
    for c in cfg {
        cmd.args(["--cfg", c]);
    }
}

/// `tcp/127.0.0.1:<port>`.
pub fn loopback(port: u16) -> String {
    format!("tcp/127.0.0.1:{port}")
}

/// The site of agent `agent` (from 0) among `sites`: agents are dealt out
/// over the sites, agent 0 to site 0, 1 to 1, ..., `sites` to 0 again.
pub fn site_of(agent: usize, sites: usize) -> usize {
    agent % sites.max(1)
}

/// One running `zenohd`, killed (and waited for) when dropped.
#[derive(Debug)]
pub struct Router {
    name: String,
    /// The loopback port it listens on (0: not on this host's loopback).
    port: u16,
    child: Child,
}

impl Router {
    /// Spawns a prepared router command (see [`router_args`]) as `opts`
    /// say: `RUST_LOG`, stdin and stdout closed, stderr, tie. Does not wait
    /// for it to listen ([`Router::wait_listening`]).
    pub fn spawn(
        name: &str,
        port: u16,
        mut cmd: Command,
        opts: &RouterOptions,
    ) -> Result<Router, RouterError> {
        if std::env::var_os("RUST_LOG").is_none() {
            cmd.env("RUST_LOG", opts.log);
        }
        cmd.stdin(Stdio::null()).stdout(Stdio::null());
        cmd.stderr(match opts.stderr {
            Stderr::Inherit => Stdio::inherit(),
            Stderr::Tagged => Stdio::piped(),
        });
        let spawned = match opts.death_signal {
            Some(sig) => signals::spawn_tied(&mut cmd, sig),
            None => cmd.spawn(),
        };
        let mut child = spawned.map_err(|source| RouterError::Spawn {
            name: name.to_string(),
            program: PathBuf::from(cmd.get_program()),
            source,
        })?;
        if let Some(err) = child.stderr.take() {
            output::tag_stderr(name, err);
        }
        Ok(Router {
            name: name.to_string(),
            port,
            child,
        })
    }

    /// Waits until the router accepts TCP connections on its loopback port,
    /// or it exits, or `timeout` passes, or `opts.interrupted` says to stop.
    pub fn wait_listening(
        &mut self,
        timeout: Duration,
        interrupted: Option<fn(&str) -> Option<String>>,
    ) -> Result<(), RouterError> {
        let deadline = Instant::now() + timeout;
        let addr = std::net::SocketAddr::from(([127, 0, 0, 1], self.port));
        loop {
            if let Some(status) = self.child.try_wait().map_err(|source| RouterError::Lost {
                name: self.name.clone(),
                source,
            })? {
                return Err(RouterError::ExitedAtStart {
                    name: self.name.clone(),
                    port: self.port,
                    status,
                });
            }
            if std::net::TcpStream::connect_timeout(&addr, Duration::from_millis(200)).is_ok() {
                return Ok(());
            }
            if let Some(why) = interrupted.and_then(|f| f(&self.name)) {
                return Err(RouterError::Interrupted(why));
            }
            if Instant::now() > deadline {
                return Err(RouterError::NotListening {
                    name: self.name.clone(),
                    port: self.port,
                    timeout,
                });
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn name(&self) -> &str {
        &self.name
    }

    pub fn port(&self) -> u16 {
        self.port
    }

    /// `tcp/127.0.0.1:<port>`.
    pub fn endpoint(&self) -> String {
        loopback(self.port)
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// How it ended, if it has (reaped then).
    pub fn exited(&mut self) -> Option<ExitStatus> {
        self.child.try_wait().ok().flatten()
    }

    /// Whether it has died, also while a killed multi-threaded router's
    /// other threads are still going (its main thread a zombie, which
    /// `wait` does not report yet): then waits for it, briefly.
    fn died(&mut self) -> Option<ExitStatus> {
        if let Some(status) = self.exited() {
            return Some(status);
        }
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.child.id())).ok()?;
        let zombie = stat
            .rsplit_once(") ")
            .is_some_and(|(_, rest)| rest.starts_with('Z'));
        if zombie {
            self.child.wait().ok()
        } else {
            None
        }
    }

    /// SIGTERM, unless it has exited (a reaped child's pid may be reused).
    pub fn terminate(&mut self) {
        if self.exited().is_none() {
            signals::send(self.child.id(), libc::SIGTERM);
        }
    }

    /// Waits until it has exited or `deadline` passed; whether it has.
    pub fn wait_until(&mut self, deadline: Instant) -> bool {
        loop {
            if self.exited().is_some() {
                return true;
            }
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(20));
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

/// The routers of a fleet, one per site, on loopback; stopped on drop.
#[derive(Debug)]
pub struct Routers {
    routers: Vec<Router>,
}

impl Routers {
    /// Starts one router per port, router k listening on `ports[k]` and
    /// connected as `opts.links` says, each waited for until it listens
    /// before the next starts. Router k is named "the router of site k+1".
    pub fn start(
        zenohd: &Path,
        ports: &[u16],
        opts: &RouterOptions,
    ) -> Result<Routers, RouterError> {
        let mut routers = Routers {
            routers: Vec::with_capacity(ports.len()),
        };
        for (k, &port) in ports.iter().enumerate() {
            let connect: Vec<String> = opts.links.of(k).map(|j| loopback(ports[j])).collect();
            let mut cmd = Command::new(zenohd);
            router_args(
                &mut cmd,
                &opts.settings,
                &[loopback(port)],
                &connect,
                &opts.cfg,
            );
            let name = format!("the router of site {}", k + 1);
            let mut router = Router::spawn(&name, port, cmd, opts)?;
            // On error, the routers started so far stop as `routers` drops.
            let listening = router.wait_listening(opts.listen_timeout, opts.interrupted);
            routers.routers.push(router);
            listening?;
        }
        Ok(routers)
    }

    /// How many routers (sites) there are.
    pub fn count(&self) -> usize {
        self.routers.len()
    }

    /// [`site_of`] an agent among these routers.
    pub fn site_of(&self, agent: usize) -> usize {
        site_of(agent, self.routers.len())
    }

    /// `tcp/127.0.0.1:<port>` of site `k`'s router.
    pub fn endpoint(&self, site: usize) -> String {
        self.routers[site].endpoint()
    }

    pub fn ports(&self) -> Vec<u16> {
        self.routers.iter().map(Router::port).collect()
    }

    pub fn pids(&self) -> Vec<u32> {
        self.routers.iter().map(Router::pid).collect()
    }

    /// SIGTERM to every router, [`STOP_GRACE`] to close their links, then
    /// SIGKILL. Returns the routers that had exited on their own before
    /// (the fleet lost a site on the way): site index and status.
    pub fn stop(&mut self) -> Vec<(usize, ExitStatus)> {
        let mut gone = Vec::new();
        for (k, r) in self.routers.iter_mut().enumerate() {
            match r.died() {
                Some(status) => gone.push((k, status)),
                None => signals::send(r.pid(), libc::SIGTERM),
            }
        }
        let deadline = Instant::now() + STOP_GRACE;
        for r in &mut self.routers {
            r.wait_until(deadline);
            r.kill();
        }
        self.routers.clear();
        gone
    }
}

impl Drop for Routers {
    fn drop(&mut self) {
        if !self.routers.is_empty() {
            self.stop();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args(cmd: &Command) -> Vec<String> {
        cmd.get_args()
            .map(|a| a.to_string_lossy().into_owned())
            .collect()
    }

    #[test]
    fn links_are_a_chain_or_every_earlier_router() {
        let chain: Vec<Vec<usize>> = (0..4).map(|k| Links::Chain.of(k).collect()).collect();
        assert_eq!(chain, [vec![], vec![0], vec![1], vec![2]]);
        let all: Vec<Vec<usize>> = (0..3)
            .map(|k| Links::ToEveryEarlier.of(k).collect())
            .collect();
        assert_eq!(all, [vec![], vec![0], vec![0, 1]]);
    }

    #[test]
    fn a_routers_arguments_are_its_settings_then_endpoints_then_cfg() {
        let mut cmd = Command::new("zenohd");
        router_args(
            &mut cmd,
            &Settings::Flags,
            &[loopback(7001)],
            &[loopback(7000)],
            &["transport/link/tx/lease:3000".into()],
        );
        assert_eq!(
            args(&cmd).join(" "),
            "--no-multicast-scouting --cfg transport/unicast/open_timeout:1000 \
             -l tcp/127.0.0.1:7001 -e tcp/127.0.0.1:7000 --cfg transport/link/tx/lease:3000"
        );
        let mut cmd = Command::new("zenohd");
        router_args(
            &mut cmd,
            &Settings::File("deploy/router.json5".into()),
            &[],
            &[],
            &[],
        );
        assert_eq!(args(&cmd), ["-c", "deploy/router.json5"]);
    }

    #[test]
    fn a_router_that_cannot_start_says_which() {
        let opts = RouterOptions::new(Links::Chain);
        let e = Routers::start(Path::new("/nonexistent/zenohd"), &[7001], &opts).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("/nonexistent/zenohd") && text.contains("the router of site 1"),
            "{text}"
        );
    }

    /// What deploy/router.json5 sets is what the flags set, but for its
    /// listen endpoint (each router's own) and zenohd's defaults.
    #[test]
    fn the_flags_are_deploy_router_json5s_settings() {
        let file = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/router.json5"),
        )
        .unwrap();
        assert!(
            file.contains("scouting: { multicast: { enabled: false } }"),
            "{file}"
        );
        assert!(
            file.contains("transport: { unicast: { open_timeout: 1000 } }"),
            "{file}"
        );
        assert!(file.contains("mode: \"router\""), "{file}");
    }
}
