//! knowmesh-ros2dds-bridge: test-only ROS 2 DDS <-> zenoh bridge.
//!
//! A minimal zenoh runtime with the published `zenoh-plugin-ros2dds` crate
//! linked in statically (the way upstream's `zenoh-bridge-ros2dds` binary
//! starts it: a `PluginsManager` with the static plugin declared, handed to
//! a `RuntimeBuilder`). Only the flags knowmesh's interop tests need; no
//! REST plugin, no config file parser beyond zenoh's own (`--config`).
//!
//! Flags (all optional):
//!   --mode router|peer|client     zenoh mode (default: router, as upstream)
//!   --listen EP ...               zenoh listen endpoint (repeatable)
//!   --connect EP ...              zenoh connect endpoint (repeatable)
//!   --multicast-scouting          enable zenoh multicast scouting (default: off)
//!   --domain N                    ROS domain id (default: $ROS_DOMAIN_ID, else 0)
//!   --namespace NS                bridge namespace: prefix of every zenoh key (default: "/")
//!   --nodename NAME               name of the bridge's own ROS node
//!   --localhost-only              DDS on loopback only: CycloneDDS bound to 127.0.0.1
//!                                 and ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST semantics
//!                                 (no multicast, unicast discovery of localhost peers).
//!                                 Needed to meet Fast DDS nodes run with
//!                                 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST: the plugin's own
//!                                 LOCALHOST setting leaves CycloneDDS on the default
//!                                 (non-loopback) interface, whose locators such a Fast DDS
//!                                 participant never answers.
//!   --ros-automatic-discovery-range LOCALHOST|SUBNET|OFF|SYSTEM_DEFAULT
//!                                 (default: $ROS_AUTOMATIC_DISCOVERY_RANGE if set)
//!   --allow REGEX                 plugin `allow`: only interfaces (of any kind) whose ROS
//!                                 name matches are routed
//!   --config FILE                 a zenoh json5 config file, applied first
//!   --id HEX                      zenoh id
use std::process::exit;

use zenoh::{
    config::Config,
    internal::{plugins::PluginsManager, runtime::RuntimeBuilder},
};
use zenoh_plugin_trait::Plugin;

fn usage(msg: &str) -> ! {
    eprintln!("knowmesh-ros2dds-bridge: {msg}");
    eprintln!(
        "usage: knowmesh-ros2dds-bridge [--mode router|peer|client] [--listen EP]... \
         [--connect EP]... [--multicast-scouting] [--domain N] [--namespace NS] \
         [--nodename NAME] [--localhost-only] [--ros-automatic-discovery-range R] \
         [--allow REGEX] [--config FILE] [--id HEX]"
    );
    exit(2)
}

fn set(config: &mut Config, key: &str, value: serde_json::Value) {
    if let Err(e) = config.insert_json5(key, &value.to_string()) {
        usage(&format!("bad value for {key}: {e}"));
    }
}

