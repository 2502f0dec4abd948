//! The terminal face: three views of a [`FleetState`], drawn with ratatui to
//! fit an 80x24 terminal. Drawing and key handling are pure (tested with
//! ratatui's `TestBackend`); [`run`] owns the real terminal.

use crossterm::event::{KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use protocol::status::{LinkState, Position};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Cell, Paragraph, Row, Table, Tabs, Wrap};
use ratatui::Frame;

use crate::state::{clock_text, closed_line, link_line, AgentView, FleetState};

/// What the terminal shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum View {
    #[default]
    Agents,
    Edges,
    Mesh,
}

impl View {
    pub const ALL: [View; 3] = [View::Agents, View::Edges, View::Mesh];

    fn index(self) -> usize {
        View::ALL.iter().position(|v| *v == self).unwrap_or(0)
    }
    /// The next view (Tab).
    pub fn next(self) -> View {
        View::ALL[(self.index() + 1) % View::ALL.len()]
    }
    /// The previous view (Shift-Tab).
    pub fn prev(self) -> View {
        View::ALL[(self.index() + View::ALL.len() - 1) % View::ALL.len()]
    }
}

/// What a key asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Action {
    Show(View),
    Quit,
    None,
}

/// `a` agents, `e` edges, `m` mesh, Tab / Shift-Tab cycle, `q` / Esc / Ctrl-C quit.
pub fn handle_key(view: View, key: KeyEvent) -> Action {
    if key.kind == KeyEventKind::Release {
        return Action::None;
    }
    match key.code {
        KeyCode::Char('c') if key.modifiers.contains(KeyModifiers::CONTROL) => Action::Quit,
        KeyCode::Char('q') | KeyCode::Esc => Action::Quit,
        KeyCode::Char('a') => Action::Show(View::Agents),
        KeyCode::Char('e') => Action::Show(View::Edges),
        KeyCode::Char('m') => Action::Show(View::Mesh),
        KeyCode::Tab => Action::Show(view.next()),
        KeyCode::BackTab => Action::Show(view.prev()),
        _ => Action::None,
    }
}

/// Draws `view` of `state` on the whole frame.
pub fn draw(frame: &mut Frame, state: &FleetState, view: View, title: &str) {
    let [top, body, help] = Layout::vertical([
        Constraint::Length(3),
        Constraint::Min(5),
        Constraint::Length(1),
    ])
    .areas(frame.area());
    let s = state.summary();
    let map = match (state.map(), state.map_error()) {
        (Some(m), _) => m.name().to_string(),
        (None, Some(_)) => "map ?".to_string(),
        (None, None) => "map …".to_string(),
    };
    let tabs = Tabs::new(["Agents", "Edges", "Mesh"])
        .select(view.index())
        .highlight_style(Style::new().add_modifier(Modifier::BOLD | Modifier::REVERSED))
        .block(Block::bordered().title(format!(
            " {title} | {map} | {} alive {} stale {} left | {:.1} obs/s ",
            s.agents_alive, s.agents_stale, s.agents_left, s.obs_per_s
        )));
    frame.render_widget(tabs, top);
    match view {
        View::Agents => draw_agents(frame, body, state),
        View::Edges => draw_edges(frame, body, state),
        View::Mesh => draw_mesh(frame, body, state),
    }
    frame.render_widget(
        Paragraph::new(" a agents  e edges  m mesh  Tab next  q quit")
            .style(Style::new().fg(Color::DarkGray)),
        help,
    );
}

fn state_style(a: &AgentView) -> Style {
    match a.state_label() {
        "alive" => Style::new().fg(Color::Green),
        "stale" => Style::new().fg(Color::Yellow),
        "left" => Style::new().fg(Color::DarkGray),
        _ => Style::new(),
    }
}

fn position_text(p: &Position) -> String {
    match p {
        Position::Node { node } => format!("@{node}"),
        Position::Edge { origin, dest, .. } => format!("{origin}>{dest}"),
    }
}

/// Lines of the paths box: one per agent, one more per robot link.
fn path_lines(agents: &[&AgentView]) -> usize {
    agents
        .iter()
        .map(|a| 1 + a.status.as_ref().is_some_and(|s| s.robot_link.is_some()) as usize)
        .sum()
}

