//! Tests of the world as a whole (module-level tests sit in their modules).
#![allow(clippy::field_reassign_with_default)] // tests tweak one field of a default scenario at a time

use std::sync::Arc;

use ontology::map::{EdgeSpec, Map, Node, NodeKind, ZoneSpec};
use proptest::prelude::*;

use super::*;

fn node(id: &str, x: f64, y: f64, kind: NodeKind) -> Node {
    Node {
        id: id.into(),
        x,
        y,
        kind,
        zone: None,
        region: None,
    }
}

fn edge(o: &str, d: &str, zone: Option<&str>) -> EdgeSpec {
    EdgeSpec {
        origin: o.into(),
        dest: d.into(),
        length: None,
        zone: zone.map(String::from),
        speed_limit: None,
        bidirectional: true,
    }
}

/// A 6 x 6 grid of nodes 6 m apart (30 m x 30 m), the outer ring ports,
/// one named zone `z_rough` on the bottom row, the rest on the 5 m grid.
fn grid_map() -> Map {
    let mut nodes = Vec::new();
    let mut edges = Vec::new();
    for i in 0..6 {
        for j in 0..6 {
            let ring = i == 0 || j == 0 || i == 5 || j == 5;
            let kind = if ring {
                NodeKind::Port
            } else {
                NodeKind::Junction
            };
            nodes.push(node(
                &format!("n{i}_{j}"),
                6.0 * i as f64,
                6.0 * j as f64,
                kind,
            ));
            if i > 0 {
                let zone = if j == 0 { Some("z_rough") } else { None };
                edges.push(edge(&format!("n{}_{j}", i - 1), &format!("n{i}_{j}"), zone));
            }
            if j > 0 {
                edges.push(edge(&format!("n{i}_{}", j - 1), &format!("n{i}_{j}"), None));
            }
        }
    }
    Map::new("grid", "test", nodes, edges).unwrap()
}

fn quiet() -> Scenario {
    // No noise, no drift, no condition changes, no rough zones: the formula alone.
    let mut s = Scenario::default();
    s.noise_sigma = 0.0;
    s.floor.drift_sigma = 0.0;
    s.floor.rough_fraction = 0.0;
    s.floor.factors = [1.0, 1.0, 1.0];
    s
}

fn world(s: Scenario) -> World {
    World::new(Arc::new(grid_map()), s).unwrap()
}

#[test]
fn two_worlds_agree_whatever_the_order_of_calls() {
    let a = world(Scenario::default());
    let b = world(Scenario::default());
    let edges: Vec<EdgeIdx> = (0..a.map().edge_count() as EdgeIdx).step_by(7).collect();
    let robots = ["r1", "r2", "r3"];

    // World a: robot after robot. World b: interleaved, backwards over robots.
    let mut res_a = vec![Vec::new(); robots.len()];
    for (ri, r) in robots.iter().enumerate() {
        let mut body = a.body(r);
        let mut t = 0.0;
        for &e in &edges {
            let x = a.traverse(&mut body, e, t);
            res_a[ri].push((x.travel_time_s, body.soc));
            t += x.travel_time_s;
        }
    }
    let mut bodies: Vec<RobotBody> = robots.iter().map(|r| b.body(r)).collect();
    let mut clocks = vec![0.0; robots.len()];
    let mut res_b = vec![Vec::new(); robots.len()];
    for &e in &edges {
        for ri in (0..robots.len()).rev() {
            let _ = b.floor_factor(e, 1e5 - clocks[ri]); // unrelated calls change nothing
            let x = b.traverse(&mut bodies[ri], e, clocks[ri]);
            res_b[ri].push((x.travel_time_s, bodies[ri].soc));
            clocks[ri] += x.travel_time_s;
        }
    }
    assert_eq!(res_a, res_b);
    for t in [0.0, 59.9, 60.0, 3600.5, 1e5] {
        for e in 0..a.map().edge_count() as EdgeIdx {
            assert_eq!(
                a.floor_factor(e, t).to_bits(),
                b.floor_factor(e, t).to_bits()
            );
        }
    }
    for r in robots {
        assert_eq!(a.tasks(r, 50), b.tasks(r, 50));
        assert_eq!(a.body(r), b.body(r));
    }
}

#[test]
fn seeds_and_robots_differ() {
    let a = world(Scenario::default());
    let mut s = Scenario::default();
    s.seed = 2;
    let b = world(s);
    assert_ne!(a.body("r1").kappa, b.body("r1").kappa);
    assert_ne!(a.body("r1").kappa, a.body("r2").kappa);
    let diff = (0..a.map().edge_count() as EdgeIdx)
        .filter(|&e| a.floor_factor(e, 1000.0) != b.floor_factor(e, 1000.0))
        .count();
    assert!(diff > a.map().edge_count() / 2);
}

#[test]
fn bodies_are_drawn_in_their_ranges() {
    let w = world(Scenario::default());
    for i in 0..200 {
        let b = w.body(&format!("robot{i}"));
        assert!((0.85..=1.15).contains(&b.kappa), "{b:?}");
        assert!((0.85..=1.0).contains(&b.soc), "{b:?}");
        assert_eq!((b.powered_on_at_s, b.traversals), (0.0, 0));
    }
    assert_eq!(w.robot_ids(), vec!["r1", "r2", "r3", "r4"]);
}

#[test]
fn expected_time_matches_a_hand_computation() {
    let w = world(quiet());
    let e = w.map().edge_idx("n0_1", "n0_2").unwrap(); // 6 m, no speed limit
    let body = RobotBody {
        id: "r1".into(),
        kappa: 0.9,
        soc: 0.5,
        powered_on_at_s: 100.0,
        traversals: 0,
    };
    // tau = 60 s: g = 1 - 0.1 * 0.5 - 0.3 exp(-0.5 / 0.06) - 0.06 exp(-60 / 120)
    let g = 1.0 - 0.05 - 0.3 * (-0.5f64 / 0.06).exp() - 0.06 * (-0.5f64).exp();
    assert!((w.speed_factor(&body, 160.0) - g).abs() < 1e-12);
    assert_eq!(w.floor_factor(e, 160.0), 1.0);
    let want = 6.0 / (0.5 * 0.9 * g);
    assert!((w.expected_time(&body, e, 160.0) - want).abs() < 1e-9);
    // Without noise the traversal takes exactly the expected time.
    let mut b = body.clone();
    let x = w.traverse(&mut b, e, 160.0);
    assert!((x.travel_time_s - want).abs() < 1e-9);
    assert!((x.charge_spent - 6.0 / 2500.0).abs() < 1e-12);
    assert!((b.soc - (0.5 - 6.0 / 2500.0)).abs() < 1e-12);
}

