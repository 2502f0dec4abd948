//! `knowmesh nav2`: an agent beside a ROS 2 Nav2 robot.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use knowmesh_agent::node::AgentNode;
use knowmesh_nav2::{DdsRmw, Graph, LinkOptions, PushPolicy, RosNames, Wire};
use tokio::sync::watch;

use super::agent::{wait_for_signal, AgentCore, RobotKind};

/// Run an agent beside a ROS 2 Nav2 robot: learn from its route tracking,
/// teach its route server the fleet's travel times.
///
/// The agent is a fleet member like `knowmesh agent` (same store, mesh,
/// estimator and catch-up, and every mesh flag), whose robot is a Nav2
/// robot instead of the simulator. A second zenoh session, to the robot's
/// own router (--ros-connect), is never joined to the fleet's mesh. On it:
/// - every edge the route tracker reports completed (compute_and_track_route
///   feedback and goal status) becomes an observation, shared with the
///   fleet; edges cut short by a reroute, a cancel, an abort or a new goal
///   are not;
/// - every edge's estimated travel time, in seconds, goes to the route
///   server's DynamicEdgesScorer instance --scorer
///   (<ns>/route_server/<scorer>/adjust_edges): all edges whenever the
///   server appears, again every --push-every seconds, and in between the
///   edges whose estimate moved by more than --push-threshold.
///
/// It prints one JSON line when it exits ({"event":"exit",...}); its
/// status (agent/<id>/status, and the monitor) shows the link's state:
/// waiting, connected, pushing, wrong_hash or wrong_graph.
///
/// Examples:
///   knowmesh nav2 --id r1 --graph /opt/ros/maps/depot_graph.geojson \
///       --ros-connect tcp/127.0.0.1:7447 --ros-namespace /r1 -e tcp/fleet-host:7500
///   knowmesh nav2 --id r2 --graph depot.geojson --wire ros2dds --ros-connect tcp/127.0.0.1:7447
#[derive(Args, Debug, Clone)]
#[command(verbatim_doc_comment)]
pub struct Nav2Args {
    /// The route server's graph (its graph_filepath): a Nav2 GeoJSON route graph.
    #[arg(long, value_name = "FILE")]
    pub graph: PathBuf,
    /// The robot's zenoh router, for the ROS session (repeatable).
    #[arg(long, value_name = "ENDPOINT", default_value = "tcp/127.0.0.1:7447")]
    pub ros_connect: Vec<String>,
    /// A zenoh config file for the ROS session instead (e.g. TLS to the router).
    #[arg(long, value_name = "FILE")]
    pub ros_config: Option<PathBuf>,
    /// The robot's ROS namespace.
    #[arg(long, value_name = "NS", default_value = "/")]
    pub ros_namespace: String,
    /// The robot's ROS domain id (rmw_zenoh puts it in every key).
    #[arg(long, value_name = "ID", env = "ROS_DOMAIN_ID", default_value_t = 0)]
    pub ros_domain: u32,
    /// The DynamicEdgesScorer plugin instance that knowmesh feeds.
    #[arg(long, value_name = "NAME", default_value = "KnowmeshTime")]
    pub scorer: String,
    /// How ROS 2 reaches zenoh on the robot.
    #[arg(long, value_enum, default_value_t = WireArg::RmwZenoh)]
    pub wire: WireArg,
    /// zenoh-bridge-ros2dds's `namespace` setting, with --wire ros2dds.
    #[arg(long, value_name = "NS", default_value = "")]
    pub bridge_namespace: String,
    /// The DDS robot's ROS middleware, with --wire ros2dds: it decides how
    /// service requests must be framed through the bridge (with Fast DDS,
    /// ROS 2's default, the bridge cannot return replies: pushes go
    /// unacknowledged and the periodic full push repeats them).
    #[arg(long, value_enum, default_value_t = DdsRmwArg::Fastrtps)]
    pub dds_rmw: DdsRmwArg,
    /// Seconds between full pushes of every edge's cost.
    #[arg(long, value_name = "S", default_value_t = 60.0)]
    pub push_every: f64,
    /// Relative change of an edge's estimate worth a push between full ones.
    #[arg(long, value_name = "FRACTION", default_value_t = 0.05)]
    pub push_threshold: f64,
    /// A robot's source stamp further than this from its arrival here is
    /// not trusted (the robot's clock is off): such messages are timed by
    /// their arrival, counted as clock_skew in the status, and warned of once.
    #[arg(long, value_name = "S", default_value_t = knowmesh_nav2::link::DEFAULT_MAX_STAMP_SKEW.as_secs_f64())]
    pub max_stamp_skew: f64,
    /// The robot's odometry (nav_msgs/Odometry), relative to --ros-namespace
    /// unless it starts with '/' (Nav2's odom_topic, `odom` by default).
    /// From its twist the agent adds up the time the robot stood still on
    /// each edge (slower than 0.02 m/s and turning slower than 0.05 rad/s,
    /// for a second or more): that held time (a person in the aisle, an
    /// e-stop) is shared as held, and the fleet learns the floor from the
    /// rest of the pass instead of a slow edge. '' turns it off: every
    /// pass is then learned whole, held 0, as is a robot whose odometry
    /// never arrives.
    #[arg(long, value_name = "TOPIC", default_value = "odom")]
    pub odom_topic: String,
    #[command(flatten)]
    pub core: AgentCore,
}

