//! The link to one Nav2 robot: a zenoh session of its own on the robot's
//! ROS graph (never joined to the fleet's mesh), which learns from the
//! route tracker's feedback and goal status (and, from the robot's
//! odometry, how long it stood held on each edge) and pushes the fleet's
//! estimates into the route server's DynamicEdgesScorer.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use knowmesh_agent::clock::{unix_now_ns, FleetClock};
use knowmesh_agent::node::AgentNode;
use ontology::{MissionTime, NodeIdx};
use protocol::status::{LinkState, RobotLinkStatus};
use tokio::sync::{mpsc, watch};
use zenoh::query::ConsolidationMode;
use zenoh::sample::SampleKind;

use crate::gaps::SeqGaps;
use crate::graph::{Graph, WrongGraph};
use crate::msgs::{
    self, DynamicEdgesRequest, DynamicEdgesResponse, FeedbackMessage, GoalStatusArray, Odometry,
};
use crate::push::{Push, PushPolicy, Pusher};
use crate::stamps::{StampCheck, Timed};
use crate::tracker::{Cut, EdgeTracker, Event, HeldRefused, Sample};
use crate::types::{DYNAMIC_EDGES, FEEDBACK_MESSAGE, GOAL_STATUS_ARRAY, HUMBLE_HASH, ODOMETRY};
use crate::wire::{gid_of, Attachment, RosNames, ServerToken, Wire};

/// How to reach and speak to the robot's ROS graph.
#[derive(Debug, Clone)]
pub struct LinkOptions {
    pub wire: Wire,
    pub names: RosNames,
    /// The ROS session's zenoh config (the robot's router).
    pub zenoh: zenoh::Config,
    pub policy: PushPolicy,
    /// How long a push waits for the server's answer.
    pub reply_timeout: Duration,
    /// A source stamp further than this from the sample's arrival is not
    /// trusted: the robot's clock is off (see [`DEFAULT_MAX_STAMP_SKEW`]).
    pub max_stamp_skew: Duration,
}

/// How far a robot's source stamps may lie from their arrival here before
/// the link times samples by arrival instead: hosts kept by chrony or NTP
/// agree within milliseconds, and the transport adds milliseconds more; a
/// few seconds is a clock that is not kept.
pub const DEFAULT_MAX_STAMP_SKEW: Duration = Duration::from_secs(5);

/// What the link did, for the agent's exit line.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LinkReport {
    pub learned: u64,
    pub cut: u64,
    pub bad_input: u64,
    /// Feedback messages that never arrived (`gaps::SeqGaps`).
    pub feedback_lost: u64,
    pub pushes: u64,
    pub push_failures: u64,
    pub unacknowledged: u64,
    /// Odometry samples taken (0 with odometry off, or none arriving; an
    /// undecodable one counts in `bad_input`).
    pub odometry: u64,
    /// Odometry samples timed by their arrival: their header stamp lay
    /// further than the skew bound from it (a simulator's clock, a clock
    /// not kept).
    pub odometry_skewed: u64,
    /// Completed edges learned with a held time above 0.
    pub held_passes: u64,
    /// Completed edges whose held time the odometry contradicted
    /// (`tracker::HeldRefused`): learned with held 0.
    pub held_refused: u64,
}

/// A ROS sample, as the callback saw it.
struct RosSample {
    key: String,
    payload: Vec<u8>,
    attachment: Option<Vec<u8>>,
    /// UNIX time it arrived (ns), for wires without a source time.
    received_unix_ns: u64,
}

enum RosInput {
    Feedback(RosSample),
    Status(RosSample),
    Odometry(RosSample),
    Token { key: String, alive: bool },
}

/// Logs at most once per interval, counting the rest.
struct Throttle {
    last: Option<Instant>,
    suppressed: u64,
}

impl Throttle {
    fn new() -> Throttle {
        Throttle {
            last: None,
            suppressed: 0,
        }
    }
    fn warn(&mut self, msg: &str) {
        let now = Instant::now();
        if self
            .last
            .is_some_and(|t| now.duration_since(t) < Duration::from_secs(2))
        {
            self.suppressed += 1;
            return;
        }
        if self.suppressed > 0 {
            tracing::warn!(
                "nav2: {msg} (and {} more since the last report)",
                self.suppressed
            );
        } else {
            tracing::warn!("nav2: {msg}");
        }
        self.last = Some(now);
        self.suppressed = 0;
    }
}

