//! One run (map, seed, arm) on the discrete-event mission clock, and the grid.

use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};

use estimator::{Estimate, EstimatorConfig, EstimatorKind};
use ontology::{EdgeIdx, MissionTime, NodeIdx, NS_PER_S};
use planner::Planner;
use store::{Retention, Store};
use world::{RobotBody, World};

use crate::transport::{Fetcher, LocalMesh, ZenohMesh};
use crate::{Arm, ArmKind, ExperimentConfig, ExperimentError, Transport};
use knowmesh_agent::brain::{Brain, BrainConfig};

/// One plan a robot made, and what driving it cost.
#[derive(Debug, Clone)]
pub struct PlanRecord {
    /// Index of the robot in the fleet (the late joiner is last).
    pub robot: usize,
    pub late_joiner: bool,
    /// Plan number of this robot, from 0.
    pub index: usize,
    pub from: NodeIdx,
    pub to: NodeIdx,
    pub away: bool,
    pub departure: MissionTime,
    pub nodes: Vec<NodeIdx>,
    pub estimated_cost_s: f64,
    /// The ETA's p10-p90 interval (seconds after departure); `None` for an
    /// arm that gives none (`bound`).
    pub eta_interval: Option<(f64, f64)>,
    pub actual_cost_s: f64,
    pub oracle_cost_s: f64,
    /// The plan's deadline, seconds after departure: the experiment's
    /// deadline factor times the oracle's cost.
    pub deadline_s: f64,
    /// Times the robot found an edge of its path blocked (world `[blocks]`)
    /// and turned back, and the time that cost (not in `actual_cost_s`).
    pub blocked: u32,
    pub blocked_s: f64,
    /// Whether one odd pass that the next pass of its edge contradicted
    /// changed this plan's route (see [`ODD_HOLD_SHARE`]); `None` where it
    /// is not measured (the plain world, the `bound`, quantile planning, a
    /// robot's first plan).
    pub single_pass_flip: Option<bool>,
}

/// A traversal is an *odd pass* when it was held for at least this share
/// of its hold-free time (it took 1.5 times what its floor and robot
/// alone would have): enough to re-price an edge.
pub const ODD_HOLD_SHARE: f64 = 0.5;

/// Whether a traversal of `true_s` seconds, `hold_s` of them held, is an odd pass.
pub fn is_odd_pass(true_s: f64, hold_s: f64) -> bool {
    hold_s > 0.0 && hold_s >= ODD_HOLD_SHARE * (true_s - hold_s)
}

impl PlanRecord {
    pub fn regret(&self) -> f64 {
        if self.oracle_cost_s > 0.0 {
            self.actual_cost_s / self.oracle_cost_s - 1.0
        } else {
            0.0
        }
    }
    /// Whether the robot arrived by the plan's deadline.
    pub fn on_time(&self) -> bool {
        self.actual_cost_s <= self.deadline_s
    }
    /// Whether the actual cost fell inside the ETA's interval.
    pub fn covered(&self) -> Option<bool> {
        self.eta_interval
            .map(|(lo, hi)| lo <= self.actual_cost_s && self.actual_cost_s <= hi)
    }
    pub fn eta_error(&self) -> f64 {
        if self.actual_cost_s > 0.0 {
            (self.estimated_cost_s - self.actual_cost_s).abs() / self.actual_cost_s
        } else {
            0.0
        }
    }
}

/// One traversal: the estimate made at the plan's departure, and the truth.
#[derive(Debug, Clone)]
pub struct TraversalRecord {
    pub robot: usize,
    pub late_joiner: bool,
    /// Plan number of this robot.
    pub plan: usize,
    /// Edge number within the plan.
    pub step: usize,
    pub edge: EdgeIdx,
    pub start: MissionTime,
    pub estimate: Estimate,
    pub true_s: f64,
    pub stale: bool,
    /// Peers' observations in the robot's store at the plan's departure.
    pub known_peer_obs: usize,
    pub away: bool,
    /// Seconds of `true_s` the robot stood held (the odd-pass world; else 0).
    pub hold_s: f64,
}

