//! Zenoh configuration: one file per deployment shape (`deploy/*.json5`),
//! overridable with the same few flags every zenoh example takes.

use std::path::PathBuf;

use thiserror::Error;

use protocol::keys::DEFAULT_NAMESPACE;

/// The zenoh flags shared by every knowmesh command that joins the mesh
/// (`agent`, `monitor`, `query`, `sparql`, `launch`).
#[derive(Debug, Clone, Default)]
#[cfg_attr(feature = "cli", derive(clap::Args))]
pub struct ZenohArgs {
    /// Zenoh configuration file (JSON5), e.g. deploy/loopback.json5.
    #[cfg_attr(
        feature = "cli",
        arg(short = 'c', long = "config", value_name = "FILE")
    )]
    pub config: Option<PathBuf>,
    /// Endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable).
    #[cfg_attr(
        feature = "cli",
        arg(short = 'e', long = "connect", value_name = "ENDPOINT")
    )]
    pub connect: Vec<String>,
    /// Endpoint to listen on, e.g. tcp/127.0.0.1:0 (repeatable).
    #[cfg_attr(
        feature = "cli",
        arg(short = 'l', long = "listen", value_name = "ENDPOINT")
    )]
    pub listen: Vec<String>,
    /// Disable multicast scouting (use on loopback, in containers and CI).
    #[cfg_attr(feature = "cli", arg(long))]
    pub no_multicast_scouting: bool,
    /// Zenoh session mode: peer or client.
    #[cfg_attr(feature = "cli", arg(long, value_name = "MODE", value_parser = ["peer", "client"]))]
    pub mode: Option<String>,
    /// Any zenoh config setting, as KEY:VALUE with VALUE in JSON5 (repeatable),
    /// e.g. --cfg 'transport/link/tx/lease:3000'.
    #[cfg_attr(feature = "cli", arg(long = "cfg", value_name = "KEY:VALUE"))]
    pub cfg: Vec<String>,
    /// Fleet namespace: fleets with different namespaces never see each other.
    #[cfg_attr(
        feature = "cli",
        arg(long, value_name = "NS", env = "KNOWMESH_NAMESPACE")
    )]
    pub namespace: Option<String>,
}

/// A zenoh configuration that cannot be used.
#[derive(Debug, Error)]
pub enum ConfigError {
    #[error("zenoh config {path}: {reason}")]
    File { path: String, reason: String },
    #[error("--{flag} {value:?}: {reason}")]
    Flag {
        flag: &'static str,
        value: String,
        reason: String,
    },
}

/// zenoh settings knowmesh changes from zenoh's defaults, as (key, zenoh's
/// default, ours), applied only where the config file left zenoh's value.
/// A peer allocates batches and an rx buffer per link, 64 KiB each by
/// default, and a full mesh of N agents has N - 1 links each. knowmesh's
/// messages are small (an observation is about 50 bytes; big answers are
/// fragmented), so 8 KiB suffices, and it is most of an agent's memory in a
/// large full mesh (BENCHMARKS.md, scale). The batch
/// size is negotiated per link (the smaller side's wins), and zenoh widens an
/// rx buffer smaller than a link's MTU, so peers with other settings still
/// talk to us.
pub const LEAN_LINKS: &[(&str, &str, &str)] = &[
    ("transport/link/tx/batch_size", "65535", "8192"),
    ("transport/link/rx/buffer_size", "65535", "8192"),
];

/// The zenoh runtime a long-lived agent process gets unless the user set
/// `ZENOH_RUNTIME`: one thread reading its links instead of zenoh's two. An
/// agent's links carry small messages at a few a second each, and with many
/// agents on a host a second reader thread per process cost memory and
/// delivered nothing more (BENCHMARKS.md, scale).
pub const AGENT_ZENOH_RUNTIME: &str = "(rx: (worker_threads: 1))";

/// zenoh's own default runtime, spelled out (to override the agents' one).
pub const ZENOH_DEFAULT_RUNTIME: &str = "(rx: (worker_threads: 2))";

/// Sets `ZENOH_RUNTIME` to [`AGENT_ZENOH_RUNTIME`] unless it is set. It is
/// an environment variable: call it before any other thread runs.
pub fn use_agent_runtime_unless_set() {
    if std::env::var_os("ZENOH_RUNTIME").is_none() {
        std::env::set_var("ZENOH_RUNTIME", AGENT_ZENOH_RUNTIME);
    }
}