#[test]
fn speed_limit_caps_the_nominal_speed() {
    let nodes = vec![
        node("a", 0.0, 0.0, NodeKind::Port),
        node("b", 10.0, 0.0, NodeKind::Port),
    ];
    let mut slow = edge("a", "b", None);
    slow.speed_limit = Some(0.25);
    slow.bidirectional = false;
    let mut fast = edge("b", "a", None);
    fast.speed_limit = Some(2.0);
    fast.bidirectional = false;
    let map = Map::new("two", "test", nodes, vec![slow, fast]).unwrap();
    let w = World::new(Arc::new(map), quiet()).unwrap();
    assert!((w.nominal_time(w.map().edge_idx("a", "b").unwrap()) - 40.0).abs() < 1e-12);
    assert!((w.nominal_time(w.map().edge_idx("b", "a").unwrap()) - 20.0).abs() < 1e-12);
}

#[test]
fn battery_sags_then_plateaus_then_falls_at_the_knee() {
    let b = Battery::default();
    let g = battery::speed_factor;
    // Power-on sag: g rises over the first minutes at full charge.
    assert!((g(&b, 1.0, 0.0) - 0.94).abs() < 1e-6);
    assert!(g(&b, 1.0, 60.0) < g(&b, 1.0, 240.0));
    assert!((g(&b, 1.0, 3600.0) - 1.0).abs() < 1e-6);
    // Plateau: slow between 90 % and 40 %.
    let plateau_slope = (g(&b, 0.9, 1e4) - g(&b, 0.4, 1e4)) / 0.5;
    assert!(
        plateau_slope > 0.0 && plateau_slope < 0.15,
        "{plateau_slope}"
    );
    // Knee: steep below 15 %.
    let knee_slope = (g(&b, 0.15, 1e4) - g(&b, 0.05, 1e4)) / 0.1;
    assert!(
        knee_slope > 4.0 * plateau_slope,
        "{knee_slope} vs {plateau_slope}"
    );
    for soc in [0.0, 0.01, 0.5, 1.0] {
        for tau in [0.0, 10.0, 1e6] {
            let x = g(&b, soc, tau);
            assert!(x > 0.0 && x <= 1.0, "{soc} {tau} {x}");
        }
    }
}

#[test]
fn driving_until_a_swap_shows_the_battery_curve() {
    let w = world(quiet());
    let e = w.map().edge_idx("n2_2", "n2_3").unwrap();
    let mut body = w.body("r1");
    body.soc = 1.0;
    let mut t = 0.0;
    let mut times = Vec::new();
    let mut last_soc = body.soc;
    loop {
        let x = w.traverse(&mut body, e, t);
        times.push(x.travel_time_s);
        t += x.travel_time_s;
        assert!(body.soc < last_soc);
        if x.needs_swap {
            assert!(
                body.soc < 0.15 && last_soc >= 0.15,
                "{last_soc} -> {}",
                body.soc
            );
            break;
        }
        assert!(body.soc >= 0.15);
        last_soc = body.soc;
    }
    // 0.85 of a 2500 m battery on 6 m edges: about 354 traversals.
    assert!((350..=360).contains(&times.len()), "{}", times.len());
    let n = times.len();
    assert!(
        times[0] > times[20],
        "sag: first traversal slower than after recovery"
    );
    let min = times.iter().copied().fold(f64::INFINITY, f64::min);
    assert!(
        times[n - 1] > 1.05 * min,
        "knee: last traversal clearly slower"
    );
    assert!(times[n / 2] < 1.06 * min, "plateau");

    let wait = w.swap_battery(&mut body, t);
    assert_eq!(wait, 60.0);
    assert_eq!(body.soc, 1.0);
    assert_eq!(body.powered_on_at_s, t + 60.0);
    assert!(
        (w.speed_factor(&body, t + 60.0) - 0.94).abs() < 1e-6,
        "sag restarts after the swap"
    );
}

#[test]
fn zones_come_from_the_map_or_the_grid() {
    let w = world(Scenario::default());
    let m = w.map();
    let named = m.edge_idx("n0_0", "n1_0").unwrap();
    assert_eq!(w.zone_name(w.zone_of(named)), "z_rough");
    // Midpoint (3, 6) -> cell (0, 1); midpoint (9, 12) -> cell (1, 2).
    assert_eq!(
        w.zone_name(w.zone_of(m.edge_idx("n0_1", "n1_1").unwrap())),
        "z_0_1"
    );
    assert_eq!(
        w.zone_name(w.zone_of(m.edge_idx("n1_2", "n2_2").unwrap())),
        "z_1_2"
    );
    assert_eq!(
        w.zone_of(m.edge_idx("n1_2", "n2_2").unwrap()),
        w.zone_of(m.edge_idx("n2_2", "n1_2").unwrap())
    );
    let names = w.zone_names();
    assert!(names.windows(2).all(|p| p[0] < p[1]));
    assert_eq!(w.zone_id("z_rough"), Some(w.zone_of(named)));
    assert_eq!(w.zone_id("nowhere"), None);
}

/// The control floor: every directed edge a zone of its own, so that no
/// two edges (not even the two directions of one aisle) share a floor.
#[test]
fn per_edge_layout_gives_every_directed_edge_its_own_floor() {
    let mut s = Scenario::default();
    s.floor.zone_layout = ZoneLayout::PerEdge;
    let w = world(s);
    let m = w.map();
    let n = m.edge_count();
    assert_eq!(w.zone_names().len(), n, "one zone per directed edge");
    let mut zones: Vec<u32> = (0..n as EdgeIdx).map(|e| w.zone_of(e).0).collect();
    zones.sort_unstable();
    zones.dedup();
    assert_eq!(zones.len(), n, "no two edges share a zone");
    let ab = m.edge_idx("n1_2", "n2_2").unwrap();
    let ba = m.edge_idx("n2_2", "n1_2").unwrap();
    assert_eq!(w.zone_name(w.zone_of(ab)), format!("e{ab}-n1_2-n2_2"));
    // The map's named zone is gone, and with it its declared roughness.
    assert_eq!(w.zone_id("z_rough"), None);
    // The two directions' floors are drawn independently: over two days
    // their log floor factors are nearly uncorrelated, where the map
    // layout makes them identical.
    let default = world(Scenario::default());
    let corr = |w: &World| {
        let (mut sxy, mut sxx, mut syy, mut sx, mut sy) = (0.0, 0.0, 0.0, 0.0, 0.0);
        let k = 2000;
        for i in 0..k {
            let t = i as f64 * 86.4;
            let (x, y) = (w.floor_factor(ab, t).ln(), w.floor_factor(ba, t).ln());
            sx += x;
            sy += y;
            sxy += x * y;
            sxx += x * x;
            syy += y * y;
        }
        let k = k as f64;
        let cov = sxy / k - sx * sy / k / k;
        cov / ((sxx / k - sx * sx / k / k) * (syy / k - sy * sy / k / k)).sqrt()
    };
    assert!(
        (corr(&default) - 1.0).abs() < 1e-12,
        "map layout: one floor"
    );
    let c = corr(&w);
    assert!(c.abs() < 0.3, "per-edge layout: correlation {c}");
    // Everything else of the world is unchanged: bodies and tasks.
    assert_eq!(w.body("r1"), default.body("r1"));
    assert_eq!(w.tasks("r2", 20), default.tasks("r2", 20));
}