/// Everything one run produced.
#[derive(Debug, Clone)]
pub struct RunResult {
    /// Index into the configured maps.
    pub map: usize,
    pub seed: u64,
    pub arm: Arm,
    pub plans: Vec<PlanRecord>,
    pub traversals: Vec<TraversalRecord>,
    /// When the late joiner joined, if there was one.
    pub late_join_at: Option<MissionTime>,
    /// What each fleet robot's estimator learned of its neighbours, at the
    /// end of the run (`spatial`; empty otherwise).
    pub strengths: Vec<Vec<estimator::ClassStrength>>,
    /// What each fleet robot's estimator learned of how long a floor's slow
    /// spell lasts (s), at the end of the run (`spatial`, once learned).
    pub event_lifetimes_s: Vec<Option<f64>>,
    /// What happened at blocked aisles (all zero in a world without).
    pub blocks: BlockTally,
    /// Observations robots took from their fetches (over the transport).
    pub fetched: u64,
}

/// What happened at blocked aisles in one run.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BlockTally {
    /// Times a robot found an edge blocked and turned back.
    pub stops: u64,
    /// Time those stops cost, seconds.
    pub lost_s: f64,
    /// Closures robots learned (two stops on an edge within the window).
    pub closures: u64,
    /// Learned closures ended early by a robot passing the edge.
    pub openings: u64,
    /// Tasks given up because every way to them was closed.
    pub skipped: u64,
    /// When the last robot finished its last task, seconds of mission time.
    pub makespan_s: f64,
}

/// One job of the grid.
#[derive(Debug, Clone, Copy)]
struct Job {
    map: usize,
    seed_idx: usize,
    arm: Arm,
}

/// Runs the whole grid; results in the order maps x seeds x arms.
/// `on_run_done` is called (from any worker) after each run.
pub fn run_experiment(
    cfg: &ExperimentConfig,
    on_run_done: &(dyn Fn() + Sync),
) -> Result<Vec<RunResult>, ExperimentError> {
    let mut worlds = Vec::new();
    for m in &cfg.maps {
        let mut per_seed = Vec::new();
        for &seed in &cfg.seeds {
            let mut sc = cfg.scenario.clone();
            sc.seed = seed;
            sc.robots = cfg.robots.len();
            sc.robot_ids = Some(cfg.robots.clone());
            sc.tasks_per_robot = cfg.plans;
            per_seed.push(Arc::new(World::new(m.map.clone(), sc)?));
        }
        worlds.push(per_seed);
    }
    let mut jobs = Vec::new();
    for map in 0..cfg.maps.len() {
        for seed_idx in 0..cfg.seeds.len() {
            for &arm in &cfg.arms {
                jobs.push(Job { map, seed_idx, arm });
            }
        }
    }
    let run_job = |job: &Job,
                   zenoh: Option<&tokio::runtime::Runtime>|
     -> Result<RunResult, ExperimentError> {
        let world = &worlds[job.map][job.seed_idx];
        let result = run_one(cfg, world, job.map, cfg.seeds[job.seed_idx], job.arm, zenoh);
        on_run_done();
        result
    };
    if cfg.transport == Transport::Zenoh {
        // Zenoh runs one at a time: each opens its own sessions, and the
        // machine's two cores are better spent on them than on two fleets.
        let rt = knowmesh_agent::runtime().map_err(|e| ExperimentError::Zenoh(e.to_string()))?;
        return jobs.iter().map(|j| run_job(j, Some(&rt))).collect();
    }
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<Result<RunResult, ExperimentError>>>> =
        Mutex::new((0..jobs.len()).map(|_| None).collect());
    let workers = cfg.workers.clamp(1, jobs.len().max(1));
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| loop {
                let i = next.fetch_add(1, Ordering::Relaxed);
                let Some(job) = jobs.get(i) else { break };
                let r = run_job(job, None);
                let failed = r.is_err();
                lock(&results)[i] = Some(r);
                if failed {
                    // Stop handing out work; the first error is reported.
                    next.store(jobs.len(), Ordering::Relaxed);
                }
            });
        }
    });
    let results = results.into_inner().unwrap_or_else(|p| p.into_inner());
    let mut out = Vec::with_capacity(jobs.len());
    for r in results {
        match r {
            Some(r) => out.push(r?),
            None => continue, // skipped after an error, which is reported below
        }
    }
    if out.len() != jobs.len() {
        // Only reachable if a worker stopped without storing its error.
        return Err(ExperimentError::Zenoh("a run did not complete".into()));
    }
    Ok(out)
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// The edge being driven.
#[derive(Debug, Clone, Copy)]
struct InFlight {
    edge: EdgeIdx,
    started: MissionTime,
    finished: MissionTime,
    travel_s: f64,
    hold_s: f64,
    needs_swap: bool,
}