impl ZenohArgs {
    /// Builds the zenoh config: the file (or zenoh's defaults), then the
    /// flags, then knowmesh's own requirement (a namespace). Timestamping
    /// stays as the file says, off for peers and clients by zenoh's default:
    /// knowmesh times observations in their payload, on each host's system
    /// clock (`knowmesh_agent::clock`), and a peer with an HLC logs an error
    /// for every sample whose timestamp is more than 500 ms ahead of its
    /// own clock: one per push from a host whose clock runs ahead.
    pub fn to_config(&self) -> Result<zenoh::Config, ConfigError> {
        let mut config = match &self.config {
            Some(path) => {
                let shown = path.display().to_string();
                if !path.is_file() {
                    return Err(ConfigError::File {
                        path: shown,
                        reason: "no such file".into(),
                    });
                }
                zenoh::Config::from_file(path).map_err(|e| ConfigError::File {
                    path: shown,
                    reason: one_line(&e.to_string()),
                })?
            }
            None => zenoh::Config::default(),
        };
        if let Some(mode) = &self.mode {
            insert(&mut config, "mode", &json_str(mode), "mode", mode)?;
        }
        if !self.connect.is_empty() {
            let v = json_list(&self.connect);
            insert(
                &mut config,
                "connect/endpoints",
                &v,
                "connect",
                &self.connect.join(","),
            )?;
        }
        if !self.listen.is_empty() {
            let v = json_list(&self.listen);
            insert(
                &mut config,
                "listen/endpoints",
                &v,
                "listen",
                &self.listen.join(","),
            )?;
        }
        if self.no_multicast_scouting {
            insert(
                &mut config,
                "scouting/multicast/enabled",
                "false",
                "no-multicast-scouting",
                "",
            )?;
        }
        // Lean links unless the file chose otherwise (--cfg below still wins).
        for &(key, zenoh_default, lean) in LEAN_LINKS {
            if config.get_json(key).ok().as_deref() == Some(zenoh_default) {
                insert(&mut config, key, lean, "cfg", key)?;
            }
        }
        for kv in &self.cfg {
            let (key, value) = kv.split_once(':').ok_or_else(|| ConfigError::Flag {
                flag: "cfg",
                value: kv.clone(),
                reason: "expected KEY:VALUE, e.g. 'scouting/multicast/enabled:false'".into(),
            })?;
            insert(&mut config, key, value, "cfg", kv)?;
        }
        let has_ns = config
            .get_json("namespace")
            .map(|v| v != "null")
            .unwrap_or(false);
        if let Some(ns) = &self.namespace {
            insert(&mut config, "namespace", &json_str(ns), "namespace", ns)?;
        } else if !has_ns {
            insert(
                &mut config,
                "namespace",
                &json_str(DEFAULT_NAMESPACE),
                "namespace",
                DEFAULT_NAMESPACE,
            )?;
        }
        Ok(config)
    }

    /// The same flags for a child process (used by `launch`).
    pub fn to_args(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(c) = &self.config {
            out.extend(["--config".to_string(), c.display().to_string()]);
        }
        for e in &self.connect {
            out.extend(["--connect".to_string(), e.clone()]);
        }
        for l in &self.listen {
            out.extend(["--listen".to_string(), l.clone()]);
        }
        if self.no_multicast_scouting {
            out.push("--no-multicast-scouting".into());
        }
        if let Some(m) = &self.mode {
            out.extend(["--mode".to_string(), m.clone()]);
        }
        for c in &self.cfg {
            out.extend(["--cfg".to_string(), c.clone()]);
        }
        if let Some(ns) = &self.namespace {
            out.extend(["--namespace".to_string(), ns.clone()]);
        }
        out
    }
}

fn insert(
    config: &mut zenoh::Config,
    key: &str,
    value: &str,
    flag: &'static str,
    shown: &str,
) -> Result<(), ConfigError> {
    config
        .insert_json5(key, value)
        .map_err(|e| ConfigError::Flag {
            flag,
            value: shown.to_string(),
            reason: one_line(&e.to_string()),
        })
}

