//! The simulated robot: drives an [`AgentNode`] through its task list on
//! the fleet's clock, with the world simulator as the truth of every
//! traversal (the world's time counts from the clock's epoch).
//!
//! For each task: fetch what is missing, plan, then drive the path edge by
//! edge (the robot "takes" the world's travel time, scaled by the speedup);
//! after each edge, commit and publish the observation; replan when an edge
//! ahead now looks much slower than planned (a peer's fresh observation).

use anyhow::Result;
use ontology::{MissionTime, NodeIdx, NS_PER_S};
use protocol::status::Position;
use tokio::sync::watch;
use world::World;

use crate::node::AgentNode;

/// How the simulated robot behaves.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// Tasks to do (ports to reach).
    pub tasks: usize,
    /// Replan mid-path when the rest of the path looks this much slower than
    /// planned (ratio; `None` never replans).
    pub replan_ratio: Option<f64>,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            tasks: 5,
            replan_ratio: Some(1.3),
        }
    }
}

/// What the robot did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct DriveSummary {
    pub tasks_done: u64,
    pub tasks_total: u64,
    /// Sum of true travel times of all traversals, seconds (the actual path cost).
    pub actual_cost_s: f64,
    /// Sum of the estimated costs of the plans made, seconds.
    pub estimated_cost_s: f64,
    pub traversals: u64,
    pub replans: u64,
    pub swaps: u64,
    /// True when the run was cut short by a signal.
    pub interrupted: bool,
    /// Observations obtained by the catch-up fetch before the first plan.
    pub caught_up: u64,
    /// Tasks skipped or given up because every way to them was closed.
    pub skipped: u64,
    /// Times the robot found an edge blocked (the world's `[blocks]`) and
    /// turned back.
    pub blocked: u64,
}