/// `--dds-rmw`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum DdsRmwArg {
    /// rmw_fastrtps_cpp (ROS 2's default).
    Fastrtps,
    /// rmw_cyclonedds_cpp.
    Cyclonedds,
}

/// `--wire`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum WireArg {
    /// ROS 2 on zenoh (rmw_zenoh): keys with domain, type and hash; attachments.
    RmwZenoh,
    /// A DDS robot behind zenoh-bridge-ros2dds.
    Ros2dds,
}

fn seconds(flag: &str, s: f64, min: f64, max: f64) -> Result<Duration> {
    if !(s.is_finite() && s >= min && s <= max) {
        bail!("--{flag} {s}: seconds between {min} and {max}");
    }
    Ok(Duration::from_secs_f64(s))
}

/// Every flag checked, the graph loaded: what to run.
fn prepare(args: &Nav2Args) -> Result<(Graph, LinkOptions)> {
    let graph = Graph::load(&args.graph).with_context(|| "--graph")?;
    for w in graph.warnings() {
        tracing::warn!("{}: {w}", args.graph.display());
    }
    let node_name = format!("knowmesh_{}", args.core.id.replace('-', "_"));
    let names = RosNames::new(&args.ros_namespace, &args.scorer, &node_name)?
        .with_odom(&args.odom_topic)
        .with_context(|| "--odom-topic")?;
    let wire = match args.wire {
        WireArg::RmwZenoh => Wire::RmwZenoh {
            domain: args.ros_domain,
        },
        WireArg::Ros2dds => Wire::Ros2Dds {
            bridge_namespace: args.bridge_namespace.trim_matches('/').to_string(),
            server: match args.dds_rmw {
                DdsRmwArg::Fastrtps => DdsRmw::FastRtps,
                DdsRmwArg::Cyclonedds => DdsRmw::CycloneDds,
            },
        },
    };
    if args.ros_domain > 232 {
        bail!(
            "--ros-domain {}: ROS domain ids are 0 to 232",
            args.ros_domain
        );
    }
    if !(args.push_threshold.is_finite() && (0.0..=10.0).contains(&args.push_threshold)) {
        bail!(
            "--push-threshold {}: a fraction between 0 and 10, e.g. 0.05",
            args.push_threshold
        );
    }
    let policy = PushPolicy {
        full_every: seconds("push-every", args.push_every, 1.0, 86_400.0)?,
        threshold: args.push_threshold,
        ..PushPolicy::default()
    };
    let zenoh = knowmesh_nav2::link::ros_config(args.ros_config.as_deref(), &args.ros_connect)?;
    Ok((
        graph,
        LinkOptions {
            wire,
            names,
            zenoh,
            policy,
            reply_timeout: Duration::from_secs(2),
            max_stamp_skew: seconds("max-stamp-skew", args.max_stamp_skew, 0.001, 3600.0)?,
        },
    ))
}

pub fn run(args: Nav2Args) -> Result<ExitCode> {
    let clock = args.core.check(RobotKind::Real {
        command: "knowmesh nav2",
    })?;
    let (graph, link) = prepare(&args)?;
    let map = Arc::new(graph.map().clone());
    let (opts, extras) = args.core.node_options(map, clock)?;
    super::runtime()?.block_on(async move {
        let (stop_tx, stop_rx) = watch::channel(false);
        tokio::spawn(async move {
            wait_for_signal().await;
            let _ = stop_tx.send(true);
        });
        let node = AgentNode::start_with(opts, extras)
            .await
            .context("starting the agent")?;
        let caught_up = node.catch_up().await.unwrap_or_else(|e| {
            tracing::warn!("catching up at start: {e:#}");
            0
        });
        tracing::info!(id = node.id(), caught_up, "nav2 agent up");
        let report = knowmesh_nav2::run(&node, &graph, &link, stop_rx).await;
        let status = node.status();
        node.shutdown().await;
        let report = report?;
        let line = serde_json::json!({
            "event": "exit",
            "id": status.id,
            "caught_up": caught_up,
            "stored": status.stored,
            "made": status.counters.made,
            "received": status.counters.received,
            "fetched": status.counters.fetched,
            "rejected": status.counters.rejected,
            "link": report,
        });
        super::agent::print_line(&line.to_string());
        Ok(ExitCode::SUCCESS)
    })
}