/// The route server as its tokens say.
#[derive(Debug, Default)]
struct Server {
    /// Live tokens of the service, with the hash each speaks.
    tokens: BTreeMap<String, ServerToken>,
}

impl Server {
    /// The hash to push with, or why not.
    fn usable(&self) -> Result<Option<&str>, String> {
        if self.tokens.is_empty() {
            return Ok(None);
        }
        for t in self.tokens.values() {
            if let ServerToken::Hash(h) = t {
                if h.is_empty() || h == DYNAMIC_EDGES.hash || h == HUMBLE_HASH {
                    return Ok(Some(h));
                }
            }
        }
        let seen: Vec<String> = self
            .tokens
            .values()
            .map(|t| match t {
                ServerToken::Hash(h) => format!("{} {h}", DYNAMIC_EDGES.name),
                ServerToken::WrongType(ty) => ty.clone(),
            })
            .collect();
        Err(format!(
            "the route server's adjust_edges speaks {}, knowmesh speaks {} {}: \
             another ROS distribution or Nav2 version; no costs pushed",
            seen.join(", "),
            DYNAMIC_EDGES.name,
            DYNAMIC_EDGES.hash
        ))
    }
}

/// Runs the link until `stop` turns true.
pub async fn run(
    node: &AgentNode,
    graph: &Graph,
    opts: &LinkOptions,
    mut stop: watch::Receiver<bool>,
) -> Result<LinkReport> {
    let session = zenoh::open(opts.zenoh.clone())
        .await
        .map_err(|e| anyhow::anyhow!("cannot open the ROS zenoh session: {e}"))?;
    let zid = session.zid().to_string();
    let mut tokens = Vec::new();
    for key in opts.wire.own_tokens(&opts.names, &zid) {
        tokens.push(
            session
                .liveliness()
                .declare_token(key.clone())
                .await
                .map_err(|e| anyhow::anyhow!("ROS liveliness token {key}: {e}"))?,
        );
    }
    let client_gid = opts
        .wire
        .own_tokens(&opts.names, &zid)
        .last()
        .map(|t| gid_of(t))
        .unwrap_or_default();
    let (tx, mut rx) = mpsc::channel::<RosInput>(4096);
    let dropped = Arc::new(AtomicU64::new(0));
    let _subs = subscribe(&session, opts, tx, dropped.clone()).await?;

    let clock = node.clock();
    let mut link = Link {
        node,
        graph,
        opts,
        clock,
        // Edges entered before now were entered before we watched, but a
        // robot's stamps are trusted this far off our clock.
        tracker: EdgeTracker::watching_since(
            clock.at(unix_now_ns().saturating_sub(opts.max_stamp_skew.as_nanos() as u64)),
        ),
        stamps: StampCheck::new(opts.max_stamp_skew),
        feedback_gaps: SeqGaps::default(),
        odom_stamps: StampCheck::new(opts.max_stamp_skew),
        odo: OdoCounts::default(),
        pusher: Pusher::new(opts.policy),
        server: Server::default(),
        status: RobotLinkStatus {
            kind: "nav2".into(),
            state: LinkState::Waiting,
            ..Default::default()
        },
        wrong_graph: None,
        checked_route: (Vec::new(), Vec::new()),
        throttle: Throttle::new(),
        seq: 0,
        client_gid,
        retry_at: None,
        backoff: Duration::from_millis(500),
    };
    link.report();
    let mut tick = tokio::time::interval(Duration::from_millis(250));
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        // Odometry comes tens of times a second and changes the status only
        // when a sample is bad: the status is not republished for the rest.
        let mut quiet = false;
        tokio::select! {
            input = rx.recv() => match input {
                Some(RosInput::Feedback(s)) => link.feedback(s).await,
                Some(RosInput::Status(s)) => link.goal_status(s).await,
                Some(RosInput::Odometry(s)) => {
                    let bad = link.status.bad_input;
                    link.odometry(s);
                    quiet = link.status.bad_input == bad;
                }
                Some(RosInput::Token { key, alive }) => link.token(&key, alive),
                None => break,
            },
            _ = tick.tick() => link.maybe_push(&session).await,
            _ = stop.changed() => if *stop.borrow() { break },
        }
        let lost = dropped.swap(0, Ordering::Relaxed);
        if lost > 0 {
            link.status.bad_input += lost;
            link.throttle.warn(&format!(
                "{lost} ROS messages dropped: the link fell behind"
            ));
            quiet = false;
        }
        if !quiet {
            link.report();
        }
    }
    drop(tokens);
    if let Err(e) = tokio::time::timeout(Duration::from_secs(3), session.close()).await {
        tracing::warn!("closing the ROS session timed out: {e}");
    }
    let s = &link.status;
    Ok(LinkReport {
        learned: s.learned,
        cut: s.cut,
        bad_input: s.bad_input,
        feedback_lost: s.feedback_lost,
        pushes: s.pushes,
        push_failures: s.push_failures,
        unacknowledged: s.unacknowledged,
        odometry: link.odo.taken,
        odometry_skewed: link.odom_stamps.skewed,
        held_passes: link.odo.held_passes,
        held_refused: link.odo.held_refused,
    })
}