/// The plan being driven.
struct Active {
    record: PlanRecord,
    edges: Vec<EdgeIdx>,
    estimates: Vec<Estimate>,
    stale: Vec<bool>,
    known_peer_obs: usize,
    next: usize,
}

struct Bot {
    id: String,
    late_joiner: bool,
    body: RobotBody,
    start: NodeIdx,
    tasks: Vec<NodeIdx>,
    quota: usize,
    done: usize,
    at: NodeIdx,
    /// `finished_at` of this robot's newest own traversal per edge.
    own_last: Vec<Option<MissionTime>>,
    own_obs: usize,
    active: Option<Active>,
    in_flight: Option<InFlight>,
    /// Found this edge blocked; turns back when it wakes.
    stopped_on: Option<EdgeIdx>,
    wake: Option<MissionTime>,
    /// What single-pass flips are measured against (the odd-pass world).
    flips: FlipWatch,
}

/// A robot's view for measuring single-pass flips: its estimator's mean of
/// every edge at its previous plan, and per edge whose newest known pass is
/// an odd one, that pass's start and the edge's estimate before it was known.
#[derive(Debug, Clone, Default)]
struct FlipWatch {
    prev: Option<(MissionTime, Vec<f64>)>,
    odd: HashMap<EdgeIdx, (MissionTime, f64)>,
}

fn secs(t: MissionTime) -> f64 {
    t as f64 / NS_PER_S as f64
}

fn brain_error(arm: &Arm) -> impl Fn(knowmesh_agent::brain::BrainError) -> ExperimentError + '_ {
    move |source| ExperimentError::Brain {
        arm: arm.label(),
        source,
    }
}

/// Runs one arm on one world.
fn run_one(
    cfg: &ExperimentConfig,
    world: &World,
    map_idx: usize,
    seed: u64,
    arm: Arm,
    zenoh: Option<&tokio::runtime::Runtime>,
) -> Result<RunResult, ExperimentError> {
    let mut sim = Sim::new(cfg, world, map_idx, seed, arm, zenoh)?;
    // The next event: earliest wake-up, ties by robot index.
    while let Some((t, i)) = sim.next_event() {
        sim.step(i, t)?;
    }
    sim.fetcher.close();
    sim.resolve_flips();
    sim.out.blocks.stops = sim.out.plans.iter().map(|p| p.blocked as u64).sum();
    sim.out.blocks.lost_s = sim.out.plans.iter().map(|p| p.blocked_s).sum();
    sim.out.late_join_at = sim.late_join_at;
    sim.out.strengths = sim.brains[..sim.n_fleet]
        .iter()
        .map(|b| lock(b).strengths())
        .collect();
    sim.out.event_lifetimes_s = sim.brains[..sim.n_fleet]
        .iter()
        .map(|b| lock(b).event_lifetime_s())
        .collect();
    Ok(sim.out)
}

/// One run in progress: the fleet's brains and simulated robots.
struct Sim<'a> {
    cfg: &'a ExperimentConfig,
    world: &'a World,
    arm: Arm,
    brains: Vec<Arc<Mutex<Brain>>>,
    fetcher: Box<dyn Fetcher + 'a>,
    bots: Vec<Bot>,
    /// Robots of the fleet proper (the late joiner, if any, comes after them).
    n_fleet: usize,
    stale_after: MissionTime,
    plan_quantile: Option<f64>,
    deadline_factor: f64,
    late_join_at: Option<MissionTime>,
    planner: Planner,
    oracle: Planner,
    /// Odd passes driven so far, by (robot id, start): what a store's
    /// observation is looked up in (measuring single-pass flips only).
    odd_passes: HashSet<(String, MissionTime)>,
    /// Plans (index into `out.plans` once pushed: robot, plan number) whose
    /// route one odd pass changed, with that pass (edge, start).
    flips: Vec<((usize, usize), EdgeIdx, MissionTime)>,
    /// Plans (robot, plan number) whose flips were measured.
    flips_measured: HashSet<(usize, usize)>,
    /// Whether single-pass flips are measured in this run.
    measure_flips: bool,
    out: RunResult,
}