/// Drives the task list. Returns early (abandoning the current edge, which
/// is then not recorded) when `stop` turns true.
pub async fn drive(
    node: &AgentNode,
    world: &World,
    opts: &SimOptions,
    mut stop: watch::Receiver<bool>,
) -> Result<DriveSummary> {
    let map = node.map().clone();
    let id = node.id().to_string();
    let mut body = world.body(&id);
    let tasks: Vec<NodeIdx> = world.tasks(&id, opts.tasks);
    let mut summary = DriveSummary {
        tasks_total: opts.tasks as u64,
        ..Default::default()
    };
    let port = node.robot();
    // After a restart the robot is where its last observation left it.
    let restart_at = match port.position() {
        Position::Node { node } if !node.is_empty() => map.node_idx(&node),
        _ => None,
    };
    let mut at = restart_at.unwrap_or_else(|| world.start_port(&id));
    port.at_node(at);
    port.report(|r| {
        r.tasks_total = opts.tasks as u64;
        r.battery_soc = Some(body.soc);
    });
    // A late joiner, or a restarted agent, catches up before its first plan.
    let caught = node.catch_up().await?;
    summary.caught_up = caught as u64;
    if caught > 0 {
        tracing::info!("caught up with {caught} observations from peers");
    }

    for &goal in &tasks {
        if *stop.borrow() {
            summary.interrupted = true;
            break;
        }
        if goal != at {
            let mut plan = match port.plan(at, goal).await {
                Ok(p) => p,
                Err(e) if is_closed(&e) => {
                    // Every way is closed: the robot does not drive into a
                    // closed aisle; the task is skipped.
                    tracing::warn!("task to {} skipped: {e}", map.node(goal).id);
                    summary.skipped += 1;
                    continue;
                }
                Err(e) => return Err(e),
            };
            summary.estimated_cost_s += plan.path.total;
            let mut i = 0;
            while i < plan.path.edges.len() {
                let edge = plan.path.edges[i];
                let started = node.now();
                let world_t = node.clock().world_s(started);
                if world.blocked(edge, world_t) {
                    // The aisle is shut: the robot tries, gives up and is
                    // back at the edge's origin; the stop is the fleet's.
                    let lost = world.scenario().blocks.detect_s;
                    let until = started + (lost * NS_PER_S as f64) as MissionTime;
                    if !wait_until(node, until, &mut stop).await {
                        summary.interrupted = true;
                        return Ok(summary);
                    }
                    summary.blocked += 1;
                    let (o, d) = map.edge_ids(edge);
                    tracing::info!("{o}->{d} is blocked: turned back");
                    port.stopped(edge, node.now(), "blocked").await?;
                    match port.replan(at, goal) {
                        Ok(p) => {
                            plan = p;
                            summary.replans += 1;
                            i = 0;
                            continue;
                        }
                        Err(e) if is_closed(&e) => {
                            tracing::warn!("task to {} given up: {e}", map.node(goal).id);
                            summary.skipped += 1;
                            break;
                        }
                        Err(e) => return Err(e),
                    }
                }
                let traversal = world.traverse(&mut body, edge, world_t);
                let finished = started + (traversal.travel_time_s * NS_PER_S as f64) as MissionTime;
                port.entered(edge, started);
                if !wait_until(node, finished, &mut stop).await {
                    // Abandon the edge: the robot stops where it is, nothing recorded.
                    summary.interrupted = true;
                    return Ok(summary);
                }
                let held = world.seen_hold_s(traversal.hold_s);
                let obs = port.left_held(edge, started, finished, held).await?;
                summary.traversals += 1;
                summary.actual_cost_s += obs.travel_time_s;
                at = map.edge(edge).dest;
                port.report(|r| r.battery_soc = Some(body.soc));
                if traversal.needs_swap {
                    let now_s = node.clock().world_s(node.now());
                    let wait = world.swap_battery(&mut body, now_s);
                    summary.swaps += 1;
                    let until = node.now() + (wait * NS_PER_S as f64) as MissionTime;
                    if !wait_until(node, until, &mut stop).await {
                        summary.interrupted = true;
                        return Ok(summary);
                    }
                    port.report(|r| r.battery_soc = Some(body.soc));
                }
                i += 1;
                let closed_ahead = plan.path.edges[i..]
                    .iter()
                    .any(|&e| port.closed(e, node.now()).is_some());
                if closed_ahead && i < plan.path.edges.len() {
                    match port.replan(at, goal) {
                        Ok(p) => {
                            plan = p;
                            summary.replans += 1;
                            i = 0;
                            continue;
                        }
                        Err(e) if is_closed(&e) => {
                            tracing::warn!("task to {} given up: {e}", map.node(goal).id);
                            summary.skipped += 1;
                            break;
                        }
                        Err(e) => return Err(e),
                    }
                }
                if let Some(ratio) = opts.replan_ratio {
                    if i < plan.path.edges.len() && ahead_is_slower(node, &plan, i, ratio) {
                        plan = port.replan(at, goal)?;
                        summary.replans += 1;
                        i = 0;
                    }
                }
            }
        }
        summary.tasks_done += 1;
        port.report(|r| r.tasks_done = summary.tasks_done);
    }
    port.report(|r| r.done = !summary.interrupted);
    port.clear_route();
    node.publish_status().await;
    Ok(summary)
}

/// Whether a plan failed because every way is closed.
fn is_closed(e: &anyhow::Error) -> bool {
    matches!(
        e.downcast_ref::<crate::brain::BrainError>(),
        Some(crate::brain::BrainError::Closed { .. })
    )
}

/// Whether the rest of the plan (from edge `i`) now looks `ratio` times slower than planned.
fn ahead_is_slower(node: &AgentNode, plan: &crate::brain::Plan, i: usize, ratio: f64) -> bool {
    let now = node.now();
    let planned: f64 = plan.path.edge_costs[i..].iter().sum();
    let port = node.robot();
    let current: f64 = plan.path.edges[i..]
        .iter()
        .map(|&e| port.estimate(e, now).mean)
        .sum();
    current > planned * ratio
}

/// Sleeps until fleet time `until`; false if `stop` turned true first.
async fn wait_until(
    node: &AgentNode,
    until: MissionTime,
    stop: &mut watch::Receiver<bool>,
) -> bool {
    loop {
        if *stop.borrow() {
            return false;
        }
        let now = node.now();
        if now >= until {
            return true;
        }
        let wall = node
            .clock()
            .wall(until - now)
            .min(std::time::Duration::from_millis(500));
        tokio::select! {
            _ = tokio::time::sleep(wall) => {}
            _ = stop.changed() => {}
        }
    }
}