/// Subscribes to the feedback, the goal status, the odometry (when read)
/// and the server's tokens; each callback copies what it needs and hands
/// it over without blocking.
async fn subscribe(
    session: &zenoh::Session,
    opts: &LinkOptions,
    tx: mpsc::Sender<RosInput>,
    dropped: Arc<AtomicU64>,
) -> Result<Vec<zenoh::pubsub::Subscriber<()>>> {
    let mut subs = Vec::new();
    let sample = |s: &zenoh::sample::Sample| RosSample {
        key: s.key_expr().as_str().to_string(),
        payload: s.payload().to_bytes().into_owned(),
        attachment: s.attachment().map(|a| a.to_bytes().into_owned()),
        received_unix_ns: unix_now_ns(),
    };
    #[derive(Clone, Copy)]
    enum Kind {
        Feedback,
        Status,
        Odometry,
    }
    let mut keys = vec![
        (opts.wire.feedback_subscription(&opts.names), Kind::Feedback),
        (opts.wire.status_subscription(&opts.names), Kind::Status),
    ];
    if let Some(key) = opts.wire.odometry_subscription(&opts.names) {
        keys.push((key, Kind::Odometry));
    }
    for (key, kind) in keys {
        let (tx, dropped) = (tx.clone(), dropped.clone());
        subs.push(
            session
                .declare_subscriber(key.clone())
                .callback(move |s| {
                    let s = sample(&s);
                    let input = match kind {
                        Kind::Feedback => RosInput::Feedback(s),
                        Kind::Status => RosInput::Status(s),
                        Kind::Odometry => RosInput::Odometry(s),
                    };
                    if tx.try_send(input).is_err() {
                        dropped.fetch_add(1, Ordering::Relaxed);
                    }
                })
                .await
                .map_err(|e| anyhow::anyhow!("ROS subscriber {key}: {e}"))?,
        );
    }
    let space = opts.wire.token_space();
    subs.push(
        session
            .liveliness()
            .declare_subscriber(space.clone())
            .history(true)
            .callback(move |s| {
                let input = RosInput::Token {
                    key: s.key_expr().as_str().to_string(),
                    alive: s.kind() == SampleKind::Put,
                };
                // Tokens are rare and must not be lost: wait for room off
                // zenoh's thread rather than drop one.
                if let Err(mpsc::error::TrySendError::Full(input)) = tx.try_send(input) {
                    let tx = tx.clone();
                    tokio::spawn(async move {
                        let _ = tx.send(input).await;
                    });
                }
            })
            .await
            .map_err(|e| anyhow::anyhow!("ROS liveliness subscriber {space}: {e}"))?,
    );
    Ok(subs)
}

struct Link<'a> {
    node: &'a AgentNode,
    graph: &'a Graph,
    opts: &'a LinkOptions,
    clock: FleetClock,
    tracker: EdgeTracker,
    /// Which clock times each message: its stamp or its arrival.
    stamps: StampCheck,
    /// Feedback messages that never arrived.
    feedback_gaps: SeqGaps,
    /// The same for odometry's header stamps (a simulator may stamp them
    /// on its own clock, which must not flip the feedback's).
    odom_stamps: StampCheck,
    odo: OdoCounts,
    pusher: Pusher,
    server: Server,
    status: RobotLinkStatus,
    wrong_graph: Option<WrongGraph>,
    /// The route last checked against the graph, as its edge and node ids
    /// (feedback repeats it many times a second).
    checked_route: (Vec<u16>, Vec<u16>),
    throttle: Throttle,
    seq: i64,
    client_gid: [u8; 16],
    /// A push that got no answer is tried again then.
    retry_at: Option<Instant>,
    backoff: Duration,
}