impl<'a> Sim<'a> {
    fn new(
        cfg: &'a ExperimentConfig,
        world: &'a World,
        map_idx: usize,
        seed: u64,
        arm: Arm,
        zenoh: Option<&'a tokio::runtime::Runtime>,
    ) -> Result<Sim<'a>, ExperimentError> {
        let map = world.map_arc().clone();
        let mut ids = cfg.robots.clone();
        if cfg.late_joiner {
            ids.push(late_joiner_id(&cfg.robots));
        }
        let brains = ids
            .iter()
            .map(|id| brain(world, arm, id).map(|b| Arc::new(Mutex::new(b))))
            .collect::<Result<Vec<_>, _>>()?;
        let fetcher: Box<dyn Fetcher> = match (zenoh, arm.sharing) {
            // Without sharing nobody ever fetches: no sessions to open.
            (Some(rt), true) => Box::new(ZenohMesh::open(rt, &ids, &brains)?),
            _ => Box::new(LocalMesh),
        };
        let n_fleet = cfg.robots.len();
        let mut bots: Vec<Bot> = ids
            .iter()
            .enumerate()
            .map(|(i, id)| Bot::new(cfg, world, id, i >= n_fleet))
            .collect();
        let mut late_join_at = None;
        if cfg.late_joiner && cfg.plans / 2 == 0 {
            late_join_at = Some(0);
            bots[n_fleet].wake = Some(0);
        }
        Ok(Sim {
            cfg,
            world,
            arm,
            brains,
            fetcher,
            bots,
            n_fleet,
            stale_after: (cfg.stale_after_s * NS_PER_S as f64) as MissionTime,
            plan_quantile: cfg.plan_quantile,
            deadline_factor: cfg.deadline_factor,
            late_join_at,
            planner: Planner::new(&map),
            oracle: Planner::new(&map),
            odd_passes: HashSet::new(),
            flips: Vec::new(),
            flips_measured: HashSet::new(),
            measure_flips: world.scenario().passes.odd
                && cfg.plan_quantile.is_none()
                && matches!(arm.kind, ArmKind::Estimator(_)),
            out: RunResult {
                map: map_idx,
                seed,
                arm,
                plans: Vec::new(),
                traversals: Vec::new(),
                late_join_at: None,
                strengths: Vec::new(),
                event_lifetimes_s: Vec::new(),
                blocks: BlockTally::default(),
                fetched: 0,
            },
        })
    }

    /// The earliest wake-up, ties by robot index.
    fn next_event(&self) -> Option<(MissionTime, usize)> {
        self.bots
            .iter()
            .enumerate()
            .filter_map(|(i, b)| b.wake.map(|w| (w, i)))
            .min()
    }

    /// Robot `i` wakes at `t`: it finishes the edge it drove, then drives
    /// the next one, or ends its plan and makes the next.
    fn step(&mut self, i: usize, t: MissionTime) -> Result<(), ExperimentError> {
        if let Some(edge) = self.bots[i].stopped_on.take() {
            self.turn_back(i, edge, t)?;
        } else if self.finish_edge(i, t)? {
            return Ok(()); // waiting for a battery swap
        }
        let bot = &mut self.bots[i];
        if bot.active.as_ref().is_some_and(|a| a.next < a.edges.len()) {
            start_edge(self.world, bot, t, &mut self.out.traversals);
            return Ok(());
        }
        self.end_plan(i, t);
        let bot = &mut self.bots[i];
        if bot.done >= bot.quota {
            bot.wake = None;
            self.out.blocks.makespan_s = self.out.blocks.makespan_s.max(secs(t));
            return Ok(());
        }
        self.plan(i, t)
    }

    /// Robot `i` found `edge` blocked and is back at its origin at `t`: the
    /// stop is the brain's (two of the same cause close the edge), then the
    /// robot plans again from there to the same goal; if every way is
    /// closed the task is given up.
    fn turn_back(
        &mut self,
        i: usize,
        edge: EdgeIdx,
        t: MissionTime,
    ) -> Result<(), ExperimentError> {
        let err = brain_error(&self.arm);
        self.pull_closures(i, t)?;
        let issued = lock(&self.brains[i])
            .robot_stopped(edge, t, "blocked")
            .map_err(&err)?;
        self.out.blocks.closures += issued
            .iter()
            .filter(|(c, _, _)| c.action == protocol::closure::Action::Close)
            .count() as u64;
        let bot = &mut self.bots[i];
        let Some(a) = bot.active.as_mut() else {
            return Ok(());
        };
        let goal = a.record.to;
        let replanned = {
            let mut b = lock(&self.brains[i]);
            match self.plan_quantile {
                Some(q) => b.plan_quantile(bot.at, goal, t, q),
                None => b.plan(bot.at, goal, t),
            }
        };
        match replanned {
            Ok(plan) => {
                a.stale = plan
                    .path
                    .edges
                    .iter()
                    .map(|&e| {
                        bot.own_last[e as usize]
                            .is_none_or(|l| t.saturating_sub(l) > self.stale_after)
                    })
                    .collect();
                a.edges = plan.path.edges;
                a.estimates = plan.estimates;
                a.next = 0;
            }
            Err(knowmesh_agent::brain::BrainError::Closed { .. }) => {
                // Nothing left to drive: the plan ends here, given up.
                a.edges.truncate(a.next);
                self.out.blocks.skipped += 1;
            }
            Err(e) => return Err(err(e)),
        }
        bot.wake = Some(t);
        Ok(())
    }

    /// With shared closures, robot `i` takes every stop and closure its
    /// peers hold (what a `closure/**` fetch brings).
    fn pull_closures(&self, i: usize, t: MissionTime) -> Result<(), ExperimentError> {
        if !self.arm.closures {
            return Ok(());
        }
        for (j, peer) in self.brains.iter().enumerate() {
            if j == i {
                continue;
            }
            let replies = lock(peer).closure_replies();
            let mut me = lock(&self.brains[i]);
            for (key, payload, _) in replies {
                me.accept_closure_raw(&key, &payload, t, knowmesh_agent::brain::Source::Fetch)
                    .map_err(brain_error(&self.arm))?;
            }
        }
        Ok(())
    }

    /// Records the edge robot `i` just finished driving (its own
    /// observation, committed to its store); returns whether it now waits
    /// for a battery swap.
    fn finish_edge(&mut self, i: usize, t: MissionTime) -> Result<bool, ExperimentError> {
        let bot = &mut self.bots[i];
        let Some(f) = bot.in_flight.take() else {
            return Ok(false);
        };
        {
            let mut b = lock(&self.brains[i]);
            let held = self.world.seen_hold_s(f.hold_s);
            b.record_own_held(f.edge, f.started, f.finished, f.travel_s, held)
                .map_err(brain_error(&self.arm))?;
            // A learned closure of the edge ends: it was driven.
            if b.robot_passed(f.edge, f.finished)
                .map_err(brain_error(&self.arm))?
                .is_some()
            {
                self.out.blocks.openings += 1;
            }
        }
        bot.own_last[f.edge as usize] = Some(f.finished);
        bot.own_obs += 1;
        if self.measure_flips && is_odd_pass(f.travel_s, f.hold_s) {
            self.odd_passes.insert((bot.id.clone(), f.started));
        }
        bot.at = self.world.map().edge(f.edge).dest;
        if let Some(a) = bot.active.as_mut() {
            a.record.actual_cost_s += f.travel_s;
        }
        if f.needs_swap {
            let wait = self.world.swap_battery(&mut bot.body, secs(t));
            bot.wake = Some(t + (wait * NS_PER_S as f64) as MissionTime);
        }
        Ok(f.needs_swap)
    }

    /// Closes robot `i`'s plan once driven, and lets the late joiner in
    /// when the fleet has done half its plans.
    fn end_plan(&mut self, i: usize, t: MissionTime) {
        let bot = &mut self.bots[i];
        let Some(a) = bot.active.take() else { return };
        self.out.plans.push(a.record);
        bot.done += 1;
        let late_joiner = bot.late_joiner;
        let half = self.cfg.plans / 2;
        let fleet = &self.bots[..self.n_fleet];
        if self.cfg.late_joiner
            && self.late_join_at.is_none()
            && !late_joiner
            && fleet.iter().all(|b| b.done >= half)
        {
            self.late_join_at = Some(t);
            let late = &mut self.bots[self.n_fleet];
            late.body = self.world.body_powered_on(&late.id, secs(t));
            late.wake = Some(t);
        }
    }

    /// Robot `i` fetches what it misses, plans its next task departing at
    /// `t`, and starts driving it.
    fn plan(&mut self, i: usize, t: MissionTime) -> Result<(), ExperimentError> {
        let err = brain_error(&self.arm);
        let brain = &self.brains[i];
        let bot = &self.bots[i];
        let goal = bot.tasks[bot.done];
        let from = if bot.done == 0 { bot.start } else { bot.at };
        let params = lock(brain).fetch_params(t);
        if let Some(p) = params {
            self.out.fetched += self.fetcher.fetch(i, &self.brains, &p, t)? as u64;
            lock(brain).fetch_done(&p);
        }
        self.pull_closures(i, t)?;
        let (world, brain) = (self.world, &self.brains[i]);
        let bot = &mut self.bots[i];
        let mut b = lock(brain);
        let known_peer_obs = b.store().len().saturating_sub(bot.own_obs);
        let (path, estimates, eta_interval) = match self.arm.kind {
            ArmKind::Estimator(_) => {
                let plan = match self.plan_quantile {
                    Some(q) => b.plan_quantile(from, goal, t, q),
                    None => b.plan(from, goal, t),
                };
                let plan = match plan {
                    Err(knowmesh_agent::brain::BrainError::Closed { .. }) => {
                        // Every way to the goal is closed: the task is
                        // given up, the robot stays and takes the next.
                        drop(b);
                        self.out.blocks.skipped += 1;
                        bot.done += 1;
                        bot.at = from;
                        bot.wake = Some(t);
                        return Ok(());
                    }
                    other => other.map_err(&err)?,
                };
                let interval = Some((plan.eta.p10_s, plan.eta.p90_s));
                if self.measure_flips {
                    let found = single_pass_flips(
                        &mut b,
                        &mut self.planner,
                        &self.odd_passes,
                        &mut bot.flips,
                        (from, goal),
                        t,
                    )
                    .map_err(|e| err(e.into()))?;
                    if let Some(found) = found {
                        let key = (i, bot.done);
                        self.flips_measured.insert(key);
                        self.flips
                            .extend(found.into_iter().map(|(e, at)| (key, e, at)));
                    }
                }
                (plan.path, plan.estimates, interval)
            }
            ArmKind::Bound => {
                // Keep the (unused) estimator's queue from growing.
                let _ = b.estimate(0, t);
                let (path, estimates) =
                    bound_plan(world, &b, &mut self.planner, &bot.body, from, goal, t)
                        .map_err(|e| err(e.into()))?;
                (path, estimates, None)
            }
        };
        drop(b);
        // The mean ETA, also when the path was chosen on quantiles.
        let estimated_cost_s = match (self.arm.kind, self.plan_quantile) {
            (ArmKind::Estimator(_), Some(_)) => estimates.iter().map(|e| e.mean).sum(),
            _ => path.total,
        };
        let body = &bot.body;
        let oracle_cost = self
            .oracle
            .dijkstra(from, goal, |e| world.expected_time(body, e, secs(t)))
            .map_err(|e| err(e.into()))?
            .total;
        let stale = path
            .edges
            .iter()
            .map(|&e| {
                bot.own_last[e as usize].is_none_or(|l| t.saturating_sub(l) > self.stale_after)
            })
            .collect();
        let away = !world.is_home(&bot.id, from) || !world.is_home(&bot.id, goal);
        bot.active = Some(Active {
            record: PlanRecord {
                robot: i,
                late_joiner: bot.late_joiner,
                index: bot.done,
                from,
                to: goal,
                away,
                departure: t,
                nodes: path.nodes.clone(),
                estimated_cost_s,
                eta_interval,
                actual_cost_s: 0.0,
                oracle_cost_s: oracle_cost,
                deadline_s: self.deadline_factor * oracle_cost,
                single_pass_flip: None,
                blocked: 0,
                blocked_s: 0.0,
            },
            edges: path.edges,
            estimates,
            stale,
            known_peer_obs,
            next: 0,
        });
        bot.at = from;
        if bot.active.as_ref().is_some_and(|a| !a.edges.is_empty()) {
            start_edge(world, bot, t, &mut self.out.traversals);
        } else {
            // Nothing to drive (cannot happen with World::tasks): done at once.
            bot.wake = Some(t);
        }
        Ok(())
    }
}