/// A link that works is green, one that cannot push red, the rest yellow.
fn link_style(state: LinkState) -> Style {
    if state.is_working() {
        Style::new().fg(Color::Green)
    } else if state.is_refused() {
        Style::new().fg(Color::Red)
    } else {
        Style::new().fg(Color::Yellow)
    }
}

fn draw_agents(frame: &mut Frame, area: Rect, state: &FleetState) {
    let agents: Vec<&AgentView> = state.agents().collect();
    let [table_area, paths_area] = Layout::vertical([
        Constraint::Min(4),
        Constraint::Length((path_lines(&agents) as u16).clamp(1, 8) + 2),
    ])
    .areas(area);
    let header = Row::new([
        "id", "state", "position", "batt", "task", "done", "made", "recv", "ftch", "rej",
    ])
    .style(Style::new().add_modifier(Modifier::BOLD));
    let rows = agents.iter().map(|a| {
        let st = a.status.as_ref();
        let cells = vec![
            Cell::from(a.id.clone()),
            Cell::from(a.state_label()).style(state_style(a)),
            Cell::from(st.map(|s| position_text(&s.position)).unwrap_or_default()),
            Cell::from(
                st.and_then(|s| s.battery_soc)
                    .map(|b| format!("{:.0}%", b * 100.0))
                    .unwrap_or_default(),
            ),
            Cell::from(
                st.and_then(|s| s.task.clone())
                    .unwrap_or_else(|| "-".into()),
            ),
            Cell::from(
                st.map(|s| format!("{}/{}", s.tasks_done, s.tasks_total))
                    .unwrap_or_default(),
            ),
            Cell::from(st.map(|s| s.counters.made.to_string()).unwrap_or_default()),
            Cell::from(
                st.map(|s| s.counters.received.to_string())
                    .unwrap_or_default(),
            ),
            Cell::from(
                st.map(|s| s.counters.fetched.to_string())
                    .unwrap_or_default(),
            ),
            Cell::from(
                st.map(|s| s.counters.rejected.to_string())
                    .unwrap_or_default(),
            ),
        ];
        Row::new(cells)
    });
    let widths = [
        Constraint::Length(8),
        Constraint::Length(7),
        Constraint::Length(15),
        Constraint::Length(4),
        Constraint::Length(6),
        Constraint::Length(5),
        Constraint::Length(5),
        Constraint::Length(5),
        Constraint::Length(5),
        Constraint::Length(4),
    ];
    let title = if agents.is_empty() {
        " Agents: none seen yet "
    } else {
        " Agents "
    };
    frame.render_widget(
        Table::new(rows, widths)
            .header(header)
            .column_spacing(1)
            .block(Block::bordered().title(title)),
        table_area,
    );
    let mut lines: Vec<Line> = Vec::new();
    for a in &agents {
        let Some(s) = a.status.as_ref() else {
            continue;
        };
        let est = match (s.path_estimated_s, s.path_eta_p10_s, s.path_eta_p90_s) {
            (Some(e), Some(lo), Some(hi)) => format!(" ({e:.0} s, p10-p90 {lo:.0}-{hi:.0} s)"),
            (Some(e), _, _) => format!(" ({e:.0} s)"),
            _ => String::new(),
        };
        lines.push(Line::from(vec![
            Span::styled(
                format!("{}: ", a.id),
                Style::new().add_modifier(Modifier::BOLD),
            ),
            Span::raw(if s.path.is_empty() {
                "no path".to_string()
            } else {
                s.path.join(" ")
            }),
            Span::raw(est),
            Span::styled(
                clock_text(s).map(|c| format!("  {c}")).unwrap_or_default(),
                Style::new().fg(Color::Yellow),
            ),
        ]));
        if let Some(link) = &s.robot_link {
            lines.push(Line::from(vec![
                Span::raw("  "),
                Span::styled(link_line(link), link_style(link.state)),
            ]));
        }
    }
    frame.render_widget(
        Paragraph::new(lines).block(Block::new().borders(Borders::ALL).title(" Paths ")),
        paths_area,
    );
}