#[test]
fn zone_layout_is_read_from_the_scenario_file() {
    let s = Scenario::from_toml_str("[floor]\nzone_layout = \"per_edge\"\n", "t").unwrap();
    assert_eq!(s.floor.zone_layout, ZoneLayout::PerEdge);
    let text = s.to_toml_string().unwrap();
    assert!(text.contains("zone_layout = \"per_edge\""), "{text}");
    let (field, reason) = err_field("[floor]\nzone_layout = \"zones\"\n");
    assert_eq!(field, "floor.zone_layout");
    assert!(reason.contains("per_edge"), "{reason}");
    assert_eq!("per-edge".parse::<ZoneLayout>(), Ok(ZoneLayout::PerEdge));
    assert!("grid".parse::<ZoneLayout>().is_err());
}

#[test]
fn a_fifth_of_zones_are_rough_and_overrides_win() {
    let mut s = Scenario::default();
    s.zones.push(ZoneOverride {
        zone: "z_1_1".into(),
        roughness: 2.5,
    });
    let map = grid_map()
        .with_zones(
            "test",
            vec![ZoneSpec {
                id: "z_rough".into(),
                roughness: Some(1.45),
            }],
        )
        .unwrap();
    let w = World::new(Arc::new(map), s).unwrap();
    let rough = w.zone_id("z_rough").unwrap();
    assert_eq!(w.base_roughness(rough), 1.45);
    assert_eq!(w.base_roughness(w.zone_id("z_1_1").unwrap()), 2.5);
    let undeclared: Vec<f64> = w
        .zone_names()
        .iter()
        .filter(|n| *n != "z_rough" && *n != "z_1_1")
        .map(|n| w.base_roughness(w.zone_id(n).unwrap()))
        .collect();
    let n_rough = undeclared.iter().filter(|&&r| r > 1.0).count();
    assert_eq!(n_rough, (0.2 * undeclared.len() as f64).round() as usize);
    assert!(undeclared
        .iter()
        .all(|&r| r == 1.0 || (1.3..=1.6).contains(&r)));
}

#[test]
fn events_multiply_inside_their_window_only() {
    let base = world(Scenario::default());
    let mut s = Scenario::default();
    s.events.push(FloorEvent {
        zone: "z_1_2".into(),
        from_s: 600.0,
        to_s: 1800.0,
        factor: 2.0,
    });
    s.events.push(FloorEvent {
        zone: "z_1_2".into(),
        from_s: 1200.0,
        to_s: 1500.0,
        factor: 1.5,
    });
    let w = world(s);
    let z = w.zone_id("z_1_2").unwrap();
    let other = w.zone_id("z_0_1").unwrap();
    for (t, want) in [
        (0.0, 1.0),
        (599.999, 1.0),
        (600.0, 2.0),
        (1199.0, 2.0),
        (1200.0, 3.0),
        (1499.9, 3.0),
        (1500.0, 2.0),
        (1799.99, 2.0),
        (1800.0, 1.0),
        (5000.0, 1.0),
    ] {
        let ratio = w.zone_factor(z, t) / base.zone_factor(z, t);
        assert!((ratio - want).abs() < 1e-12, "t = {t}: {ratio}");
        assert_eq!(w.zone_factor(other, t), base.zone_factor(other, t));
    }
}