impl Sim<'_> {
    /// Marks each measured plan with whether one of the odd passes that
    /// changed its route was contradicted by the next pass of its edge (by
    /// any robot): one that is no odd pass. A pass nobody followed is not
    /// counted as contradicted.
    fn resolve_flips(&mut self) {
        if !self.measure_flips {
            return;
        }
        let mut passes: HashMap<EdgeIdx, Vec<(MissionTime, bool)>> = HashMap::new();
        for t in &self.out.traversals {
            passes
                .entry(t.edge)
                .or_default()
                .push((t.start, is_odd_pass(t.true_s, t.hold_s)));
        }
        for list in passes.values_mut() {
            list.sort_by_key(|p| p.0);
        }
        let contradicted: HashSet<(usize, usize)> = self
            .flips
            .iter()
            .filter(|(_, e, at)| {
                passes.get(e).is_some_and(|list| {
                    let next = list.partition_point(|p| p.0 <= *at);
                    list.get(next).is_some_and(|p| !p.1)
                })
            })
            .map(|(key, _, _)| *key)
            .collect();
        for p in &mut self.out.plans {
            let key = (p.robot, p.index);
            if self.flips_measured.contains(&key) {
                p.single_pass_flip = Some(contradicted.contains(&key));
            }
        }
    }
}