fn json_str(s: &str) -> String {
    serde_json::Value::String(s.to_string()).to_string()
}

fn json_list(items: &[String]) -> String {
    serde_json::Value::from(items.to_vec()).to_string()
}

fn one_line(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn flags_override_defaults() {
        let args = ZenohArgs {
            connect: vec!["tcp/127.0.0.1:7447".into()],
            listen: vec!["tcp/127.0.0.1:0".into()],
            no_multicast_scouting: true,
            namespace: Some("knowmesh/test".into()),
            ..Default::default()
        };
        let c = args.to_config().unwrap();
        assert_eq!(c.get_json("scouting/multicast/enabled").unwrap(), "false");
        assert!(c.get_json("connect/endpoints").unwrap().contains("7447"));
        assert!(c.get_json("namespace").unwrap().contains("knowmesh/test"));
    }

    #[test]
    fn links_are_lean_unless_the_file_or_a_flag_says_otherwise() {
        // zenoh's own defaults are what LEAN_LINKS expects to replace.
        let zenoh_default = zenoh::Config::default();
        for (key, default, _) in LEAN_LINKS {
            assert_eq!(zenoh_default.get_json(key).unwrap(), *default, "{key}");
        }
        let c = ZenohArgs::default().to_config().unwrap();
        for (key, _, lean) in LEAN_LINKS {
            assert_eq!(c.get_json(key).unwrap(), *lean, "{key}");
        }
        let flagged = ZenohArgs {
            cfg: vec!["transport/link/tx/batch_size:65535".into()],
            ..Default::default()
        }
        .to_config()
        .unwrap();
        assert_eq!(
            flagged.get_json("transport/link/tx/batch_size").unwrap(),
            "65535"
        );
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("z.json5");
        std::fs::write(
            &file,
            "{ transport: { link: { tx: { batch_size: 16384 } } } }",
        )
        .unwrap();
        let from_file = ZenohArgs {
            config: Some(file),
            ..Default::default()
        }
        .to_config()
        .unwrap();
        assert_eq!(
            from_file.get_json("transport/link/tx/batch_size").unwrap(),
            "16384"
        );
        assert_eq!(
            from_file.get_json("transport/link/rx/buffer_size").unwrap(),
            "8192"
        );
    }

    #[test]
    fn default_namespace_is_set() {
        let c = ZenohArgs::default().to_config().unwrap();
        assert!(c.get_json("namespace").unwrap().contains(DEFAULT_NAMESPACE));
    }

    #[test]
    fn bad_inputs_name_what_is_wrong() {
        let e = ZenohArgs {
            config: Some("/nonexistent.json5".into()),
            ..Default::default()
        }
        .to_config()
        .unwrap_err();
        assert!(e.to_string().contains("/nonexistent.json5"), "{e}");
        let e = ZenohArgs {
            cfg: vec!["novalue".into()],
            ..Default::default()
        }
        .to_config()
        .unwrap_err();
        assert!(e.to_string().contains("KEY:VALUE"), "{e}");
        let e = ZenohArgs {
            connect: vec!["nonsense".into()],
            ..Default::default()
        }
        .to_config()
        .unwrap_err();
        assert!(e.to_string().contains("--connect"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.json5");
        std::fs::write(&p, "{ mode: 'peer', listen: { endpoints: [ }").unwrap();
        let e = ZenohArgs {
            config: Some(p.clone()),
            ..Default::default()
        }
        .to_config()
        .unwrap_err();
        assert!(e.to_string().contains("bad.json5"), "{e}");
    }

    #[test]
    fn every_deploy_config_loads() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy");
        let mut n = 0;
        for entry in std::fs::read_dir(&dir).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|e| e == "json5") {
                let c = ZenohArgs {
                    config: Some(path.clone()),
                    ..Default::default()
                }
                .to_config()
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                let ts = c.get_json("timestamping/enabled").unwrap();
                assert!(
                    !ts.contains("peer\":true") && !ts.contains("client\":true"),
                    "{}: peers and clients without an HLC (a skewed host's pushes would \
                     log errors): {ts}",
                    path.display()
                );
                n += 1;
            }
        }
        assert!(n >= 4, "found {n} configs in {}", dir.display());
    }
}