#[test]
fn drift_is_held_on_its_grid_and_stays_near_its_sigma() {
    let mut s = Scenario::default();
    s.floor.factors = [1.0, 1.0, 1.0];
    s.floor.rough_fraction = 0.0;
    let w = world(s);
    let mut all = Vec::new();
    for z in 0..w.zone_names().len() as u32 {
        let z = ZoneId(z);
        assert_eq!(w.zone_factor(z, 120.0), w.zone_factor(z, 179.9));
        let xs: Vec<f64> = (0..2880)
            .map(|k| w.zone_factor(z, 60.0 * k as f64 + 1.0).ln())
            .collect();
        all.push(xs);
    }
    let flat: Vec<f64> = all.iter().flatten().copied().collect();
    let n = flat.len() as f64;
    let mean = flat.iter().sum::<f64>() / n;
    let sd = (flat.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
    assert!(mean.abs() < 0.03, "mean {mean}");
    assert!((0.08..0.12).contains(&sd), "sd {sd}");
    // Correlation at a lag of the reversion time (600 s = 10 steps) is about 1/e.
    let (mut num, mut den) = (0.0, 0.0);
    for xs in &all {
        for k in 0..xs.len() - 10 {
            num += (xs[k] - mean) * (xs[k + 10] - mean);
            den += (xs[k] - mean).powi(2);
        }
    }
    let rho = num / den;
    assert!(
        (rho - (-1.0f64).exp()).abs() < 0.12,
        "lag-600 s correlation {rho}"
    );
}

#[test]
fn conditions_switch_with_their_dwell_times() {
    let mut s = Scenario::default();
    s.floor.horizon_s = 30.0 * 86400.0;
    s.floor.drift_step_s = 600.0;
    let w = world(s);
    let (mut counts, mut switches, mut samples) = ([0usize; 3], 0usize, 0usize);
    for z in 0..w.zone_names().len() as u32 {
        let mut prev = w.condition(ZoneId(z), 0.0);
        for k in 0..(30 * 1440) {
            let c = w.condition(ZoneId(z), 60.0 * k as f64);
            counts[match c {
                Condition::Smooth => 0,
                Condition::Worn => 1,
                Condition::Bad => 2,
            }] += 1;
            switches += (c != prev) as usize;
            prev = c;
            samples += 1;
        }
    }
    let share = |i: usize| counts[i] as f64 / samples as f64;
    // Time shares 60 : 30 : 20.
    assert!((share(0) - 6.0 / 11.0).abs() < 0.05, "{counts:?}");
    assert!((share(1) - 3.0 / 11.0).abs() < 0.05, "{counts:?}");
    assert!((share(2) - 2.0 / 11.0).abs() < 0.05, "{counts:?}");
    // Mean dwell 110 min / 3 = 36.7 min over a cycle of the three.
    let mean_dwell_min = samples as f64 / switches as f64;
    assert!(
        (mean_dwell_min - 110.0 / 3.0).abs() < 5.0,
        "{mean_dwell_min}"
    );
}

#[test]
fn evaluation_far_in_the_future_and_at_bad_times_is_defined() {
    let w = world(Scenario::default());
    let h = w.scenario().floor.horizon_s;
    for e in [0, 5, 17] {
        for t in [1e9, 1e12, 3.7e15] {
            let x = w.floor_factor(e, t);
            assert!(x.is_finite() && x > 0.0);
            assert_eq!(x, w.floor_factor(e, t % h), "repeats with the horizon");
        }
        for bad in [f64::NAN, -5.0, f64::INFINITY, f64::NEG_INFINITY] {
            assert_eq!(w.floor_factor(e, bad), w.floor_factor(e, 0.0));
        }
    }
    let mut b = w.body("r1");
    let x = w.traverse(&mut b, 3, f64::NAN);
    assert!(x.travel_time_s.is_finite() && x.travel_time_s > 0.0);
}

#[test]
fn noise_is_lognormal_with_its_sigma() {
    let w = world(Scenario::default());
    let logs: Vec<f64> = (0..20_000).map(|i| w.noise_factor("r3", i).ln()).collect();
    let n = logs.len() as f64;
    let mean = logs.iter().sum::<f64>() / n;
    let sd = (logs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
    assert!(mean.abs() < 0.003, "{mean}");
    assert!((sd - 0.05).abs() < 0.003, "{sd}");
    // The k-th traversal of a robot has the same noise whatever edge or time.
    let q = world(quiet());
    let mut noisy_scn = quiet();
    noisy_scn.noise_sigma = 0.05;
    let noisy = world(noisy_scn);
    let (mut a, mut b) = (q.body("r3"), noisy.body("r3"));
    for (k, e) in [4u32, 9, 2, 30].into_iter().enumerate() {
        let t = 100.0 * k as f64;
        let ratio =
            noisy.traverse(&mut b, e, t).travel_time_s / q.traverse(&mut a, e, t).travel_time_s;
        assert!((ratio - w.noise_factor("r3", k as u64)).abs() < 1e-12);
    }
}

#[test]
fn tasks_alternate_ports_and_mostly_stay_home() {
    let w = world(Scenario::default());
    let ports = w.task_ports().to_vec();
    assert_eq!(ports.len(), 20);
    let mut home_hits = 0usize;
    let mut total = 0usize;
    let mut expected = 0.0;
    for r in 0..20 {
        let robot = format!("r{r}");
        let start = w.start_port(&robot);
        assert!(w.is_home(&robot, start));
        let tasks = w.tasks(&robot, 500);
        assert_eq!(tasks.len(), 500);
        assert_eq!(&w.tasks(&robot, 40)[..], &tasks[..40], "prefix-stable");
        let mut at = start;
        for &p in &tasks {
            assert_ne!(p, at);
            assert!(ports.contains(&p));
            at = p;
        }
        home_hits += tasks.iter().filter(|&&p| w.is_home(&robot, p)).count();
        total += tasks.len();
        // 75 % home, 25 % anywhere (of which the home share is home - 1 of n - 1 ports).
        let h = ports.iter().filter(|&&p| w.is_home(&robot, p)).count() as f64;
        expected += 0.75 + 0.25 * (h - 1.0) / (ports.len() as f64 - 1.0);
    }
    let share = home_hits as f64 / total as f64;
    let expected = expected / 20.0;
    assert!(
        (share - expected).abs() < 0.03,
        "home share {share}, expected {expected}"
    );
    assert!(share > 0.75);
    assert!(matches!(w.home_region("r1"), Region::Quadrant { .. }));
}

#[test]
fn named_regions_are_used_when_the_map_has_them() {
    let mut nodes = Vec::new();
    let mut edges = Vec::new();
    for i in 0..8 {
        let mut n = node(&format!("p{i}"), 3.0 * i as f64, 0.0, NodeKind::Port);
        n.region = Some(if i < 4 { "west".into() } else { "east".into() });
        nodes.push(n);
        if i > 0 {
            edges.push(edge(&format!("p{}", i - 1), &format!("p{i}"), None));
        }
    }
    let map = Map::new("line", "test", nodes, edges).unwrap();
    let mut s = Scenario::default();
    s.home_fraction = 1.0;
    let w = World::new(Arc::new(map), s).unwrap();
    let home = w.home_region("r1");
    assert!(matches!(&home, Region::Named(n) if n == "west" || n == "east"));
    assert!(w.tasks("r1", 200).iter().all(|&p| w.is_home("r1", p)));
    assert_eq!(w.region_of(w.start_port("r1")), Some(&home));
}

#[test]
fn scenario_ports_restrict_the_tasks() {
    let mut s = Scenario::default();
    s.ports = Some(vec!["n0_0".into(), "n5_5".into(), "n0_5".into()]);
    let w = world(s);
    let allowed: Vec<NodeIdx> = ["n0_0", "n5_5", "n0_5"]
        .iter()
        .map(|p| w.map().node_idx(p).unwrap())
        .collect();
    assert!(w.tasks("r1", 100).iter().all(|p| allowed.contains(p)));
}

// ---- scenario files ----

fn err_field(text: &str) -> (String, String) {
    match Scenario::from_toml_str(text, "bad.toml") {
        Err(WorldError::Invalid {
            file,
            field,
            reason,
        }) => {
            assert_eq!(file, "bad.toml");
            (field, reason)
        }
        other => panic!("expected an error for {text:?}, got {other:?}"),
    }
}

fn map_err_field(s: &Scenario) -> (String, String) {
    match World::new(Arc::new(grid_map()), s.clone()) {
        Err(WorldError::Invalid { field, reason, .. }) => {
            assert_eq!(
                s.validate_against(&grid_map()).unwrap_err().field(),
                Some(field.as_str())
            );
            (field, reason)
        }
        Err(e) => panic!("unexpected {e}"),
        Ok(_) => panic!("expected an error"),
    }
}

#[test]
fn a_seed_alone_is_a_scenario() {
    let s = Scenario::from_toml_str("[scenario]\nseed = 7\n", "s.toml").unwrap();
    assert_eq!(s.seed, 7);
    assert_eq!(s.robot_ids(), vec!["r1", "r2", "r3", "r4"]);
    assert_eq!(
        Scenario {
            seed: 1,
            source: "default".into(),
            ..s
        },
        Scenario::default()
    );
    assert_eq!(
        Scenario::from_toml_str("", "empty.toml")
            .unwrap()
            .tasks_per_robot,
        100
    );
}

/// `validate` checks the sections in one order: scenario, battery, floor,
/// zones, events, passes, blocks. With one bad field in each, it reports
/// the earliest; mending that one reports the next.
#[test]
fn the_first_bad_section_is_the_one_reported() {
    let mut s = Scenario {
        v0: -1.0,
        ..Scenario::default()
    };
    s.battery.capacity_m = 0.0;
    s.floor.rough_min = 0.5;
    s.zones = vec![ZoneOverride {
        zone: "z".into(),
        roughness: 0.5,
    }];
    s.events = vec![FloorEvent {
        zone: "z".into(),
        from_s: 2.0,
        to_s: 1.0,
        factor: 2.0,
    }];
    s.passes.hold_min_s = 0.0;
    s.blocks.detect_s = 0.0;
    let order = [
        "scenario.v0",
        "battery.capacity_m",
        "floor.rough_min",
        "zones[0].roughness",
        "events[0].to_s",
        "passes.hold_min_s",
        "blocks.detect_s",
    ];
    let d = Scenario::default();
    for (i, want) in order.iter().enumerate() {
        assert_eq!(s.validate().unwrap_err().field(), Some(*want));
        match i {
            0 => s.v0 = d.v0,
            1 => s.battery = d.battery.clone(),
            2 => s.floor = d.floor.clone(),
            3 => s.zones.clear(),
            4 => s.events.clear(),
            5 => s.passes = d.passes.clone(),
            _ => s.blocks = d.blocks.clone(),
        }
    }
    assert!(s.validate().is_ok());
}

#[test]
fn robots_by_count_or_by_id() {
    let s = Scenario::from_toml_str("[scenario]\nrobots = 2\n", "s").unwrap();
    assert_eq!(s.robot_ids(), vec!["r1", "r2"]);
    let s =
        Scenario::from_toml_str("[scenario]\nrobot_ids = [\"a\", \"b\", \"c\"]\n", "s").unwrap();
    assert_eq!(
        (s.robots, s.robot_ids()),
        (3, vec!["a".to_string(), "b".into(), "c".into()])
    );
    let (field, _) = err_field("[scenario]\nrobots = 2\nrobot_ids = [\"a\"]\n");
    assert_eq!(field, "scenario.robots");
    let (field, reason) = err_field("[scenario]\nrobot_ids = [\"a\", \"a\"]\n");
    assert_eq!(field, "scenario.robot_ids[1]");
    assert!(reason.contains("twice"));
    let (field, _) = err_field("[scenario]\nrobot_ids = [\"a/b\"]\n");
    assert_eq!(field, "scenario.robot_ids[0]");
    assert_eq!(err_field("[scenario]\nrobots = 0\n").0, "scenario.robots");
}

#[test]
fn unknown_fields_are_refused_with_their_path() {
    let (field, reason) = err_field("[scenario]\nseed = 7\nsede = 3\n");
    assert_eq!(field, "scenario.sede");
    assert!(reason.contains("unknown field"), "{reason}");
    assert_eq!(
        err_field("[battery]\ncapcity_m = 3\n").0,
        "battery.capcity_m"
    );
    assert_eq!(err_field("[weather]\nrain = true\n").0, "weather");
    let (field, _) = err_field(
        "[[events]]\nzone = \"a\"\nfrom_s = 1.0\nto_s = 2.0\nfactor = 2.0\n\n[[events]]\nzone = \"b\"\nform_s = 1.0\n",
    );
    assert_eq!(field, "events[1].form_s");
}

#[test]
fn wrong_types_and_syntax_name_the_field() {
    assert_eq!(
        err_field("[scenario]\nseed = \"seven\"\n").0,
        "scenario.seed"
    );
    assert_eq!(err_field("[scenario]\nseed = -1\n").0, "scenario.seed");
    assert_eq!(
        err_field("[floor]\ndwell_s = [1.0, 2.0]\n").0,
        "floor.dwell_s"
    );
    let (field, _) = err_field("[scenario\nseed = 1\n");
    assert!(
        field.starts_with("scenario") || field == "(document)",
        "{field}"
    );
}

#[test]
fn nan_is_refused() {
    let (field, reason) = err_field("[scenario]\nv0 = nan\n");
    assert_eq!(field, "scenario.v0");
    assert!(reason.contains("not a finite number"), "{reason}");
    assert_eq!(
        err_field("[floor]\ndrift_sigma = nan\n").0,
        "floor.drift_sigma"
    );
    assert_eq!(
        err_field("[battery]\ncapacity_m = inf\n").0,
        "battery.capacity_m"
    );
}

#[test]
fn negative_durations_are_refused() {
    let (field, reason) = err_field("[battery]\nswap_s = -60.0\n");
    assert_eq!(field, "battery.swap_s");
    assert!(reason.contains("negative"), "{reason}");
    assert_eq!(
        err_field("[floor]\ndwell_s = [3600.0, -1.0, 1200.0]\n").0,
        "floor.dwell_s[1]"
    );
    assert_eq!(
        err_field("[floor]\ndrift_tau_s = 0.0\n").0,
        "floor.drift_tau_s"
    );
    let (field, _) =
        err_field("[[events]]\nzone = \"z\"\nfrom_s = -5.0\nto_s = 10.0\nfactor = 2.0\n");
    assert_eq!(field, "events[0].from_s");
}

#[test]
fn events_must_end_after_they_start() {
    let (field, reason) =
        err_field("[[events]]\nzone = \"z\"\nfrom_s = 600.0\nto_s = 600.0\nfactor = 2.0\n");
    assert_eq!(field, "events[0].to_s");
    assert!(reason.contains("not after"), "{reason}");
    assert_eq!(
        err_field("[[events]]\nzone = \"z\"\nfrom_s = 600.0\nto_s = 10.0\nfactor = 2.0\n").0,
        "events[0].to_s"
    );
}

#[test]
fn event_factors_must_be_positive() {
    for f in ["0.0", "-2.0", "nan"] {
        let text = format!("[[events]]\nzone = \"z\"\nfrom_s = 1.0\nto_s = 2.0\nfactor = {f}\n");
        assert_eq!(err_field(&text).0, "events[0].factor", "{f}");
    }
    assert_eq!(
        err_field("[floor]\nfactors = [1.0, 0.0, 3.0]\n").0,
        "floor.factors[1]"
    );
}

#[test]
fn missing_fields_of_an_event_are_named() {
    let (field, reason) = err_field("[[events]]\nzone = \"z\"\nfrom_s = 1.0\n");
    assert!(field.starts_with("events[0]"), "{field}");
    assert!(reason.contains("to_s"), "{reason}");
}

#[test]
fn out_of_range_constants_are_refused() {
    assert_eq!(
        err_field("[scenario]\nhome_fraction = 1.5\n").0,
        "scenario.home_fraction"
    );
    assert_eq!(
        err_field("[scenario]\nkappa_min = 1.2\n").0,
        "scenario.kappa_max"
    );
    assert_eq!(
        err_field("[battery]\nsoc0_min = 0.9\nsoc0_max = 0.8\n").0,
        "battery.soc0_max"
    );
    assert_eq!(err_field("[battery]\nknee = 0.9\n").0, "battery.sag");
    assert_eq!(err_field("[floor]\nrough_min = 0.5\n").0, "floor.rough_min");
    assert_eq!(
        err_field("[floor]\nhorizon_s = 1e12\n").0,
        "floor.horizon_s"
    );
    assert_eq!(
        err_field("[[zones]]\nzone = \"z\"\nroughness = 0.5\n").0,
        "zones[0].roughness"
    );
    assert_eq!(
        err_field(
            "[[zones]]\nzone = \"z\"\nroughness = 1.5\n[[zones]]\nzone = \"z\"\nroughness = 1.2\n"
        )
        .0,
        "zones[1].zone"
    );
}

#[test]
fn unknown_zones_are_refused_against_the_map() {
    let mut s =
        Scenario::from_toml_str("[[zones]]\nzone = \"z_rough\"\nroughness = 1.5\n", "s.toml")
            .unwrap();
    assert!(s.validate_against(&grid_map()).is_ok());
    s.zones[0].zone = "z_99_99".into();
    let (field, reason) = map_err_field(&s);
    assert_eq!(field, "zones[0].zone");
    assert!(reason.contains("unknown zone \"z_99_99\""), "{reason}");
    let s = Scenario::from_toml_str(
        "[[events]]\nzone = \"dock\"\nfrom_s = 1.0\nto_s = 2.0\nfactor = 2.0\n",
        "s.toml",
    )
    .unwrap();
    let (field, reason) = map_err_field(&s);
    assert_eq!(field, "events[0].zone");
    assert!(reason.contains("z_rough"), "lists the zones: {reason}");
}

#[test]
fn ports_must_be_ports_of_the_map() {
    let s =
        Scenario::from_toml_str("[scenario]\nports = [\"n0_0\", \"nowhere\"]\n", "s.toml").unwrap();
    let (field, reason) = map_err_field(&s);
    assert_eq!(field, "scenario.ports[1]");
    assert!(reason.contains("not in map grid"), "{reason}");
    let s =
        Scenario::from_toml_str("[scenario]\nports = [\"n0_0\", \"n2_2\"]\n", "s.toml").unwrap();
    let (field, reason) = map_err_field(&s);
    assert_eq!(field, "scenario.ports[1]");
    assert!(reason.contains("not a port"), "{reason}");
    assert_eq!(
        err_field("[scenario]\nports = [\"n0_0\"]\n").0,
        "scenario.ports"
    );
}

#[test]
fn a_map_with_one_port_is_refused() {
    let nodes = vec![
        node("a", 0.0, 0.0, NodeKind::Port),
        node("b", 5.0, 0.0, NodeKind::Junction),
    ];
    let map = Map::new("one", "test", nodes, vec![edge("a", "b", None)]).unwrap();
    let err = World::new(Arc::new(map), Scenario::default()).unwrap_err();
    assert_eq!(err.field(), Some("scenario.ports"));
}

#[test]
fn missing_files_are_reported() {
    let err = Scenario::load("/nonexistent/scenario.toml").unwrap_err();
    assert!(
        matches!(&err, WorldError::Io { file, .. } if file == "/nonexistent/scenario.toml"),
        "{err}"
    );
    assert!(err
        .to_string()
        .starts_with("/nonexistent/scenario.toml: cannot read"));
}

#[test]
fn errors_display_file_field_reason() {
    let err = Scenario::from_toml_str("[battery]\nswap_s = -1.0\n", "fleet/s.toml").unwrap_err();
    assert_eq!(
        err.to_string(),
        "fleet/s.toml: battery.swap_s: -1 is negative"
    );
}

#[test]
fn the_default_scenario_round_trips_through_toml() {
    let mut s = Scenario::default();
    let text = s.to_toml_string().unwrap();
    assert_eq!(Scenario::from_toml_str(&text, "default").unwrap(), s);
    // Also with every optional part present.
    s.robot_ids = Some(vec!["a1".into(), "b2".into()]);
    s.robots = 2;
    s.ports = Some(vec!["n0_0".into(), "n5_5".into()]);
    s.zones.push(ZoneOverride {
        zone: "z_rough".into(),
        roughness: 1.5,
    });
    s.events.push(FloorEvent {
        zone: "z_3_2".into(),
        from_s: 600.0,
        to_s: 1800.0,
        factor: 2.0,
    });
    let text = s.to_toml_string().unwrap();
    assert_eq!(Scenario::from_toml_str(&text, "default").unwrap(), s);
    assert!(s.validate_against(&grid_map()).is_ok());
}

#[test]
fn the_shipped_default_scenario_file_is_the_default() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/default.toml");
    let mut s = Scenario::load(path).unwrap();
    assert_eq!(s.source, path);
    s.source = "default".into();
    assert_eq!(s, Scenario::default());
}

#[test]
fn scenarios_deserialise_through_serde_too() {
    let s: Scenario = toml::from_str("[scenario]\nseed = 9\n").unwrap();
    assert_eq!(s.seed, 9);
}

// ---- sample ----

#[test]
fn sample_csv_shows_the_battery_curve() {
    let w = world(Scenario::default());
    let e = w.map().edge_idx("n2_2", "n2_3").unwrap();
    let csv = w.sample_csv("r1", e, 0.0, 7200.0, 60.0).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next(),
        Some("t_s,soc,battery_factor,floor_factor,expected_s,sampled_s")
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    assert!((115..=121).contains(&rows.len()), "{}", rows.len());
    assert!(rows
        .windows(2)
        .all(|p| p[1][0] > p[0][0] && p[1][0] - p[0][0] < 120.0));
    assert!(rows
        .iter()
        .all(|r| r.len() == 6 && r[2] > 0.0 && r[2] <= 1.0 && r[3] > 0.0));
    // Driving 2 h at about 0.5 m/s spends charge; a swap resets it to 1.
    let socs: Vec<f64> = rows.iter().map(|r| r[1]).collect();
    assert!(socs.windows(2).any(|p| p[1] < p[0]));
    assert_eq!(csv, w.sample_csv("r1", e, 0.0, 7200.0, 60.0).unwrap());
    assert_eq!(
        w.sample_csv("r1", e, 0.0, 10.0, 0.0).unwrap_err().field(),
        Some("step_s")
    );
    assert_eq!(
        w.sample_csv("r1", e, 10.0, 10.0, 1.0).unwrap_err().field(),
        Some("to_s")
    );
    assert_eq!(
        w.sample_csv("r1", 99_999, 0.0, 10.0, 1.0)
            .unwrap_err()
            .field(),
        Some("edge")
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]

    #[test]
    fn travel_times_are_positive_and_finite(t in 0.0f64..1e7, e in 0u32..120, soc in 0.0f64..1.0, idx in 0u64..1_000_000) {
        static W: std::sync::OnceLock<World> = std::sync::OnceLock::new();
        let w = W.get_or_init(|| world(Scenario::default()));
        let e = e % w.map().edge_count() as u32;
        let mut body = w.body("r2");
        body.soc = soc;
        body.traversals = idx;
        let rho = w.floor_factor(e, t);
        prop_assert!(rho.is_finite() && rho > 0.0);
        let expected = w.expected_time(&body, e, t);
        let x = w.traverse(&mut body, e, t);
        prop_assert!(x.travel_time_s.is_finite() && x.travel_time_s > 0.0);
        prop_assert!((x.travel_time_s / expected - w.noise_factor("r2", idx)).abs() < 1e-9);
        prop_assert!(body.soc >= 0.0 && body.soc <= soc);
        prop_assert_eq!(body.traversals, idx + 1);
    }
}

#[test]
fn the_builtin_maps_make_worlds() {
    for name in ontology::map::builtin::NAMES {
        let map = ontology::map::builtin::load(name).unwrap();
        let w = World::new(Arc::new(map), Scenario::default()).unwrap();
        assert!(w.task_ports().len() >= 2, "{name}");
        for r in w.robot_ids() {
            let tasks = w.tasks(&r, 100);
            assert!(tasks.iter().all(|&p| w.task_ports().contains(&p)));
            let home = tasks.iter().filter(|&&p| w.is_home(&r, p)).count();
            assert!(home >= 60, "{name} {r}: {home} of 100 tasks home");
        }
        for e in 0..w.map().edge_count() as EdgeIdx {
            let x = w.floor_factor(e, 1234.5);
            assert!(x.is_finite() && x > 0.0);
        }
    }
    let w = World::new(
        Arc::new(ontology::map::builtin::load("map1").unwrap()),
        Scenario::default(),
    )
    .unwrap();
    let wet = w.zone_id("wet_aisle").expect("map1 names its wet aisle");
    assert_eq!(w.base_roughness(wet), 1.5);
    let w = World::new(
        Arc::new(ontology::map::builtin::load("map3").unwrap()),
        Scenario::default(),
    )
    .unwrap();
    assert!(matches!(w.home_region("r1"), Region::Named(n) if !n.is_empty()));
}

// ---- the odd-pass world ----

fn odd() -> Scenario {
    let mut s = Scenario::default();
    s.passes.odd = true;
    s
}

/// Off (the default), the pass constants change nothing, to the bit.
#[test]
fn odd_passes_off_change_nothing() {
    let plain = world(Scenario::default());
    let mut s = Scenario::default();
    s.passes.holds_per_hour = 3000.0;
    s.passes.robot_speeds = vec![0.2, 5.0];
    let off = world(s);
    for r in ["r1", "r2", "r9"] {
        let (mut a, mut b) = (plain.body(r), off.body(r));
        assert_eq!(a, b);
        for k in 0..500u64 {
            let (e, t) = ((k % 60) as EdgeIdx, 7.0 * k as f64);
            let (x, y) = (plain.traverse(&mut a, e, t), off.traverse(&mut b, e, t));
            assert_eq!(x, y);
            assert_eq!(x.hold_s, 0.0);
        }
    }
}

/// A hold is added to the hold-free time, which is the plain world's to
/// the bit; the same seed gives the same holds in any order of calls,
/// another seed others.
#[test]
fn holds_are_added_to_the_plain_time_and_drawn_from_the_seed() {
    let (plain, a, b) = (world(Scenario::default()), world(odd()), world(odd()));
    let (mut p, mut x) = (plain.body("r3"), a.body("r3"));
    let mut held = 0;
    for k in 0..3000u64 {
        let (e, t) = ((k % 60) as EdgeIdx, 11.0 * k as f64);
        let (tp, tx) = (plain.traverse(&mut p, e, t), a.traverse(&mut x, e, t));
        assert_eq!(tx.travel_time_s, tp.travel_time_s + tx.hold_s);
        assert_eq!(
            tx.charge_spent, tp.charge_spent,
            "standing held spends no charge"
        );
        held += (tx.hold_s > 0.0) as usize;
    }
    assert!(held > 0, "some of 3000 traversals are held");
    let forward: Vec<f64> = (0..2000).map(|k| a.hold_s("r1", k, 30.0)).collect();
    let backward: Vec<f64> = (0..2000).rev().map(|k| b.hold_s("r1", k, 30.0)).collect();
    assert!(forward.iter().eq(backward.iter().rev()));
    let mut s = odd();
    s.seed = 2;
    let other = world(s);
    let differ = (0..2000)
        .filter(|&k| other.hold_s("r1", k, 30.0) != forward[k as usize])
        .count();
    assert!(differ > 50, "another seed, other holds: {differ}");
}

/// Holds come at `holds_per_hour` of driving (a traversal of hold-free
/// time `x` is held with probability `1 - exp(-rate x)`), and their length
/// is Pareto from 3 s with tail index 1.2, capped at 180 s: median 5.3 s,
/// one in four over 10 s, one in 36 over a minute.
#[test]
fn holds_come_at_their_rate_with_a_heavy_tail() {
    let w = world(odd());
    let n = 200_000u64;
    let free_s = 360.0;
    let mut holds: Vec<f64> = (0..n)
        .map(|k| w.hold_s(&format!("r{}", k % 7), k, free_s))
        .filter(|&h| h > 0.0)
        .collect();
    let share = holds.len() as f64 / n as f64;
    let want = 1.0 - (-4.0 * free_s / 3600.0f64).exp();
    assert!(
        (share - want).abs() < 0.01,
        "held {share:.4}, want {want:.4}"
    );
    // Short traversals are held in proportion to their time.
    let short = (0..n).filter(|&k| w.hold_s("r1", k, 9.0) > 0.0).count() as f64 / n as f64;
    assert!((short / (4.0 * 9.0 / 3600.0) - 1.0).abs() < 0.1, "{short}");
    holds.sort_by(f64::total_cmp);
    let m = holds.len() as f64;
    let over = |h: f64| holds.iter().filter(|&&x| x > h).count() as f64 / m;
    assert!(holds[0] >= 3.0 && holds[holds.len() - 1] <= 180.0);
    let median = holds[holds.len() / 2];
    assert!(
        (median - 3.0 * 2f64.powf(1.0 / 1.2)).abs() < 0.15,
        "median {median}"
    );
    for h in [10.0, 30.0, 60.0] {
        let want = (3.0f64 / h).powf(1.2);
        assert!(
            (over(h) / want - 1.0).abs() < 0.08,
            "P(hold > {h}) {}, want {want}",
            over(h)
        );
    }
    // The cap holds what the tail puts beyond it: (3 / 180)^1.2 = 0.7 %.
    let capped = holds.iter().filter(|&&x| x == 180.0).count() as f64 / m;
    assert!(
        (capped / (3.0f64 / 180.0).powf(1.2) - 1.0).abs() < 0.2,
        "{capped}"
    );
}

/// The scenario's first robots are a slow one and a fast one (speed
/// factors 0.7 and 1.3 on their mechanical factor); the others, and an id
/// the scenario does not name, keep theirs.
#[test]
fn the_first_robots_are_a_slow_one_and_a_fast_one() {
    let (plain, w) = (world(Scenario::default()), world(odd()));
    for (r, speed) in [
        ("r1", 0.7),
        ("r2", 1.3),
        ("r3", 1.0),
        ("r4", 1.0),
        ("r9", 1.0),
    ] {
        let (a, b) = (plain.body(r), w.body(r));
        assert!(
            (b.kappa / a.kappa - speed).abs() < 1e-12,
            "{r}: {a:?} {b:?}"
        );
        let e = 5;
        let ratio = w.expected_time(&b, e, 100.0) / plain.expected_time(&a, e, 100.0);
        assert!((ratio * speed - 1.0).abs() < 1e-12, "{r}: {ratio}");
    }
}

// ---- blocked aisles ----

fn blocking(per_hour: f64) -> Scenario {
    let mut s = Scenario::default();
    s.blocks.per_hour = per_hour;
    s.blocks.min_s = 600.0;
    s.blocks.max_s = 1200.0;
    s
}

#[test]
fn no_aisle_shuts_unless_the_scenario_says_so() {
    let w = world(Scenario::default());
    assert!(w.block_spells().is_empty());
    let e = w.map().edge_idx("n2_2", "n2_3").unwrap();
    assert!(!w.blocked(e, 1000.0));
}

#[test]
fn a_blocked_spell_shuts_both_directions_of_its_aisle_for_its_span_only() {
    let w = world(blocking(6.0));
    let spells = w.block_spells();
    // 48 h at 6 an hour: 288 expected; a Poisson count within 4 sds.
    let n = spells.len() as f64;
    assert!((n - 288.0).abs() < 4.0 * 288f64.sqrt(), "{n} spells drawn");
    for s in spells {
        let (o, d) = w.map().edge_ids(s.edge);
        let back = w.map().edge_idx(d, o).unwrap();
        let span = s.to_s - s.from_s;
        assert!((600.0..=1200.0).contains(&span), "span {span}");
        let mid = 0.5 * (s.from_s + s.to_s);
        assert!(w.blocked(s.edge, mid) && w.blocked(back, mid));
        assert!(w.blocked(s.edge, s.from_s), "shut from its start");
        assert!(w.blocked_until(s.edge, mid).unwrap() >= s.to_s);
    }
    // Open outside every spell of its aisle.
    let s = spells[0];
    let covering = |t: f64| {
        spells
            .iter()
            .filter(|x| x.edge == s.edge)
            .any(|x| x.from_s <= t && t < x.to_s)
    };
    let before = s.from_s - 1.0;
    assert_eq!(w.blocked(s.edge, before), covering(before));
    assert_eq!(w.blocked(s.edge, s.to_s), covering(s.to_s));
    // Another world of the same seed draws the same spells; another seed not.
    assert_eq!(world(blocking(6.0)).block_spells(), spells);
    let mut other = blocking(6.0);
    other.seed = 2;
    assert_ne!(world(other).block_spells(), spells);
}

#[test]
fn blocks_are_checked_and_round_trip_through_the_file() {
    let mut s = blocking(2.0);
    let text = s.to_toml_string().unwrap();
    assert!(text.contains("[blocks]"), "{text}");
    s.source = "t".into();
    assert_eq!(Scenario::from_toml_str(&text, "t").unwrap(), s);
    for (body, field) in [
        ("per_hour = -1.0", "blocks.per_hour"),
        ("min_s = 0.0", "blocks.min_s"),
        ("max_s = 10.0", "blocks.max_s"),
        ("detect_s = 0.0", "blocks.detect_s"),
        ("per_hour = 1e9", "blocks.per_hour"),
        (
            "[[blocks.at]]\norigin = \"n2_2\"\ndest = \"n2_3\"\nfrom_s = 60.0\nto_s = 60.0",
            "blocks.at[0].to_s",
        ),
    ] {
        let text = format!("[scenario]\nseed = 1\n[blocks]\n{body}\n");
        let err = Scenario::from_toml_str(&text, "t").unwrap_err().to_string();
        assert!(err.contains(field), "{body}: {err}");
    }
}

#[test]
fn the_pass_constants_are_read_and_checked() {
    let s = Scenario::from_toml_str(
        "[passes]\nodd = true\nholds_per_hour = 2.5\nrobot_speeds = [0.5]\n",
        "t",
    )
    .unwrap();
    assert!(s.passes.odd);
    assert_eq!((s.passes.holds_per_hour, s.passes.hold_tail), (2.5, 1.2));
    assert_eq!(s.passes.robot_speeds, vec![0.5]);
    assert_eq!(err_field("[passes]\nhold_tail = 0\n").0, "passes.hold_tail");
    assert_eq!(
        err_field("[passes]\nhold_max_s = 2\n").0,
        "passes.hold_max_s"
    );
    assert_eq!(
        err_field("[passes]\nholds_per_hour = -1\n").0,
        "passes.holds_per_hour"
    );
    assert_eq!(
        err_field("[passes]\nrobot_speeds = [1.0, 0.0]\n").0,
        "passes.robot_speeds[1]"
    );
    assert_eq!(err_field("[passes]\nodd = 3\n").0, "passes.odd");
}

#[test]
fn a_scheduled_block_shuts_its_named_aisle_and_an_unknown_one_is_refused() {
    let text = "[scenario]\nseed = 1\n[[blocks.at]]\norigin = \"n2_2\"\ndest = \"n2_3\"\nfrom_s = 60.0\nto_s = 120.0\n";
    let s = Scenario::from_toml_str(text, "t").unwrap();
    let w = world(s);
    let (ab, ba) = (
        w.map().edge_idx("n2_2", "n2_3").unwrap(),
        w.map().edge_idx("n2_3", "n2_2").unwrap(),
    );
    for (t, shut) in [(59.0, false), (60.0, true), (119.0, true), (120.0, false)] {
        assert_eq!(
            (w.blocked(ab, t), w.blocked(ba, t)),
            (shut, shut),
            "at {t} s"
        );
    }
    let text = text.replace("n2_3", "n9_9");
    let s = Scenario::from_toml_str(&text, "t").unwrap();
    let err = World::new(Arc::new(grid_map()), s).unwrap_err().to_string();
    assert!(
        err.contains("blocks.at[0]") && err.contains("n9_9"),
        "{err}"
    );
}