/// The odd passes that change a robot's route, planned `from -> to`
/// departing at `now`: each edge whose newest observation in the robot's
/// store is an odd pass (`odd`, by robot and start), such that the path on
/// the estimates now, with that edge at its estimate before that pass was
/// known (at the robot's plan before it arrived), is another path. Returns
/// the edges and their odd passes' starts; `None` on a robot's first plan.
fn single_pass_flips(
    brain: &mut Brain,
    planner: &mut Planner,
    odd: &HashSet<(String, MissionTime)>,
    watch: &mut FlipWatch,
    (from, to): (NodeIdx, NodeIdx),
    now: MissionTime,
) -> Result<Option<Vec<(EdgeIdx, MissionTime)>>, planner::PlanError> {
    let map = brain.map().clone();
    let now_costs: Vec<f64> = (0..map.edge_count() as EdgeIdx)
        .map(|e| brain.estimate(e, now).mean)
        .collect();
    let found = match watch.prev.take() {
        None => None,
        Some((since, before)) => {
            let store = brain.store();
            let mut held = HashMap::new();
            for e in 0..map.edge_count() as EdgeIdx {
                let (o, d) = map.edge_ids(e);
                let Some(newest) = store.newest(o, d, 1).into_iter().next() else {
                    continue;
                };
                if !odd.contains(&(newest.robot, newest.started_at)) {
                    continue;
                }
                let start = newest.started_at;
                let cost = match watch.odd.get(&e) {
                    Some(&(s, c)) if s == start => c,
                    // Known since the previous plan (an odd pass older than
                    // it was known then too, and is in `watch.odd`).
                    _ if newest.finished_at > since => before[e as usize],
                    _ => continue,
                };
                held.insert(e, (start, cost));
            }
            watch.odd = held;
            let mut flipped = Vec::new();
            if !watch.odd.is_empty() {
                let base = planner.dijkstra(from, to, |e| now_costs[e as usize])?.edges;
                let mut odd_edges: Vec<(&EdgeIdx, &(MissionTime, f64))> =
                    watch.odd.iter().collect();
                odd_edges.sort_by_key(|(e, _)| **e);
                for (&edge, &(start, cost)) in odd_edges {
                    let alt = planner.dijkstra(from, to, |e| {
                        if e == edge {
                            cost
                        } else {
                            now_costs[e as usize]
                        }
                    })?;
                    if alt.edges != base {
                        flipped.push((edge, start));
                    }
                }
            }
            Some(flipped)
        }
    };
    watch.prev = Some((now, now_costs));
    Ok(found)
}