/// What the link made of the robot's odometry.
#[derive(Debug, Default)]
struct OdoCounts {
    taken: u64,
    held_passes: u64,
    held_refused: u64,
    /// Whether the link said that an edge completed with no odometry seen.
    warned_none: bool,
}

/// Longest wait before retrying an unanswered push.
const BACKOFF_MAX: Duration = Duration::from_secs(30);

impl Link<'_> {
    /// Publishes the link's state in the agent's status.
    fn report(&self) {
        let link = RobotLinkStatus {
            odometry: self.odo.taken,
            held_passes: self.odo.held_passes,
            ..self.status.clone()
        };
        self.node.robot().report(|r| r.link = Some(link));
    }

    fn bad(&mut self, what: &str) {
        self.status.bad_input += 1;
        self.throttle.warn(what);
    }

    /// The time a sample was sent: its attachment's source stamp on
    /// rmw_zenoh (the robot's clock), unless that lies further than
    /// `max_stamp_skew` from its arrival; else its arrival here. With the
    /// attachment, on rmw_zenoh.
    fn sent_at(&mut self, s: &RosSample) -> Option<(MissionTime, Option<Attachment>)> {
        let arrived = s.received_unix_ns;
        if !self.opts.wire.has_attachments() {
            return Some((self.clock.at(arrived), None));
        }
        let attachment = match Attachment::decode(s.attachment.as_deref()) {
            Ok(a) => a,
            Err(e) => {
                self.bad(&format!("{}: {e}", s.key));
                return None;
            }
        };
        let stamp = attachment.source_timestamp as u64;
        let timed = self.stamps.time(stamp, arrived);
        if let Timed::ByArrival {
            offset_s,
            first: true,
            ..
        } = timed
        {
            tracing::warn!(
                "nav2: the robot's stamps are {offset_s:+.1} s off this host's clock (more than \
                 --max-stamp-skew {:?}): its messages are timed by their arrival here instead; \
                 keep both clocks with chrony or NTP",
                self.opts.max_stamp_skew
            );
        }
        self.status.clock_skew = self.stamps.skewed;
        self.status.clock_skew_s = self.stamps.last_offset_s;
        Some((self.clock.at(timed.at()), Some(attachment)))
    }

    /// Counts the feedback messages missing before this one, and says so.
    fn note_feedback_seq(&mut self, key: &str, a: &Attachment) {
        let missed = self.feedback_gaps.note(a.gid, a.sequence_number);
        if missed == 0 {
            return;
        }
        self.status.feedback_lost = self.feedback_gaps.lost;
        self.throttle.warn(&format!(
            "{missed} route-tracking feedback message(s) before #{} on {key} never arrived \
             ({} in all; rmw_zenoh publishes feedback with zenoh's Drop, and the robot's \
             host, this one or the network between fell behind): the edges around them are \
             cut, not learned",
            a.sequence_number, self.feedback_gaps.lost
        ));
    }

    fn hash_checked(&mut self, s: &RosSample, ty: &crate::types::RosType) -> bool {
        match self.opts.wire.hash_of_key(&s.key) {
            Some(h) if !Wire::hash_ok(h, ty) => {
                self.bad(&format!(
                    "{}: type hash {h} is not {}'s {} (another ROS distribution?): ignored",
                    s.key, ty.name, ty.hash
                ));
                false
            }
            _ => true,
        }
    }

    async fn feedback(&mut self, s: RosSample) {
        if self.wrong_graph.is_some() || !self.hash_checked(&s, &FEEDBACK_MESSAGE) {
            return;
        }
        let Some((at, attachment)) = self.sent_at(&s) else {
            return;
        };
        if let Some(a) = &attachment {
            self.note_feedback_seq(&s.key, a);
        }
        let msg: FeedbackMessage = match msgs::decode(&s.payload) {
            Ok(m) => m,
            Err(e) => return self.bad(&format!("{}: feedback {e}", s.key)),
        };
        let r = &msg.feedback.route;
        let route = (
            r.edges.iter().map(|e| e.edgeid).collect::<Vec<u16>>(),
            r.nodes.iter().map(|n| n.nodeid).collect::<Vec<u16>>(),
        );
        if route != self.checked_route {
            if let Err(wrong) = self.graph.check_route(&msg.feedback.route) {
                tracing::error!(
                    "nav2: the robot's route is not this agent's graph ({}): {wrong}; \
                     learning and pushing stop (start knowmesh nav2 with the route \
                     server's own graph_filepath)",
                    self.graph.map().name()
                );
                self.status.state = LinkState::WrongGraph;
                self.status.detail = Some(wrong.0.clone());
                self.wrong_graph = Some(wrong);
                return;
            }
            self.checked_route = route;
            self.show_route(&msg.feedback.route);
        }
        let f = &msg.feedback;
        let completion = f.current_edge_id == 0 && f.next_node_id == 0;
        let entering = !(f.rerouted || completion);
        if entering
            && self
                .graph
                .edge(f.current_edge_id, f.last_node_id, f.next_node_id)
                .is_none()
        {
            // Checked before the tracker sees it: a message the graph cannot
            // have must not move the goal or the edge being driven.
            return self.bad(&format!(
                "feedback names edge {} from node {} to {}, which the graph does not have",
                f.current_edge_id, f.last_node_id, f.next_node_id
            ));
        }
        let events = self.tracker.feedback(msg.goal_id, &msg.feedback, at);
        self.apply(events).await;
    }

    /// One odometry sample: timed by its header stamp (when within
    /// `max_stamp_skew` of its arrival, else by its arrival), standing
    /// still or not by the tracker's rules, and handed to the tracker.
    fn odometry(&mut self, s: RosSample) {
        if self.wrong_graph.is_some() || !self.hash_checked(&s, &ODOMETRY) {
            return;
        }
        let msg: Odometry = match msgs::decode(&s.payload) {
            Ok(m) => m,
            Err(e) => return self.bad(&format!("{}: odometry {e}", s.key)),
        };
        let timed = self
            .odom_stamps
            .time(msg.header.stamp.unix_ns(), s.received_unix_ns);
        if let Timed::ByArrival {
            offset_s,
            first: true,
            ..
        } = timed
        {
            tracing::warn!(
                "nav2: the robot's odometry is stamped {offset_s:+.1} s off this host's clock \
                 (more than --max-stamp-skew {:?}; a simulator's clock, use_sim_time?): odometry \
                 is timed by its arrival here instead",
                self.opts.max_stamp_skew
            );
        }
        let at = self.clock.at(timed.at());
        let t = &msg.twist.twist;
        let still = self
            .tracker
            .rules()
            .still(t.linear.x, t.linear.y, t.angular.z);
        if self.tracker.odometry(at, still) == Sample::Taken {
            self.odo.taken += 1;
            if self.odo.taken == 1 {
                tracing::info!(
                    "nav2: odometry arriving on {}: the time the robot stands held on an edge is \
                     learned as held, not as a slow floor",
                    s.key
                );
            }
        }
    }

    async fn goal_status(&mut self, s: RosSample) {
        if self.wrong_graph.is_some() || !self.hash_checked(&s, &GOAL_STATUS_ARRAY) {
            return;
        }
        if self.opts.wire.has_attachments() && self.sent_at(&s).is_none() {
            return;
        }
        match msgs::decode::<GoalStatusArray>(&s.payload) {
            Ok(array) => {
                let events = self.tracker.status(&array);
                self.apply(events).await;
            }
            Err(e) => self.bad(&format!("{}: status {e}", s.key)),
        }
    }

    /// The route in the agent's status: its nodes, and its goal.
    fn show_route(&self, route: &msgs::Route) {
        let nodes: Vec<NodeIdx> = route
            .nodes
            .iter()
            .filter_map(|n| self.node_idx(n.nodeid))
            .collect();
        self.node.robot().follow(&nodes);
    }

    /// The agent's node of a Nav2 node id.
    fn node_idx(&self, nav2_id: u16) -> Option<NodeIdx> {
        self.node.map().node_idx(self.graph.node_id(nav2_id)?)
    }

    async fn apply(&mut self, events: Vec<Event>) {
        for e in events {
            match e {
                Event::Entered {
                    edge_id,
                    start,
                    end,
                    at,
                } => match self.graph.edge(edge_id, start, end) {
                    Some(edge) => self.node.robot().entered(edge, at),
                    None => self.bad(&format!(
                        "feedback names edge {edge_id} from node {start} to {end}, which the graph does not have"
                    )),
                },
                Event::Completed(c) => {
                    let Some(edge) = self.graph.edge(c.edge_id, c.start, c.end) else {
                        continue; // refused when entered
                    };
                    if let Some(why) = c.held_refused {
                        self.odo.held_refused += 1;
                        let (what, held_ns) = match why {
                            HeldRefused::NotLessThanTravel { held_ns } => {
                                ("stood still for the whole pass", held_ns)
                            }
                            HeldRefused::NeverMoved { held_ns } => {
                                ("never moved on it", held_ns)
                            }
                        };
                        self.throttle.warn(&format!(
                            "edge {}: the odometry says the robot {what} ({:.2} s held of {:.2} s), \
                             which the route tracker contradicts (a frozen odometry, or another \
                             robot's topic?): learned with held 0",
                            c.edge_id,
                            held_ns as f64 / 1e9,
                            c.left_at.saturating_sub(c.entered_at) as f64 / 1e9
                        ));
                    }
                    if self.odo.taken == 0 && !self.odo.warned_none {
                        if let Some(topic) = &self.opts.names.odom {
                            self.odo.warned_none = true;
                            tracing::warn!(
                                "nav2: edge {} completed and no odometry has arrived on {topic}: \
                                 the time the robot stands held counts as driving; name its \
                                 topic with --odom-topic (Nav2's odom_topic), or turn this off \
                                 with --odom-topic ''",
                                c.edge_id
                            );
                        }
                    }
                    let held_s = c.held_ns as f64 / 1e9;
                    match self
                        .node
                        .robot()
                        .left_held(edge, c.entered_at, c.left_at, held_s)
                        .await
                    {
                        Ok(obs) => {
                            self.status.learned += 1;
                            if obs.held_s > 0.0 {
                                self.odo.held_passes += 1;
                            }
                            tracing::info!(
                                "nav2: edge {} ({} -> {}) took {:.2} s, held {:.2} s: seq {}",
                                c.edge_id,
                                obs.origin,
                                obs.dest,
                                obs.travel_time_s,
                                obs.held_s,
                                obs.seq
                            );
                        }
                        Err(e) => self.bad(&format!("edge {}: {e:#}", c.edge_id)),
                    }
                }
                Event::Cut {
                    edge_id,
                    start,
                    end,
                    why,
                } => {
                    self.status.cut += 1;
                    tracing::info!("nav2: edge {edge_id} cut short ({why:?}): not an observation");
                    // A goal aborted or rerouted on the edge: the robot was
                    // stopped there, evidence that it may be blocked.
                    let cause = match why {
                        Cut::Aborted => Some("aborted"),
                        Cut::Reroute => Some("rerouted"),
                        _ => None,
                    };
                    if let (Some(cause), Some(edge)) = (cause, self.graph.edge(edge_id, start, end)) {
                        let now = self.node.now();
                        if let Err(e) = self.node.robot().stopped(edge, now, cause).await {
                            self.bad(&format!("edge {edge_id}: the stop not shared: {e:#}"));
                        }
                    }
                }
                Event::Arrived { node } => {
                    if let Some(n) = self.node_idx(node) {
                        self.node.robot().at_node(n);
                    }
                }
            }
        }
    }

    fn token(&mut self, key: &str, alive: bool) {
        let Some(t) = self.opts.wire.server_token(&self.opts.names, key) else {
            return;
        };
        if alive {
            let fresh = !self.server.tokens.contains_key(key);
            self.server.tokens.insert(key.to_string(), t);
            if fresh {
                tracing::info!("nav2: route server up ({key}): every edge's cost goes to it");
                self.pusher.server_appeared();
                self.retry_at = None;
            }
        } else if self.server.tokens.remove(key).is_some() && self.server.tokens.is_empty() {
            tracing::warn!("nav2: route server gone ({key}); waiting for it");
        }
        if self.wrong_graph.is_some() {
            return;
        }
        match self.server.usable() {
            Ok(None) => self.set_state(LinkState::Waiting, None),
            Ok(Some(_)) => self.set_state(LinkState::Connected, None),
            Err(why) => {
                if self.status.state != LinkState::WrongHash {
                    tracing::error!("nav2: {why}");
                }
                self.set_state(LinkState::WrongHash, Some(why));
            }
        }
    }

    fn set_state(&mut self, state: LinkState, detail: Option<String>) {
        self.status.state = state;
        self.status.detail = detail;
    }

    /// Every Nav2 edge's estimate now, in the robot's seconds (a stand-in
    /// driving faster than real time runs the agent's clock as fast).
    fn costs(&self) -> Vec<msgs::EdgeCost> {
        let estimates = self.node.robot().estimate_all(self.node.now());
        let speedup = self.clock.speedup();
        self.graph.costs(|e| estimates[e as usize].mean / speedup)
    }

    /// The Nav2 edge ids closed now, as the fleet knows (an id of several
    /// edges is closed when any of them is).
    fn closed_ids(&self) -> std::collections::BTreeSet<u16> {
        let closed = self.node.robot().closed_edges(self.node.now());
        self.graph.ids_of(&closed)
    }

    async fn maybe_push(&mut self, session: &zenoh::Session) {
        if self.wrong_graph.is_some() {
            return;
        }
        let hash = match self.server.usable() {
            Ok(Some(h)) => h.to_string(),
            _ => return,
        };
        let now = Instant::now();
        if self.retry_at.is_some_and(|t| now < t) {
            return;
        }
        // Every edge's estimate is computed under the brain's lock: only
        // when a push could follow and something may have moved.
        if !self
            .pusher
            .worth_checking(now, self.node.robot().knowledge_version())
        {
            return;
        }
        if self.pusher.full_due(now) {
            // Fresh knowledge before a full push, and its costs computed
            // after (pushes arrive live; this covers what a partition or a
            // restart missed).
            if let Err(e) = self.node.fetch_missing().await {
                tracing::debug!("nav2: fetch before pushing: {e:#}");
            }
        }
        let version = self.node.robot().knowledge_version();
        let (costs, closed) = (self.costs(), self.closed_ids());
        self.pusher.checked(now, version);
        let Some(push) = self.pusher.due(now, &costs, &closed) else {
            return;
        };
        self.set_state(LinkState::Pushing, None);
        self.report();
        match self.send(session, &push, &hash).await {
            Ok(answered) => {
                self.pusher.delivered(&push, Instant::now());
                if answered {
                    self.status.pushes += 1;
                    self.status.edges_pushed += push.edges.len() as u64;
                    self.status.last_push_unix_ms = Some(unix_now_ns() / 1_000_000);
                    self.set_state(LinkState::Connected, None);
                } else {
                    // Sent, but nothing can say it arrived: the periodic full
                    // push repeats every cost.
                    self.status.unacknowledged += 1;
                    self.set_state(
                        LinkState::Connected,
                        Some(
                            "pushes are not acknowledged: zenoh-bridge-ros2dds cannot carry a \
                             Fast DDS server's reply (ros2/rmw_cyclonedds#184)"
                                .into(),
                        ),
                    );
                }
                self.retry_at = None;
                self.backoff = Duration::from_millis(500);
            }
            Err(why) => {
                self.status.push_failures += 1;
                self.retry_at = Some(Instant::now() + self.backoff);
                tracing::warn!(
                    "nav2: push of {} costs not answered ({why}); again in {:?}",
                    push.edges.len(),
                    self.backoff
                );
                self.backoff = (self.backoff * 2).min(BACKOFF_MAX);
                self.set_state(
                    LinkState::Connected,
                    Some(format!("last push not answered: {why}")),
                );
            }
        }
    }

    /// One `adjust_edges` request; `Ok(true)` once the server answered
    /// success, `Ok(false)` when sent where no answer can come back.
    async fn send(
        &mut self,
        session: &zenoh::Session,
        push: &Push,
        hash: &str,
    ) -> Result<bool, String> {
        let key = self.opts.wire.service_key(&self.opts.names, hash);
        let request = DynamicEdgesRequest {
            closed_edges: push.closed.clone(),
            opened_edges: push.opened.clone(),
            adjust_edges: push.edges.clone(),
        };
        self.seq += 1;
        let attachment = Attachment {
            sequence_number: self.seq,
            source_timestamp: unix_now_ns() as i64,
            gid: self.client_gid,
        };
        let framed = self
            .opts
            .wire
            .frame_request(msgs::encode(&request), &attachment);
        let mut get = session
            .get(key.clone())
            .payload(framed.payload)
            .target(self.opts.wire.query_target())
            .consolidation(ConsolidationMode::None)
            .timeout(self.opts.reply_timeout);
        if let Some(a) = framed.attachment {
            get = get.attachment(a);
        }
        let replies = get.await.map_err(|e| format!("get {key}: {e}"))?;
        if !framed.answered {
            return Ok(false);
        }
        while let Ok(reply) = replies.recv_async().await {
            let sample = match reply.result() {
                Ok(s) => s,
                Err(e) => {
                    return Err(format!(
                        "error reply: {}",
                        String::from_utf8_lossy(&e.payload().to_bytes())
                    ))
                }
            };
            if let Some(a) = sample.attachment() {
                match Attachment::decode(Some(&a.to_bytes())) {
                    Ok(a) if a.sequence_number != self.seq => continue, // not ours
                    Ok(_) => {}
                    Err(e) => return Err(format!("reply attachment: {e}")),
                }
            }
            return match msgs::decode::<DynamicEdgesResponse>(&sample.payload().to_bytes()) {
                Ok(r) if r.success => Ok(true),
                Ok(_) => Err("the server answered success = false".into()),
                Err(e) => Err(format!("reply: {e}")),
            };
        }
        Err(format!("no reply within {:?}", self.opts.reply_timeout))
    }
}