fn main() {
    let mut args = std::env::args().skip(1);
    let mut mode = "router".to_string();
    let mut listen: Vec<String> = vec![];
    let mut connect: Vec<String> = vec![];
    let mut multicast = false;
    let mut domain: Option<u32> = std::env::var("ROS_DOMAIN_ID")
        .ok()
        .and_then(|s| s.trim().parse().ok());
    let mut namespace: Option<String> = None;
    let mut nodename: Option<String> = None;
    let mut localhost_only = false;
    let mut range: Option<String> = std::env::var("ROS_AUTOMATIC_DISCOVERY_RANGE")
        .ok()
        .filter(|s| !s.is_empty());
    let mut allow: Option<String> = None;
    let mut config_file: Option<String> = None;
    let mut id: Option<String> = None;
    while let Some(a) = args.next() {
        let mut val = |name: &str| args.next().unwrap_or_else(|| usage(&format!("{name} needs a value")));
        match a.as_str() {
            "--mode" | "-m" => mode = val("--mode"),
            "--listen" | "-l" => listen.push(val("--listen")),
            "--connect" | "-e" => connect.push(val("--connect")),
            "--multicast-scouting" => multicast = true,
            "--no-multicast-scouting" => multicast = false,
            "--domain" | "-d" => {
                domain = Some(val("--domain").parse().unwrap_or_else(|_| usage("--domain: not a number")))
            }
            "--namespace" | "-n" => namespace = Some(val("--namespace")),
            "--nodename" => nodename = Some(val("--nodename")),
            "--localhost-only" | "--ros-localhost-only" => localhost_only = true,
            "--ros-automatic-discovery-range" => range = Some(val("--ros-automatic-discovery-range")),
            "--allow" | "-a" => allow = Some(val("--allow")),
            "--config" | "-c" => config_file = Some(val("--config")),
            "--id" | "-i" => id = Some(val("--id")),
            "--help" | "-h" => usage("help"),
            other => usage(&format!("unknown argument {other}")),
        }
    }

    let mut config = match &config_file {
        Some(p) => Config::from_file(p).unwrap_or_else(|e| usage(&format!("--config {p}: {e}"))),
        None => Config::default(),
    };
    set(&mut config, "mode", serde_json::json!(mode));
    if let Some(id) = id {
        set(&mut config, "id", serde_json::json!(id));
    }
    if !listen.is_empty() {
        set(&mut config, "listen/endpoints", serde_json::json!(listen));
    }
    if !connect.is_empty() {
        set(&mut config, "connect/endpoints", serde_json::json!(connect));
    }
    set(&mut config, "scouting/multicast/enabled", serde_json::json!(multicast));
    // As upstream: timestamps on publications (the plugin's transient-local
    // caches need them), admin space on, plugin loading on.
    set(&mut config, "timestamping/enabled", serde_json::json!(true));
    set(&mut config, "adminspace/enabled", serde_json::json!(true));
    set(&mut config, "plugins_loading/enabled", serde_json::json!(true));

    // The plugin refuses to start without a `plugins/ros2dds` object.
    set(&mut config, "plugins/ros2dds/domain", serde_json::json!(domain.unwrap_or(0)));
    if let Some(ns) = namespace {
        set(&mut config, "plugins/ros2dds/namespace", serde_json::json!(ns));
    }
    if let Some(n) = nodename {
        set(&mut config, "plugins/ros2dds/nodename", serde_json::json!(n));
    }
    if localhost_only {
        // Pin CycloneDDS to the loopback interface; the plugin prepends its own
        // discovery fragment (no multicast, localhost peer) to $CYCLONEDDS_URI.
        let lo = r#"<CycloneDDS><Domain><General><Interfaces><NetworkInterface address="127.0.0.1"/></Interfaces></General></Domain></CycloneDDS>"#;
        let uri = match std::env::var("CYCLONEDDS_URI") {
            Ok(prev) if !prev.is_empty() => format!("{lo},{prev}"),
            _ => lo.to_string(),
        };
        // Single-threaded here: no runtime, no plugin started yet.
        std::env::set_var("CYCLONEDDS_URI", uri);
        range = Some("LOCALHOST".to_string());
    }
    if let Some(r) = range {
        set(&mut config, "plugins/ros2dds/ros_automatic_discovery_range", serde_json::json!(r));
    }
    if let Some(a) = allow {
        // the same regex for every kind of interface (a kind left out would be denied)
        set(
            &mut config,
            "plugins/ros2dds/allow",
            serde_json::json!({
                "publishers": a, "subscribers": a,
                "service_servers": a, "service_clients": a,
                "action_servers": a, "action_clients": a,
            }),
        );
    }

    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("tokio runtime");
    rt.block_on(async move {
        zenoh::init_log_from_env_or("z=info");
        tracing::info!(
            "knowmesh-ros2dds-bridge: zenoh-plugin-ros2dds {}",
            zenoh_plugin_ros2dds::ROS2Plugin::PLUGIN_LONG_VERSION
        );
        let mut plugins = PluginsManager::static_plugins_only();
        plugins.declare_static_plugin::<zenoh_plugin_ros2dds::ROS2Plugin, &str>("ros2dds", true);
        let mut runtime = match RuntimeBuilder::new(config).plugins_manager(plugins).build().await {
            Ok(r) => r,
            Err(e) => {
                eprintln!("knowmesh-ros2dds-bridge: {e}");
                exit(1)
            }
        };
        if let Err(e) = runtime.start().await {
            eprintln!("knowmesh-ros2dds-bridge: failed to start zenoh runtime: {e}");
            exit(1)
        }
        eprintln!("knowmesh-ros2dds-bridge: running");
        futures::future::pending::<()>().await;
    });
}