/// `HH:MM:SS` of a fleet time, UTC (a simulated clock reads as its own
/// time of day).
fn time_of_day(t: u64) -> String {
    let s = (t / 1_000_000_000) % 86_400;
    format!("{:02}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

fn draw_edges(frame: &mut Frame, area: Rect, state: &FleetState) {
    let edges = state.edges_by_slowdown();
    let header = Row::new(["edge", "obs", "newest by", "@UTC", "travel", "heur", "slow"])
        .style(Style::new().add_modifier(Modifier::BOLD));
    let rows = edges.iter().map(|e| {
        let newest = e.recent.first();
        let slow = e.slowdown();
        let style = match slow {
            Some(x) if x >= 2.0 => Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
            Some(x) if x >= 1.3 => Style::new().fg(Color::Yellow),
            Some(_) => Style::new().fg(Color::Green),
            None => Style::new(),
        };
        Row::new(vec![
            Cell::from(format!("{}>{}", e.origin, e.dest)),
            Cell::from(e.total.to_string()),
            Cell::from(
                newest
                    .map(|n| format!("{}#{}", n.robot, n.seq))
                    .unwrap_or_default(),
            ),
            Cell::from(
                newest
                    .map(|n| time_of_day(n.finished_at))
                    .unwrap_or_default(),
            ),
            Cell::from(
                newest
                    .map(|n| {
                        if n.held_s > 0.0 {
                            format!("{:.1}s ({:.0}s held)", n.travel_time_s, n.held_s)
                        } else {
                            format!("{:.1}s", n.travel_time_s)
                        }
                    })
                    .unwrap_or_default(),
            ),
            Cell::from(
                e.heuristic_s
                    .map(|h| format!("{h:.1}s"))
                    .unwrap_or_else(|| "-".into()),
            ),
            Cell::from(
                slow.map(|x| format!("x{x:.2}"))
                    .unwrap_or_else(|| "-".into()),
            )
            .style(style),
        ])
    });
    let widths = [
        Constraint::Length(16),
        Constraint::Length(5),
        Constraint::Length(10),
        Constraint::Length(9),
        Constraint::Length(8),
        Constraint::Length(7),
        Constraint::Length(7),
    ];
    let title = match (edges.is_empty(), state.map_error()) {
        (true, _) => " Edges: no observation yet ".to_string(),
        (false, Some(_)) => format!(" Edges ({}), map unknown: no heuristic ", edges.len()),
        (false, None) => format!(" Edges ({}), slowest vs distance first ", edges.len()),
    };
    frame.render_widget(
        Table::new(rows, widths)
            .header(header)
            .column_spacing(1)
            .block(Block::bordered().title(title)),
        area,
    );
}

fn draw_mesh(frame: &mut Frame, area: Rect, state: &FleetState) {
    let s = state.summary();
    let kv = |k: &str, v: String| {
        Line::from(vec![
            Span::styled(
                format!("{k:<26}"),
                Style::new().add_modifier(Modifier::BOLD),
            ),
            Span::raw(v),
        ])
    };
    let mut lines = vec![
        kv(
            "agents",
            format!(
                "{} alive, {} stale, {} left",
                s.agents_alive, s.agents_stale, s.agents_left
            ),
        ),
        kv(
            "observations seen",
            format!("{} on {} edges", s.observations, s.edges_observed),
        ),
        kv("observations per second", format!("{:.2}", s.obs_per_s)),
        kv(
            "made / received / fetched",
            format!("{} / {} / {}", s.made, s.received, s.fetched),
        ),
        kv(
            "fetch queries",
            format!("{} ({:.2}/s)", s.fetches, s.fetches_per_s),
        ),
        kv("queries served", s.queries_served.to_string()),
        kv("rejected by agents", s.rejected.to_string()),
        kv("rejected by monitor", s.monitor_rejected.to_string()),
    ];
    match (&s.slowest_edge, s.slowest_slowdown) {
        (Some(e), Some(x)) => lines.push(kv("slowest edge vs distance", format!("{e} x{x:.2}"))),
        _ => lines.push(kv("slowest edge vs distance", "-".into())),
    }
    if let Some(err) = state.map_error() {
        lines.push(kv("map", err.to_string()));
    }
    let closed = state.closed();
    if closed.is_empty() {
        lines.push(kv("closed edges", "none".into()));
    }
    for c in &closed {
        lines.push(Line::from(vec![
            Span::styled(
                format!("{:<26}", "closed edge"),
                Style::new().add_modifier(Modifier::BOLD),
            ),
            Span::styled(closed_line(c), Style::new().fg(Color::Red)),
        ]));
    }
    frame.render_widget(
        Paragraph::new(lines)
            .wrap(Wrap { trim: true })
            .block(Block::bordered().title(" Mesh ")),
        area,
    );
}

/// Runs the terminal UI until a quit key, `stop` firing, or the feed ending.
pub async fn run(
    shared: std::sync::Arc<std::sync::Mutex<FleetState>>,
    title: String,
    mut stop: tokio::sync::watch::Receiver<bool>,
) -> std::io::Result<()> {
    use std::time::Duration;
    let (tx, mut keys) = tokio::sync::mpsc::channel::<KeyEvent>(64);
    let quit_reader = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let q = quit_reader.clone();
    // crossterm's reader blocks: it lives on its own thread.
    let reader = std::thread::spawn(move || {
        while !q.load(std::sync::atomic::Ordering::Relaxed) {
            match crossterm::event::poll(Duration::from_millis(100)) {
                Ok(true) => {
                    if let Ok(crossterm::event::Event::Key(k)) = crossterm::event::read() {
                        if tx.blocking_send(k).is_err() {
                            break;
                        }
                    }
                }
                Ok(false) => {}
                Err(_) => break,
            }
        }
    });
    let mut terminal = ratatui::init();
    let mut view = View::default();
    let mut redraw = tokio::time::interval(Duration::from_millis(250));
    let result = loop {
        tokio::select! {
            _ = redraw.tick() => {}
            k = keys.recv() => match k.map(|k| handle_key(view, k)) {
                Some(Action::Quit) | None => break Ok(()),
                Some(Action::Show(v)) => view = v,
                Some(Action::None) => {}
            },
            _ = stop.changed() => break Ok(()),
        }
        let drawn = {
            let st = crate::lock(&shared);
            terminal.draw(|f| draw(f, &st, view, &title))
        };
        if let Err(e) = drawn {
            break Err(e);
        }
    };
    ratatui::restore();
    quit_reader.store(true, std::sync::atomic::Ordering::Relaxed);
    let _ = reader.join();
    result
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::{Input, Via};
    use mesh::Presence;
    use protocol::codec::Encode as _;
    use protocol::status::{AgentStatus, Counters, RobotLinkStatus};
    use ratatui::backend::TestBackend;
    use ratatui::Terminal;

    fn status(id: &str, i: usize) -> AgentStatus {
        AgentStatus {
            id: id.to_string(),
            mission_time: 5_000_000_000,
            map: "map1".into(),
            estimator: "fleet".into(),
            sharing: true,
            position: Position::Node { node: "p1".into() },
            battery_soc: Some(0.5),
            task: Some(format!("p{}", i + 2)),
            path: vec!["p1".into(), "j_1_0".into(), format!("p{}", i + 2)],
            path_estimated_s: Some(12.0),
            path_eta_p10_s: Some(10.0),
            path_eta_p90_s: Some(15.0),
            tasks_done: i as u64,
            tasks_total: 8,
            actual_cost_s: 0.0,
            stored: 3,
            counters: Counters {
                made: 7,
                received: 11,
                fetched: 13,
                rejected: 0,
                fetches: 2,
                queries_served: 1,
                closures: 0,
            },
            done: false,
            rejects: Default::default(),
            clock_offset_s: None,
            closed: Vec::new(),
            closed_count: 0,
            robot_link: None,
        }
    }

    fn fleet() -> FleetState {
        let map = std::sync::Arc::new(ontology::map::load("map1").unwrap());
        let (o, d) = map.edge_ids(0);
        let (o, d) = (o.to_string(), d.to_string());
        let h = crate::state::heuristic_s(&map, 0);
        let mut s = FleetState::new(None, protocol::receive::Trust::Plain);
        for (i, id) in ["r1", "r2", "r3"].iter().enumerate() {
            s.apply(0, Input::Presence(Presence::Joined(id.to_string())));
            s.apply(10, Input::Status(Box::new(status(id, i))));
        }
        let obs = ontology::Observation {
            robot: "r2".into(),
            seq: 4,
            origin: o,
            dest: d,
            started_at: 1_000_000_000,
            finished_at: 1_000_000_000 + (3.0 * h * 1e9) as u64,
            travel_time_s: 3.0 * h,
            held_s: 0.0,
        };
        s.apply(
            20,
            Input::Sample {
                key: obs.key(),
                payload: obs.encode(),
                via: Via::Push,
            },
        );
        s.apply(1000, Input::Tick);
        s
    }

    fn render(state: &FleetState, view: View) -> String {
        let mut term = Terminal::new(TestBackend::new(80, 24)).unwrap();
        term.draw(|f| draw(f, state, view, "knowmesh")).unwrap();
        let buf = term.backend().buffer().clone();
        let w = buf.area.width as usize;
        buf.content
            .chunks(w)
            .map(|row| row.iter().map(|c| c.symbol()).collect::<String>() + "\n")
            .collect()
    }

    fn with_link(s: &mut FleetState, link: RobotLinkStatus) {
        let mut st = status("r1", 0);
        st.robot_link = Some(link);
        s.apply(1_100, Input::Status(Box::new(st)));
    }

    #[test]
    fn a_closed_edge_is_listed_with_who_closed_it_and_until_when() {
        let mut s = fleet();
        let mut st = status("r2", 1);
        st.closed = vec![protocol::status::ClosedEdge {
            origin: "j_2_1".into(),
            dest: "j_3_1".into(),
            by: "ops".into(),
            issuer: protocol::closure::Issuer::Operator,
            why: "pallet".into(),
            // 2026-12-18 14:03:07 UTC
            until: 1_797_602_587_000_000_000,
        }];
        st.closed_count = 1;
        s.apply(1_100, Input::Status(Box::new(st)));
        let screen = render(&s, View::Mesh);
        assert!(
            screen.contains(
                "closed edge               j_2_1>j_3_1 by ops until 14:03:07 UTC (pallet)"
            ),
            "{screen}"
        );
        let json = serde_json::to_value(s.snapshot()).unwrap();
        assert_eq!(json["closed"][0]["held_by"], serde_json::json!(["r2"]));
        assert_eq!(json["closed"][0]["origin"], "j_2_1");
    }

    #[test]
    fn an_agent_whose_clock_is_off_its_peers_shows_by_how_much() {
        let mut s = fleet();
        let mut st = status("r3", 2);
        st.clock_offset_s = Some(2.14);
        s.apply(1_100, Input::Status(Box::new(st)));
        let mut st = status("r2", 1);
        st.clock_offset_s = Some(-0.004);
        s.apply(1_100, Input::Status(Box::new(st)));
        let screen = render(&s, View::Agents);
        assert!(screen.contains("clock +2.1 s"), "{screen}");
        assert_eq!(
            screen.matches("clock ").count(),
            1,
            "a clock that agrees within a few ms is not shown: {screen}"
        );
        let mut st = status("r3", 2);
        st.robot_link = Some(RobotLinkStatus {
            kind: "nav2".into(),
            state: LinkState::Connected,
            clock_skew: 12,
            clock_skew_s: Some(-40.2),
            ..Default::default()
        });
        s.apply(1_200, Input::Status(Box::new(st)));
        let screen = render(&s, View::Agents);
        assert!(
            screen.contains("robot clock -40.2 s off (12 by arrival)"),
            "{screen}"
        );
    }

    #[test]
    fn a_nav2_agents_link_is_shown_under_its_path() {
        let mut s = fleet();
        with_link(
            &mut s,
            RobotLinkStatus {
                kind: "nav2".into(),
                state: LinkState::Pushing,
                // 2026-12-18 14:03:07 UTC
                last_push_unix_ms: Some(1_797_602_587_000),
                pushes: 3,
                edges_pushed: 120,
                learned: 12,
                cut: 1,
                ..Default::default()
            },
        );
        let text = render(&s, View::Agents);
        let lines: Vec<&str> = text.lines().collect();
        let path = lines
            .iter()
            .position(|l| l.contains("r1: p1 j_1_0 p2"))
            .unwrap_or_else(|| panic!("r1's path missing from\n{text}"));
        assert!(
            lines[path + 1].contains(
                "nav2 pushing, pushed 14:03:07 UTC (3 ok, 0 unanswered), learned 12, cut 1"
            ),
            "the link line is not right under r1's path:\n{text}"
        );
        assert!(text.contains("r3: p1 j_1_0 p4"), "{text}");
    }

    #[test]
    fn a_link_that_cannot_push_says_why() {
        let mut s = fleet();
        with_link(
            &mut s,
            RobotLinkStatus {
                kind: "nav2".into(),
                state: LinkState::WrongHash,
                detail: Some("server speaks RIHS01_ab".into()),
                bad_input: 2,
                ..Default::default()
            },
        );
        assert_eq!(
            link_line(
                s.agents()
                    .next()
                    .unwrap()
                    .status
                    .as_ref()
                    .unwrap()
                    .robot_link
                    .as_ref()
                    .unwrap()
            ),
            "nav2 wrong hash (server speaks RIHS01_ab), learned 0, cut 0, 2 bad ROS messages"
        );
        let only_sent = RobotLinkStatus {
            kind: "nav2".into(),
            state: LinkState::Pushing,
            unacknowledged: 4,
            ..Default::default()
        };
        assert_eq!(
            link_line(&only_sent),
            "nav2 pushing, 4 pushes sent, none can be answered, learned 0, cut 0"
        );
        assert!(
            render(&s, View::Agents).contains("nav2 wrong hash (server speaks RIHS01_ab)"),
            "{}",
            render(&s, View::Agents)
        );
    }

    #[test]
    fn agents_view_fits_80x24_and_shows_every_agent() {
        let s = fleet();
        let text = render(&s, View::Agents);
        assert_eq!(text.lines().count(), 24);
        for needle in [
            "r1",
            "r2",
            "r3",
            "alive",
            "@p1",
            "50%",
            "1/8",
            "map1",
            "3 alive",
            "p1 j_1_0 p4",
        ] {
            assert!(text.contains(needle), "{needle:?} missing from\n{text}");
        }
    }

    #[test]
    fn edges_view_shows_the_slow_edge_and_its_ratio() {
        let s = fleet();
        let text = render(&s, View::Edges);
        let map = s.map().unwrap();
        let (o, d) = map.edge_ids(0);
        assert!(text.contains(&format!("{o}>{d}")), "{text}");
        assert!(text.contains("x3.00"), "{text}");
        assert!(text.contains("r2#4"), "{text}");
        assert!(
            !text.contains("@p1"),
            "the agents table is not drawn:\n{text}"
        );
    }

    #[test]
    fn mesh_view_shows_counters() {
        let s = fleet();
        let text = render(&s, View::Mesh);
        assert!(text.contains("21 / 33 / 39"), "{text}");
        assert!(text.contains("fetch queries"), "{text}");
        assert_ne!(text, render(&s, View::Agents));
    }

    #[test]
    fn stale_agents_are_marked() {
        let mut s = fleet();
        s.apply(5_000, Input::Tick);
        let text = render(&s, View::Agents);
        assert!(text.contains("stale"), "{text}");
        assert!(text.contains("3 stale"), "{text}");
    }

    #[test]
    fn an_empty_fleet_says_so() {
        let s = FleetState::new(None, protocol::receive::Trust::Plain);
        assert!(render(&s, View::Agents).contains("none seen yet"));
        assert!(render(&s, View::Edges).contains("no observation yet"));
    }

    #[test]
    fn keys_switch_views_and_quit() {
        let k = |c| KeyEvent::new(c, KeyModifiers::NONE);
        assert_eq!(
            handle_key(View::Agents, k(KeyCode::Char('e'))),
            Action::Show(View::Edges)
        );
        assert_eq!(
            handle_key(View::Agents, k(KeyCode::Char('m'))),
            Action::Show(View::Mesh)
        );
        assert_eq!(
            handle_key(View::Mesh, k(KeyCode::Char('a'))),
            Action::Show(View::Agents)
        );
        assert_eq!(
            handle_key(View::Agents, k(KeyCode::Tab)),
            Action::Show(View::Edges)
        );
        assert_eq!(
            handle_key(View::Mesh, k(KeyCode::Tab)),
            Action::Show(View::Agents)
        );
        assert_eq!(
            handle_key(View::Agents, k(KeyCode::BackTab)),
            Action::Show(View::Mesh)
        );
        assert_eq!(handle_key(View::Edges, k(KeyCode::Char('q'))), Action::Quit);
        assert_eq!(handle_key(View::Edges, k(KeyCode::Esc)), Action::Quit);
        assert_eq!(
            handle_key(
                View::Edges,
                KeyEvent::new(KeyCode::Char('c'), KeyModifiers::CONTROL)
            ),
            Action::Quit
        );
        assert_eq!(handle_key(View::Edges, k(KeyCode::Char('x'))), Action::None);
        // Switching views changes what is drawn.
        let s = fleet();
        let mut view = View::Agents;
        let before = render(&s, view);
        if let Action::Show(v) = handle_key(view, k(KeyCode::Tab)) {
            view = v;
        }
        assert_ne!(before, render(&s, view));
    }
}