/// A robot's brain for this arm: fetches ask for everything since the last
/// fetch, over the whole run.
fn brain(world: &World, arm: Arm, id: &str) -> Result<Brain, ExperimentError> {
    let kind = match arm.kind {
        ArmKind::Estimator(k) => k,
        // The bound plans on the truth; its brain only stores and fetches.
        ArmKind::Bound => EstimatorKind::Static,
    };
    let est = EstimatorConfig {
        kind,
        regression: arm.regression.unwrap_or(4),
        v0: world.scenario().v0,
        ..EstimatorConfig::default()
    };
    let mut bc = BrainConfig::new(id, est, arm.sharing);
    bc.fetch_overlap_ns = 0;
    bc.fetch_window_ns = u64::MAX;
    bc.fetch_limit = protocol::params::MAX_LIMIT;
    let store = Store::in_memory(Retention::unbounded());
    Brain::new(bc, world.map_arc().clone(), store).map_err(brain_error(&arm))
}

impl Bot {
    fn new(cfg: &ExperimentConfig, world: &World, id: &str, late: bool) -> Bot {
        let quota = if late {
            cfg.late_plans.min(cfg.plans)
        } else {
            cfg.plans
        };
        let start = world.start_port(id);
        Bot {
            id: id.to_string(),
            late_joiner: late,
            body: world.body(id),
            start,
            tasks: world.tasks(id, quota),
            quota,
            done: 0,
            at: start,
            own_last: vec![None; world.map().edge_count()],
            own_obs: 0,
            active: None,
            in_flight: None,
            stopped_on: None,
            wake: if late { None } else { Some(0) },
            flips: FlipWatch::default(),
        }
    }
}