/// The ROS session's zenoh config: peer mode, no multicast scouting, the
/// given endpoints (or a config file), no namespace. No HLC: the robot's
/// times are its messages' own stamps, and an HLC would log an error for
/// every sample of a robot whose clock runs more than 500 ms ahead.
pub fn ros_config(file: Option<&std::path::Path>, connect: &[String]) -> Result<zenoh::Config> {
    let mut config = match file {
        Some(p) => zenoh::Config::from_file(p)
            .map_err(|e| anyhow::anyhow!("ROS zenoh config {}: {e}", p.display()))?,
        None => zenoh::Config::default(),
    };
    let set = |c: &mut zenoh::Config, k: &str, v: &str| {
        c.insert_json5(k, v)
            .map_err(|e| anyhow::anyhow!("ROS zenoh config {k} = {v}: {e}"))
    };
    if file.is_none() {
        set(&mut config, "mode", "\"peer\"")?;
        set(&mut config, "scouting/multicast/enabled", "false")?;
    }
    if !connect.is_empty() {
        let v = serde_json::to_string(connect).context("endpoints")?;
        set(&mut config, "connect/endpoints", &v)?;
    }
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn server(tokens: &[(&str, ServerToken)]) -> Server {
        Server {
            tokens: tokens
                .iter()
                .map(|(k, t)| (k.to_string(), t.clone()))
                .collect(),
        }
    }

    #[test]
    fn a_server_is_pushed_to_only_when_it_speaks_our_type_or_humbles_literal() {
        assert_eq!(server(&[]).usable(), Ok(None));
        let ours = ServerToken::Hash(DYNAMIC_EDGES.hash.into());
        assert_eq!(
            server(&[("a", ours.clone())]).usable(),
            Ok(Some(DYNAMIC_EDGES.hash))
        );
        let humble = ServerToken::Hash(HUMBLE_HASH.into());
        assert_eq!(server(&[("a", humble)]).usable(), Ok(Some(HUMBLE_HASH)));
        // The bridge's tokens name the type, not a hash.
        assert_eq!(
            server(&[("a", ServerToken::Hash(String::new()))]).usable(),
            Ok(Some(""))
        );
        let other = ServerToken::Hash("RIHS01_00".into());
        let why = server(&[("a", other.clone())]).usable().unwrap_err();
        assert!(
            why.contains("RIHS01_00") && why.contains(DYNAMIC_EDGES.hash),
            "{why}"
        );
        let wrong = ServerToken::WrongType("std_srvs::srv::dds_::Empty_".into());
        assert!(server(&[("a", wrong)]).usable().is_err());
        // Two servers, one of them ours: push to ours.
        assert_eq!(
            server(&[("a", other), ("b", ours)]).usable(),
            Ok(Some(DYNAMIC_EDGES.hash))
        );
    }
}