/// Starts the next edge of the active plan at `t`.
fn start_edge(world: &World, bot: &mut Bot, t: MissionTime, log: &mut Vec<TraversalRecord>) {
    let Some(a) = bot.active.as_mut() else { return };
    let step = a.next;
    let edge = a.edges[step];
    if world.blocked(edge, secs(t)) {
        // The robot drives up, finds the aisle shut, tries, and is back at
        // the edge's origin `detect_s` later; it turns back when it wakes.
        let lost = world.scenario().blocks.detect_s;
        a.record.blocked += 1;
        a.record.blocked_s += lost;
        bot.stopped_on = Some(edge);
        bot.wake = Some(t + ((lost * NS_PER_S as f64) as MissionTime).max(1));
        return;
    }
    let tr = world.traverse(&mut bot.body, edge, secs(t));
    let finished = t + ((tr.travel_time_s * NS_PER_S as f64) as MissionTime).max(1);
    log.push(TraversalRecord {
        robot: a.record.robot,
        late_joiner: a.record.late_joiner,
        plan: a.record.index,
        step,
        edge,
        start: t,
        estimate: a.estimates[step],
        true_s: tr.travel_time_s,
        stale: a.stale[step],
        known_peer_obs: a.known_peer_obs,
        away: a.record.away,
        hold_s: tr.hold_s,
    });
    a.next += 1;
    bot.in_flight = Some(InFlight {
        edge,
        started: t,
        finished,
        travel_s: tr.travel_time_s,
        hold_s: tr.hold_s,
        needs_swap: tr.needs_swap,
    });
    bot.wake = Some(finished);
}

/// The `bound` reference: the truth as of the newest observation known.
fn bound_plan(
    world: &World,
    brain: &Brain,
    planner: &mut Planner,
    body: &RobotBody,
    from: NodeIdx,
    to: NodeIdx,
    now: MissionTime,
) -> Result<(planner::Path, Vec<Estimate>), planner::PlanError> {
    let now_s = secs(now);
    let own = body.kappa * world.speed_factor(body, now_s);
    let map = world.map();
    let store = brain.store();
    let mut cache: Vec<Option<f64>> = vec![None; map.edge_count()];
    let mut cost = |e: EdgeIdx| {
        if let Some(c) = cache[e as usize] {
            return c;
        }
        let (o, d) = map.edge_ids(e);
        let rho = store
            .newest(o, d, 1)
            .first()
            .map_or(1.0, |obs| world.floor_factor(e, secs(obs.started_at)));
        let c = world.nominal_time(e) / own * rho;
        cache[e as usize] = Some(c);
        c
    };
    let path = planner.dijkstra(from, to, &mut cost)?;
    let estimates = path
        .edges
        .iter()
        .map(|&e| Estimate {
            mean: cost(e),
            variance: 0.0,
        })
        .collect();
    Ok((path, estimates))
}

/// An id for the late joiner that no fleet robot has.
pub(crate) fn late_joiner_id(fleet: &[String]) -> String {
    let mut n = fleet.len() + 1;
    loop {
        let id = format!("r{n}");
        if !fleet.contains(&id) {
            return id;
        }
        n += 1;
    }
}
