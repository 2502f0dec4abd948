//! Tests common to all four estimators, and the synthetic series with known answers.

use std::sync::Arc;

use ontology::NS_PER_S;
use proptest::prelude::*;

use crate::common::Common;
use crate::fleet::FleetEstimator;
use crate::synthetic::{self, FleetSim};
use crate::*;

fn map() -> Arc<Map> {
    Arc::new(synthetic::grid_map(4, 4, 5.0).unwrap())
}

fn cfg(kind: EstimatorKind) -> EstimatorConfig {
    EstimatorConfig {
        kind,
        ..Default::default()
    }
}

fn est(kind: EstimatorKind, map: &Arc<Map>, me: &str) -> Box<dyn Estimator> {
    build(&cfg(kind), map.clone(), me).unwrap()
}

const S: u64 = NS_PER_S;

fn obs(robot: &str, seq: u64, start_s: f64, tt: f64) -> Observation {
    let started_at = (start_s * S as f64) as u64;
    Observation {
        robot: robot.into(),
        seq,
        origin: "a".into(),
        dest: "b".into(),
        started_at,
        finished_at: started_at + (tt * S as f64) as u64,
        travel_time_s: tt,
        held_s: 0.0,
    }
}

fn sane(e: Estimate) -> bool {
    e.mean.is_finite() && e.mean > 0.0 && e.variance.is_finite() && e.variance >= 0.0
}

#[test]
fn kinds_parse_and_print() {
    for k in EstimatorKind::ALL {
        assert_eq!(k.to_string().parse::<EstimatorKind>().unwrap(), k);
    }
    let err = "kalman".parse::<EstimatorKind>().unwrap_err().to_string();
    for name in ["static", "last", "bilinear", "fleet", "kalman"] {
        assert!(err.contains(name), "{err}");
    }
}

#[test]
fn config_is_validated() {
    assert_eq!(EstimatorConfig::default().validate(), Ok(()));
    for n in [0, 3, 8] {
        let c = EstimatorConfig {
            regression: n,
            ..Default::default()
        };
        let err = c.validate().unwrap_err();
        assert_eq!(err, EstimatorError::Regression(n));
        assert!(err.to_string().contains("4 to 7"), "{err}");
    }
    let c = EstimatorConfig {
        v0: -1.0,
        ..Default::default()
    };
    assert!(matches!(
        c.validate(),
        Err(EstimatorError::NotPositive { field: "v0", .. })
    ));
    let c = EstimatorConfig {
        noise_sd: f64::NAN,
        ..Default::default()
    };
    assert!(matches!(
        c.validate(),
        Err(EstimatorError::NotPositive {
            field: "noise_sd",
            ..
        })
    ));
    let c = EstimatorConfig {
        refit_every: 0,
        ..Default::default()
    };
    assert_eq!(c.validate(), Err(EstimatorError::RefitEvery));
    assert!(matches!(
        build(&cfg(EstimatorKind::Fleet), map(), "bad/id"),
        Err(EstimatorError::Robot(_))
    ));
}

#[test]
fn static_prior_is_length_over_nominal_speed() {
    let m = map();
    let e = est(EstimatorKind::Static, &m, "r1");
    for i in 0..m.edge_count() as EdgeIdx {
        let p = e.prior(i);
        assert!((p.mean - m.edge(i).length / 0.5).abs() < 1e-9);
        assert!(
            p.variance > 0.2 * p.mean * p.mean,
            "static variance is large"
        );
    }
}

#[test]
fn no_observation_falls_back_to_static() {
    let m = map();
    for k in EstimatorKind::ALL {
        let mut e = est(k, &m, "r1");
        for i in 0..m.edge_count() as EdgeIdx {
            assert_eq!(e.estimate(i, 1000 * S), e.prior(i), "{k}");
        }
        // Out of the map: no panic, something sane.
        assert!(sane(e.estimate(10_000, 0)), "{k}");
        e.observe(10_000, obs("r1", 1, 0.0, 5.0).view());
    }
}

#[test]
fn single_observation_moves_the_estimate() {
    let m = map();
    for k in [
        EstimatorKind::Last,
        EstimatorKind::Bilinear,
        EstimatorKind::Fleet,
        EstimatorKind::Spatial,
    ] {
        let mut e = est(k, &m, "r1");
        let prior = e.prior(0).mean;
        e.observe(0, obs("r1", 1, 0.0, 2.0 * prior).view());
        let got = e.estimate(0, 10 * S);
        assert!(sane(got));
        assert!(
            got.mean > 1.2 * prior && got.mean <= 2.0 * prior + 1e-9,
            "{k}: {got:?} prior {prior}"
        );
        if !matches!(k, EstimatorKind::Fleet | EstimatorKind::Spatial) {
            // last and a one-observation window both answer that observation.
            assert!(
                (got.mean - 2.0 * prior).abs() < 0.05 * prior,
                "{k}: {got:?}"
            );
        }
    }
}

/// Every estimator learns the floor from the time a robot drove: a pass
/// held for `h` of its `t` seconds teaches exactly what a pass of `t - h`
/// seconds, held for none, does (the robot stood; the floor did not slow).
#[test]
fn a_held_pass_teaches_what_its_driving_time_does() {
    let m = map();
    let series = |held: bool| {
        let mut out = Vec::new();
        for i in 0..40u64 {
            let e = (i % 5) as EdgeIdx;
            let robot = if i % 3 == 0 { "r1" } else { "peer" };
            let start = i as f64 * 30.0;
            let driving = 4.0 + (i % 7) as f64 * 0.5;
            let hold = if i % 4 == 1 { 20.0 + i as f64 } else { 0.0 };
            let mut o = obs(robot, i + 1, start, driving + hold);
            if held {
                o.held_s = hold;
            } else {
                o.travel_time_s = driving;
            }
            out.push((e, o));
        }
        out
    };
    let (held, driven) = (series(true), series(false));
    assert!(held.iter().filter(|(_, o)| o.held_s > 0.0).count() >= 10);
    for k in EstimatorKind::ALL {
        let (mut a, mut b) = (est(k, &m, "r1"), est(k, &m, "r1"));
        for ((e, h), (_, d)) in held.iter().zip(&driven) {
            a.observe(*e, h.view());
            b.observe(*e, d.view());
        }
        for e in 0..m.edge_count() as EdgeIdx {
            let (x, y) = (a.estimate(e, 1300 * S), b.estimate(e, 1300 * S));
            assert_eq!((x.mean, x.variance), (y.mean, y.variance), "{k} edge {e}");
        }
    }
}

/// A pass whose driving time is not a positive, finite number (held all of
/// its time or more, or with a travel or held time that is no number) is
/// ignored by every estimator, as `observe` promises: the estimates stay
/// the prior's.
#[test]
fn a_pass_without_a_driving_time_is_ignored() {
    let m = map();
    let bad = [
        (5.0, 5.0),
        (5.0, 6.0),
        (f64::INFINITY, 0.0),
        (f64::NAN, 0.0),
        (5.0, f64::NAN),
        (-1.0, 0.0),
    ];
    for k in EstimatorKind::ALL {
        let mut e = est(k, &m, "r1");
        let before: Vec<Estimate> = (0..3).map(|x| e.estimate(x, 100 * S)).collect();
        for (i, (tt, held)) in bad.into_iter().enumerate() {
            let mut o = obs(
                if i % 2 == 0 { "r1" } else { "peer" },
                i as u64 + 1,
                0.0,
                5.0,
            );
            o.travel_time_s = tt;
            o.held_s = held;
            e.observe(0, o.view());
        }
        let after: Vec<Estimate> = (0..3).map(|x| e.estimate(x, 100 * S)).collect();
        assert_eq!(after, before, "{k}");
    }
}

#[test]
fn peer_observation_of_an_edge_never_driven_is_used() {
    let m = map();
    for k in [
        EstimatorKind::Last,
        EstimatorKind::Bilinear,
        EstimatorKind::Fleet,
        EstimatorKind::Spatial,
    ] {
        let mut e = est(k, &m, "me");
        let prior = e.prior(3).mean;
        e.observe(3, obs("peer", 1, 0.0, 3.0 * prior).view());
        let got = e.estimate(3, 5 * S);
        assert!(got.mean > 1.5 * prior, "{k}: {got:?}");
    }
}

#[test]
fn duplicates_change_nothing() {
    let m = map();
    let series: Vec<(EdgeIdx, Observation)> = (0..30)
        .map(|i| {
            (
                (i % 3) as EdgeIdx,
                obs(
                    if i % 2 == 0 { "r1" } else { "r2" },
                    i + 1,
                    i as f64 * 30.0,
                    20.0 + (i % 5) as f64,
                ),
            )
        })
        .collect();
    for k in EstimatorKind::ALL {
        let (mut once, mut twice) = (est(k, &m, "r1"), est(k, &m, "r1"));
        for (e, o) in &series {
            once.observe(*e, o.view());
            twice.observe(*e, o.view());
            twice.observe(*e, o.view());
        }
        for e in 0..3 {
            assert_eq!(
                once.estimate(e, 2000 * S),
                twice.estimate(e, 2000 * S),
                "{k}"
            );
        }
    }
}

#[test]
fn out_of_order_observations_are_handled() {
    let m = map();
    let series: Vec<Observation> = (0..6)
        .map(|i| obs("r1", i + 1, i as f64 * 100.0, 20.0 + i as f64))
        .collect();
    for k in EstimatorKind::ALL {
        let (mut fwd, mut rev) = (est(k, &m, "r1"), est(k, &m, "r1"));
        for o in &series {
            fwd.observe(0, o.view());
        }
        for o in series.iter().rev() {
            rev.observe(0, o.view());
        }
        let (a, b) = (fwd.estimate(0, 700 * S), rev.estimate(0, 700 * S));
        assert!(sane(a) && sane(b));
        match k {
            // The newest by start time, whatever the arrival order.
            EstimatorKind::Last => assert_eq!(a.mean, 25.0),
            // The window is sorted by start time; with no fit yet its prediction is its mean.
            EstimatorKind::Bilinear => assert!((a.mean - b.mean).abs() < 1e-9, "{a:?} {b:?}"),
            _ => assert!((a.mean - b.mean).abs() < 0.15 * a.mean, "{k}: {a:?} {b:?}"),
        }
        // A query in the past of the newest observation.
        assert!(sane(fwd.estimate(0, 150 * S)));
    }
}

#[test]
fn variance_grows_with_age() {
    let m = map();
    for k in [
        EstimatorKind::Last,
        EstimatorKind::Bilinear,
        EstimatorKind::Fleet,
        EstimatorKind::Spatial,
    ] {
        let mut e = est(k, &m, "r1");
        for i in 0..5 {
            e.observe(0, obs("r1", i + 1, i as f64 * 60.0, 20.0).view());
        }
        // Relative variance: fleet's mean itself reverts, so seconds² alone could shrink with the mean.
        let v: Vec<f64> = [300.0, 3600.0, 36_000.0, 1e9]
            .iter()
            .map(|&t| {
                let got = e.estimate(0, (t * S as f64) as u64);
                got.variance / (got.mean * got.mean)
            })
            .collect();
        assert!(v.windows(2).all(|w| w[1] > w[0]), "{k}: {v:?}");
        assert!(v[3].is_finite());
    }
}

fn arb_ops() -> impl Strategy<Value = Vec<(bool, u32, u8, u64, u64, f64)>> {
    proptest::collection::vec(
        (
            any::<bool>(),
            0u32..30, // includes edges outside the 4x4 grid's 48
            0u8..3,
            1u64..6,
            prop_oneof![
                0u64..1_000_000_000_000,
                0u64..u64::MAX / 2,
                Just(u64::MAX / 2)
            ],
            prop_oneof![1e-3f64..86_400.0, Just(1e-3), Just(86_400.0)],
        ),
        0..40,
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]
    #[test]
    fn never_nan_infinite_or_negative(ops in arb_ops()) {
        let m = Arc::new(synthetic::grid_map(3, 3, 5.0).unwrap());
        for k in EstimatorKind::ALL {
            let mut e = est(k, &m, "r0");
            for &(is_obs, edge, robot, seq, t, tt) in &ops {
                if is_obs {
                    let o = Observation { robot: format!("r{robot}"), seq, origin: "a".into(), dest: "b".into(),
                        started_at: t, finished_at: t.saturating_add((tt * 1e9) as u64), travel_time_s: tt, held_s: 0.0 };
                    e.observe(edge, o.view());
                } else {
                    let got = e.estimate(edge, t);
                    prop_assert!(sane(got), "{k}: {got:?}");
                    // The planner's shortcut is the same number, bit for bit.
                    let mean = e.estimate_mean(edge, t);
                    prop_assert_eq!(mean.to_bits(), got.mean.to_bits(), "{}: estimate_mean", k);
                }
            }
            for edge in 0..m.edge_count() as EdgeIdx {
                for t in [0, 1, u64::MAX / 2, u64::MAX] {
                    let got = e.estimate(edge, t);
                    prop_assert!(sane(got), "{k}: {got:?}");
                }
            }
        }
    }
}

/// Feeds one robot's series on edge 0 (one observation every `gap_s`) and
/// returns the estimate made before each observation.
fn track(kind: EstimatorKind, values: &[f64], gap_s: f64) -> Vec<f64> {
    let m = map();
    let mut e = est(kind, &m, "r1");
    let mut out = Vec::new();
    for (i, &v) in values.iter().enumerate() {
        let t = i as f64 * gap_s;
        out.push(e.estimate(0, (t * S as f64) as u64).mean);
        e.observe(0, obs("r1", i as u64 + 1, t, v).view());
    }
    out
}

/// MAPE of estimates against the values they were made before, leaving
/// out the first `skip` (the warm-up).
fn mape_after(est: &[f64], values: &[f64], skip: usize) -> f64 {
    est.iter()
        .zip(values)
        .skip(skip)
        .map(|(e, v)| ((e - v) / v).abs())
        .sum::<f64>()
        / (values.len() - skip) as f64
}

#[test]
fn constant_series_is_learnt() {
    for k in [
        EstimatorKind::Last,
        EstimatorKind::Bilinear,
        EstimatorKind::Fleet,
        EstimatorKind::Spatial,
    ] {
        let est = track(k, &[25.0; 40], 120.0);
        for (i, &e) in est.iter().enumerate().skip(8) {
            assert!((e - 25.0).abs() < 0.02 * 25.0, "{k} at {i}: {e}");
        }
    }
}

/// On 10 seeds of a log random walk (2 % noise): every adaptive estimator
/// within 10 % MAPE and under half of `static`'s.
#[test]
fn random_walk_is_tracked_better_than_static() {
    for seed in 1..=10 {
        let mut rng = synthetic::Rng::new(seed);
        let mut level: f64 = 0.0;
        let values: Vec<f64> = (0..200)
            .map(|_| {
                level += 0.05 * rng.normal();
                20.0 * (level + 0.02 * rng.normal()).exp()
            })
            .collect();
        let mape = |est: &[f64]| mape_after(est, &values, 10);
        let stat = mape(&track(EstimatorKind::Static, &values, 120.0));
        for k in [
            EstimatorKind::Last,
            EstimatorKind::Bilinear,
            EstimatorKind::Fleet,
            EstimatorKind::Spatial,
        ] {
            let got = mape(&track(k, &values, 120.0));
            assert!(
                got < 0.1 && got < 0.5 * stat,
                "seed {seed}, {k}: {got} vs static {stat}"
            );
        }
    }
}

#[test]
fn step_change_is_followed_within_a_few_observations() {
    let mut values = vec![20.0; 30];
    values.extend([60.0; 15]);
    for (k, within) in [
        (EstimatorKind::Fleet, 4),
        (EstimatorKind::Spatial, 1),
        (EstimatorKind::Bilinear, 4),
        (EstimatorKind::Last, 1),
    ] {
        let est = track(k, &values, 120.0);
        // est[i] is the estimate before observation i: after `within` spilled observations.
        let after = est[30 + within];
        assert!(
            (after - 60.0).abs() < 0.15 * 60.0,
            "{k}: {:?}",
            &est[28..40]
        );
    }
}

/// A floor that changes at once (a spill: three times slower) is followed
/// by `spatial` from the first observation after the change: the change is
/// one hypothesis, weighed against "as before" by how well each explains
/// the observation. `fleet`, observing every 30 s, has a small gain and
/// takes several observations.
#[test]
fn spatial_follows_a_sudden_floor_change_from_its_first_observation() {
    let mut values = vec![20.0; 40];
    values.extend([60.0; 10]);
    let spatial = track(EstimatorKind::Spatial, &values, 30.0);
    let fleet = track(EstimatorKind::Fleet, &values, 30.0);
    // est[41] is the estimate after the first observation at 60.
    assert!(
        (spatial[41] - 60.0).abs() < 0.1 * 60.0,
        "spatial after one changed observation: {:?}",
        &spatial[38..44]
    );
    assert!(
        fleet[41] < 0.8 * 60.0,
        "fleet moves part of the way only: {:?}",
        &fleet[38..44]
    );
}

/// ... and a noisy floor that does not change is not taken for one that
/// keeps changing: on it `spatial` is as accurate as `fleet`.
#[test]
fn spatial_does_not_take_noise_for_floor_changes() {
    // Within 5 % of fleet's MAPE, on each of 10 seeds.
    for seed in 1..=10 {
        let mut rng = synthetic::Rng::new(seed);
        let values: Vec<f64> = (0..300)
            .map(|_| 20.0 * (0.05 * rng.normal()).exp())
            .collect();
        let mape = |est: &[f64]| mape_after(est, &values, 20);
        let (s, f) = (
            mape(&track(EstimatorKind::Spatial, &values, 30.0)),
            mape(&track(EstimatorKind::Fleet, &values, 30.0)),
        );
        assert!(
            s < 1.05 * f,
            "seed {seed}: spatial {s:.4} against fleet {f:.4}"
        );
    }
}

/// `spatial` keeps every edge's target and factor until its state next
/// changes: with estimates asked between observations (which fill that
/// cache), it answers as the same estimator computing everything afresh,
/// to the bit.
#[test]
fn spatial_answers_the_same_with_its_cache_as_without() {
    let (m, _, data, _, now) = floors_sim(true);
    let spatial = || FleetEstimator::new(Common::new(&cfg(EstimatorKind::Spatial), &m, "r0"), &m);
    let (mut cached, mut fresh) = (spatial(), spatial().without_cache());
    for (i, (edge, o)) in data.iter().enumerate() {
        cached.observe(*edge, o.view());
        fresh.observe(*edge, o.view());
        if i % 7 == 0 {
            for e in 0..m.edge_count() as EdgeIdx {
                cached.estimate(e, o.finished_at);
            }
        }
    }
    for e in 0..m.edge_count() as EdgeIdx {
        let (a, b) = (cached.estimate(e, now), fresh.estimate(e, now));
        assert_eq!(
            (a.mean.to_bits(), a.variance.to_bits()),
            (b.mean.to_bits(), b.variance.to_bits()),
            "edge {e}: {a:?} with the cache, {b:?} without"
        );
    }
}

/// `estimate_means` (every edge at once, a plan's costs) gives each edge's
/// `estimate_mean` to the bit, for every estimator, asked between
/// observations at times before, at and after them, the same time twice
/// and the cache of `spatial` on and off.
#[test]
fn every_edge_at_once_answers_as_each_edge_alone() {
    let (m, _, data, _, now) = floors_sim(true);
    let n = m.edge_count();
    for kind in EstimatorKind::ALL {
        let mut bulk = est(kind, &m, "r0");
        let mut single = est(kind, &m, "r0");
        let mut uncached = (kind == EstimatorKind::Spatial)
            .then(|| FleetEstimator::new(Common::new(&cfg(kind), &m, "r0"), &m).without_cache());
        let mut out = vec![0.0; n];
        let mut check = |bulk: &mut Box<dyn Estimator>,
                         single: &mut Box<dyn Estimator>,
                         uncached: &mut Option<FleetEstimator>,
                         t: MissionTime| {
            bulk.estimate_means(t, &mut out);
            for (e, &c) in out.iter().enumerate() {
                let one = single.estimate_mean(e as EdgeIdx, t);
                assert_eq!(
                    c.to_bits(),
                    one.to_bits(),
                    "{kind} edge {e} at {t}: {c} at once, {one} alone"
                );
                if let Some(u) = uncached {
                    assert_eq!(
                        c.to_bits(),
                        u.estimate_mean(e as EdgeIdx, t).to_bits(),
                        "{kind} edge {e} at {t}"
                    );
                }
            }
        };
        check(&mut bulk, &mut single, &mut uncached, now);
        for (i, (edge, o)) in data.iter().enumerate() {
            bulk.observe(*edge, o.view());
            single.observe(*edge, o.view());
            if let Some(u) = &mut uncached {
                u.observe(*edge, o.view());
            }
            if i % 23 == 0 {
                for t in [
                    o.finished_at,
                    o.finished_at,
                    o.started_at / 2,
                    o.finished_at + 600 * NS_PER_S,
                ] {
                    check(&mut bulk, &mut single, &mut uncached, t);
                }
            }
        }
        check(&mut bulk, &mut single, &mut uncached, now);
    }
}

#[test]
fn fleet_recovers_robot_factors_and_transfers_edge_knowledge() {
    let m = map();
    // Robot a is nominal, b is 30 % slower; both drive edges 0..4, only a drives edge 10 (a slow floor).
    let truth = |robot: &str, e: EdgeIdx| {
        let floor = if e == 10 { 2.0 } else { 1.0 + 0.1 * e as f64 };
        m.edge(e).length / 0.5 * floor * if robot == "b" { 1.3 } else { 1.0 }
    };
    let mut rng = synthetic::Rng::new(3);
    let mut fleet = FleetEstimator::new(Common::new(&cfg(EstimatorKind::Fleet), &m, "b"), &m);
    let mut last = est(EstimatorKind::Last, &m, "b");
    let mut seq = 0;
    for step in 0..60u64 {
        for robot in ["a", "b"] {
            let e = (step % 4) as EdgeIdx;
            let edges: &[EdgeIdx] = if robot == "a" && step % 3 == 0 {
                &[e, 10]
            } else {
                &[e]
            };
            for &edge in edges {
                seq += 1;
                let o = obs(
                    robot,
                    seq,
                    step as f64 * 60.0,
                    truth(robot, edge) * (0.03 * rng.normal()).exp(),
                );
                fleet.observe(edge, o.view());
                last.observe(edge, o.view());
            }
        }
    }
    let now = 61 * 60 * S;
    let (wa, _) = fleet.robot_factor("a", now);
    let (wb, vb) = fleet.robot_factor("b", now);
    assert!(
        ((wb - wa) - 1.3f64.ln()).abs() < 0.05,
        "w_b - w_a = {} (want {})",
        wb - wa,
        1.3f64.ln()
    );
    assert!(
        vb < 0.15f64.powi(2),
        "robot factor variance {vb} did not shrink"
    );
    let want = truth("b", 10);
    let f = fleet.estimate(10, now).mean;
    let l = last.estimate(10, now).mean;
    assert!((f - want).abs() < 0.08 * want, "fleet {f} want {want}");
    assert!(
        (f - want).abs() < 0.5 * (l - want).abs(),
        "fleet {f} not better than last {l} (want {want})"
    );
}

#[test]
fn accuracy_on_a_drifting_series() {
    let m = Arc::new(synthetic::grid_map(5, 4, 5.0).unwrap());
    let sim = FleetSim {
        duration_s: 2.0 * 3600.0,
        ..FleetSim::default()
    };
    let trs = synthetic::simulate(&m, &sim);
    assert!(trs.len() > 500, "{} traversals", trs.len());
    let mut mape = std::collections::HashMap::new();
    for k in EstimatorKind::ALL {
        let s = synthetic::score(&m, &trs, sim.robots, &cfg(k), true, 1800.0).unwrap();
        assert!(s.all_sane, "{k}");
        assert!(s.mape.is_finite() && s.mape > 0.0, "{k}: {s:?}");
        mape.insert(k, s.mape);
    }
    assert!(
        mape[&EstimatorKind::Fleet] < mape[&EstimatorKind::Static],
        "{mape:?}"
    );
    assert!(
        mape[&EstimatorKind::Fleet] < mape[&EstimatorKind::Last],
        "{mape:?}"
    );
}

/// Three robots drive random edges of a 4×4 grid for six hours, one
/// traversal each 20 s. Floors jump every ten minutes or so between smooth,
/// worn and bad; an edge and its reverse share one floor when `shared`,
/// else every directed edge has its own. In the last 20 minutes nobody
/// drives `e`, and in the last five its reverse's floor turns bad, and
/// robot `r2` drives the reverse three times. Returns the map, the
/// observations and the truth of `e` (a factor on its prior) at the end.
fn floors_sim(shared: bool) -> (Arc<Map>, EdgeIdx, Vec<(EdgeIdx, Observation)>, f64, u64) {
    let m = map();
    let e: EdgeIdx = 0;
    let (o, d) = (m.edge(e).origin, m.edge(e).dest);
    let rev = m.edge_between(d, o).unwrap();
    let floor_of = |x: EdgeIdx| -> usize {
        let r = m.edge_between(m.edge(x).dest, m.edge(x).origin).unwrap();
        if shared {
            x.min(r) as usize
        } else {
            x as usize
        }
    };
    let n = m.edge_count();
    let levels = [1.0, 1.6, 3.0];
    let mut rng = synthetic::Rng::new(7);
    let mut state = vec![0usize; n];
    let end = 6.0 * 3600.0;
    let mut out = Vec::new();
    let mut seq = 0;
    let mut t = 0.0;
    while t < end {
        if rng.uniform() < 20.0 / 600.0 {
            let f = rng.below(n);
            state[f] = rng.below(3);
        }
        for robot in 0..3 {
            let x = loop {
                let x = rng.below(n) as EdgeIdx;
                if t < end - 1200.0 || (x != e && x != rev) {
                    break x;
                }
            };
            let tt =
                m.edge(x).length / 0.5 * levels[state[floor_of(x)]] * (0.05 * rng.normal()).exp();
            seq += 1;
            out.push((x, obs(&format!("r{robot}"), seq, t, tt)));
        }
        t += 20.0;
    }
    state[floor_of(rev)] = 2;
    for k in 0..3 {
        let tt = m.edge(rev).length / 0.5 * 3.0 * (0.05 * rng.normal()).exp();
        seq += 1;
        out.push((rev, obs("r2", seq, end + 60.0 * k as f64, tt)));
    }
    let truth = levels[state[floor_of(e)]];
    (m, e, out, truth, ((end + 300.0) * S as f64) as u64)
}

fn feed(kind: EstimatorKind, m: &Arc<Map>, data: &[(EdgeIdx, Observation)]) -> Box<dyn Estimator> {
    let mut est = est(kind, m, "r0");
    for (edge, o) in data {
        est.observe(*edge, o.view());
    }
    est
}

#[test]
fn spatial_learns_from_the_reverse_of_a_stale_edge_when_they_share_a_floor() {
    let (m, e, data, truth, now) = floors_sim(true);
    assert_eq!(truth, 3.0, "the sim turned e's shared floor bad");
    let prior = m.edge(e).length / 0.5;
    let err = |kind| {
        let mut est = feed(kind, &m, &data);
        (est.estimate(e, now).mean / (prior * truth)).ln().abs()
    };
    let (fleet, spatial) = (err(EstimatorKind::Fleet), err(EstimatorKind::Spatial));
    assert!(
        spatial < 0.5 * fleet,
        "log error on the stale edge: spatial {spatial:.3}, fleet {fleet:.3}: the reverse's bad floor should have reached it"
    );
    let est = feed(EstimatorKind::Spatial, &m, &data);
    let reverse = est
        .strengths()
        .into_iter()
        .find(|c| c.class == "reverse")
        .unwrap();
    assert!(
        reverse.shared * 2 > reverse.candidates,
        "most reverse pairs should be learned as one floor: {reverse:?}"
    );
}

#[test]
fn spatial_switches_itself_off_where_neighbours_do_not_agree() {
    let (m, e, data, truth, now) = floors_sim(false);
    let mut fleet = feed(EstimatorKind::Fleet, &m, &data);
    let mut spatial = feed(EstimatorKind::Spatial, &m, &data);
    let (f, s) = (fleet.estimate(e, now).mean, spatial.estimate(e, now).mean);
    let t = truth * m.edge(e).length / 0.5;
    assert!(
        (s / f).ln().abs() < 0.05,
        "independent floors: spatial {s:.2} s should stay within 5 % of fleet {f:.2} s on the stale edge (truth {t:.2})"
    );
    for c in spatial.strengths() {
        assert!(
            c.shared * 10 <= c.candidates,
            "independent floors: at most a tenth of the {} pairs believed shared: {c:?}",
            c.class
        );
    }
}

/// A robot alone drives 500 random four-edge paths on floors that jump,
/// asking for each path's ETA before it leaves. Returns the share of the
/// last 400 arrivals inside the p10-p90 interval.
fn interval_coverage(config: &EstimatorConfig, calibrated: bool) -> f64 {
    let m = map();
    let mut est = if calibrated {
        build(config, m.clone(), "r0").unwrap()
    } else {
        build_uncalibrated(config, m.clone(), "r0").unwrap()
    };
    let n = m.edge_count();
    let levels = [1.0, 1.6, 3.0];
    let mut state = vec![0usize; n];
    let mut rng = synthetic::Rng::new(11);
    let (mut t, mut seq, mut inside, mut scored) = (0.0, 0, 0, 0);
    for plan in 0..500 {
        if rng.uniform() < 0.3 {
            state[rng.below(n)] = rng.below(3);
        }
        let path: Vec<EdgeIdx> = (0..4).map(|_| rng.below(n) as EdgeIdx).collect();
        let eta = est.path_eta(&path, (t * S as f64) as u64);
        let start = t;
        for &x in &path {
            let tt =
                m.edge(x).length / 0.5 * levels[state[x as usize]] * (0.05 * rng.normal()).exp();
            seq += 1;
            est.observe(x, obs("r0", seq, t, tt).view());
            t += tt;
        }
        if plan >= 100 {
            scored += 1;
            inside += eta.covers(t - start) as usize;
        }
        t += 30.0;
    }
    inside as f64 / scored as f64
}

#[test]
fn path_intervals_cover_eight_arrivals_in_ten() {
    let c = interval_coverage(&cfg(EstimatorKind::Fleet), true);
    // 400 arrivals: a binomial sd of 2 points around 80 %.
    assert!(
        (0.74..=0.86).contains(&c),
        "p10-p90 coverage {c:.3}, want 0.80 ± 0.06"
    );
}

#[test]
fn calibration_corrects_an_overconfident_model() {
    let overconfident = EstimatorConfig {
        edge_sd: 0.05,
        noise_sd: 0.01,
        ..cfg(EstimatorKind::Fleet)
    };
    let raw = interval_coverage(&overconfident, false);
    let calibrated = interval_coverage(&overconfident, true);
    assert!(
        raw < 0.6,
        "the overconfident model alone covers {raw:.3}: the test needs a wrong model"
    );
    assert!(
        (0.74..=0.86).contains(&calibrated),
        "calibrated coverage {calibrated:.3}, want 0.80 ± 0.06 (the model alone: {raw:.3})"
    );
}

// ---- one odd pass against a floor that changed ----

/// An 8 × 7 grid (194 directed edges): big enough that half its edges are
/// far from any one of them.
fn big_map() -> Arc<Map> {
    Arc::new(synthetic::grid_map(8, 7, 5.0).unwrap())
}

/// Midpoint of an edge.
fn mid(m: &Map, e: EdgeIdx) -> (f64, f64) {
    let (a, b) = (m.node(m.edge(e).origin), m.node(m.edge(e).dest));
    ((a.x + b.x) / 2.0, (a.y + b.y) / 2.0)
}

/// The half of the map's edges farthest from `e` (midpoint to midpoint).
fn far_half(m: &Map, e: EdgeIdx) -> Vec<EdgeIdx> {
    let p = mid(m, e);
    let mut by: Vec<(f64, EdgeIdx)> = (0..m.edge_count() as EdgeIdx)
        .map(|x| {
            let q = mid(m, x);
            ((p.0 - q.0).hypot(p.1 - q.1), x)
        })
        .collect();
    by.sort_by(|a, b| b.0.total_cmp(&a.0));
    by.truncate(m.edge_count() / 2);
    by.into_iter().map(|(_, x)| x).collect()
}

/// A robot's walk of `n` edges from node 0, each the next from where the
/// last ended (never straight back).
fn walk(m: &Map, n: usize, rng: &mut synthetic::Rng) -> Vec<EdgeIdx> {
    let mut at = 0;
    let mut out: Vec<EdgeIdx> = Vec::new();
    while out.len() < n {
        let outs = m.out_edges(at);
        let e = outs[rng.below(outs.len())];
        if let Some(&last) = out.last() {
            if m.edge(e).dest == m.edge(last).origin && outs.len() > 1 {
                continue;
            }
        }
        out.push(e);
        at = m.edge(e).dest;
    }
    out
}

/// The issue's warehouse: robot `a` drives `history` edges at
/// `history_factor` times nominal, then one edge at 8 times (held up by a
/// person); robot `b` gets every pass. Returns, per estimator, `b`'s
/// estimate of every edge far from the odd one (the half farthest) without
/// and with the odd pass, both asked at the same time.
fn odd_pass_on(history: usize, history_factor: f64) -> Vec<(EstimatorKind, Vec<(f64, f64)>)> {
    let m = big_map();
    let mut rng = synthetic::Rng::new(32);
    let path = walk(&m, history + 1, &mut rng);
    let far = far_half(&m, path[history]);
    let mut passes = Vec::new();
    let mut t = 0.0;
    for (i, &e) in path.iter().enumerate() {
        let factor = if i == history { 8.0 } else { history_factor };
        let tt = m.edge(e).length / 0.5 * factor;
        passes.push((e, obs("a", i as u64 + 1, t, tt)));
        t += tt;
    }
    let now = ((t + 5.0) * S as f64) as u64;
    EstimatorKind::ALL
        .into_iter()
        .map(|k| {
            let (mut without, mut with) = (est(k, &m, "b"), est(k, &m, "b"));
            for (i, (e, o)) in passes.iter().enumerate() {
                if i < history {
                    without.observe(*e, o.view());
                }
                with.observe(*e, o.view());
            }
            let pairs = far
                .iter()
                .map(|&x| (without.estimate(x, now).mean, with.estimate(x, now).mean))
                .collect();
            (k, pairs)
        })
        .collect()
}

/// One odd pass (8 × nominal) by one robot moves no edge far from it by
/// more than 10 % in another robot's estimates (what its Nav2 route
/// server is pushed), after a short history (8 edges at 1.2 ×) and on a
/// fresh fleet (one normal pass, then the odd one).
#[test]
fn one_odd_pass_moves_no_far_edge_in_another_robots_estimates() {
    for (history, factor) in [(8, 1.2), (1, 1.0)] {
        for (k, pairs) in odd_pass_on(history, factor) {
            let worst = pairs
                .iter()
                .map(|&(before, after)| (after / before).ln().abs())
                .fold(0.0, f64::max);
            assert!(
                worst < 1.1f64.ln(),
                "{k}, {history} passes at {factor} x then one at 8 x: a far edge moved by {:.1} %",
                100.0 * worst.exp_m1()
            );
        }
    }
}

/// ... and a real slowdown of the whole fleet (every robot 1.5 times
/// slower on every edge) is still learned: edges driven slow are followed,
/// and edges nobody drove since move towards it, from the fleet's level.
#[test]
fn a_slowdown_of_the_whole_fleet_is_still_learned() {
    let m = big_map();
    let mut rng = synthetic::Rng::new(8);
    let robots = ["b", "r2", "r3", "r4"];
    let half = |e: EdgeIdx| mid(&m, e).0 < 17.5;
    for k in [EstimatorKind::Fleet, EstimatorKind::Spatial] {
        let mut b = est(k, &m, "b");
        let (mut t, mut seq) = (0.0, 0);
        let mut drive = |b: &mut Box<dyn Estimator>, factor: f64, passes: usize, t: &mut f64| {
            for _ in 0..passes {
                for r in robots {
                    let e = loop {
                        let e = rng.below(m.edge_count()) as EdgeIdx;
                        if half(e) {
                            break e;
                        }
                    };
                    seq += 1;
                    let tt = m.edge(e).length / 0.5 * factor * (0.03 * rng.normal()).exp();
                    b.observe(e, obs(r, seq, *t, tt).view());
                }
                *t += 10.0;
            }
        };
        drive(&mut b, 1.0, 8, &mut t);
        let now = |t: f64| ((t + 5.0) * S as f64) as u64;
        let unseen: Vec<EdgeIdx> = (0..m.edge_count() as EdgeIdx)
            .filter(|&e| !half(e))
            .collect();
        let before: f64 = unseen
            .iter()
            .map(|&e| b.estimate(e, now(t)).mean / b.prior(e).mean)
            .sum::<f64>()
            / unseen.len() as f64;
        drive(&mut b, 1.5, 12, &mut t);
        let after: f64 = unseen
            .iter()
            .map(|&e| b.estimate(e, now(t)).mean / b.prior(e).mean)
            .sum::<f64>()
            / unseen.len() as f64;
        assert!(
            after > 1.25 * before,
            "{k}: edges nobody drove since rose from {before:.2} to {after:.2} x nominal"
        );
        let driven: Vec<EdgeIdx> = (0..m.edge_count() as EdgeIdx)
            .filter(|&e| half(e))
            .collect();
        let followed = driven
            .iter()
            .map(|&e| b.estimate(e, now(t)).mean / b.prior(e).mean)
            .sum::<f64>()
            / driven.len() as f64;
        assert!(
            (followed / 1.5 - 1.0).abs() < 0.12,
            "{k}: edges driven at 1.5 x are estimated at {followed:.2} x"
        );
    }
}

/// Four robots drive random edges of a 4 × 4 grid for eight hours, one
/// traversal each every 20 s, on floors that jump now and then (an edge and
/// its reverse share one); a share `holds` of passes is held for a
/// Pareto time (3 s and up, tail index 1.2, at most 180 s) on top. Edges
/// 0 to 7 and their reverses stay smooth, and undriven in the last ten
/// minutes.
/// Returns the map, the observations and the end time (s).
fn odd_world_sim(holds: f64) -> (Arc<Map>, Vec<(EdgeIdx, Observation)>, f64) {
    let m = map();
    let rev = |x: EdgeIdx| m.edge_between(m.edge(x).dest, m.edge(x).origin).unwrap();
    let floor_of = |x: EdgeIdx| x.min(rev(x)) as usize;
    let n = m.edge_count();
    let levels = [1.0, 1.6, 3.0];
    let mut rng = synthetic::Rng::new(21);
    let mut state = vec![0usize; n];
    let end = 8.0 * 3600.0;
    let (mut out, mut seq, mut t) = (Vec::new(), 0, 0.0);
    while t < end {
        if rng.uniform() < 20.0 / 600.0 {
            state[rng.below(n)] = rng.below(3);
        }
        for q in 0..8 {
            state[floor_of(q)] = 0;
        }
        for robot in 0..4 {
            let x = rng.below(n) as EdgeIdx;
            if t > end - 600.0 && (0..8).any(|q| floor_of(x) == floor_of(q)) {
                continue;
            }
            let free =
                m.edge(x).length / 0.5 * levels[state[floor_of(x)]] * (0.05 * rng.normal()).exp();
            let hold = if rng.uniform() < holds {
                (3.0 * (1.0 - rng.uniform()).powf(-1.0 / 1.2)).min(180.0)
            } else {
                0.0
            };
            seq += 1;
            out.push((x, obs(&format!("r{robot}"), seq, t, free + hold)));
        }
        t += 20.0;
    }
    (m, out, end)
}

/// In a world where some passes are held, `spatial` learns that an
/// event's first pass may be the pass's own: one pass at 8 × nominal
/// barely moves its edge (`fleet` takes it at its word), the next normal
/// pass puts it back; a floor that really changed (two passes at 3 ×) is
/// followed from its second pass.
#[test]
fn spatial_tells_a_held_pass_from_a_floor_that_changed() {
    let (m, data, end) = odd_world_sim(0.03);
    let e: EdgeIdx = 0;
    let prior = m.edge(e).length / 0.5;
    let at = |s: f64| ((end + s) * S as f64) as u64;
    let pass =
        |robot: &str, seq: u64, s: f64, factor: f64| obs(robot, seq, end + s, prior * factor);
    let seq = data.len() as u64 + 10;
    let mut spatial = feed(EstimatorKind::Spatial, &m, &data);
    let mut fleet = feed(EstimatorKind::Fleet, &m, &data);
    let before = spatial.estimate(e, at(0.0)).mean;
    let mut inner = FleetEstimator::new(Common::new(&cfg(EstimatorKind::Spatial), &m, "r0"), &m);
    for (x, o) in &data {
        inner.observe(*x, o.view());
    }
    let r = [1.0, 2.0, 3.0].map(|z| inner.odd_share(z, 0.05));
    assert!(
        r[0] < r[1] && r[1] > 0.9 && r[2] > 0.9,
        "first passes 1, 2, 3 above their level taken for the pass's own at {r:?}: the larger, the likelier"
    );
    for est in [&mut spatial, &mut fleet] {
        est.observe(e, pass("r1", seq, 0.0, 8.0).view());
    }
    let (s1, f1) = (
        spatial.estimate(e, at(90.0)).mean,
        fleet.estimate(e, at(90.0)).mean,
    );
    assert!(
        s1 < 1.6 * before && f1 > 4.0 * before,
        "after one pass at 8 x: spatial {s1:.1} s, fleet {f1:.1} s (before {before:.1} s)"
    );
    let mut again = feed(EstimatorKind::Spatial, &m, &data);
    again.observe(e, pass("r1", seq, 0.0, 8.0).view());
    again.observe(e, pass("r2", seq + 1, 100.0, 1.0).view());
    let s2 = again.estimate(e, at(120.0)).mean;
    assert!(
        (s2 / before - 1.0).abs() < 0.1,
        "the next normal pass puts it back: {s2:.1} s (before {before:.1} s)"
    );
    let mut floor = feed(EstimatorKind::Spatial, &m, &data);
    floor.observe(e, pass("r1", seq, 0.0, 3.0).view());
    floor.observe(e, pass("r2", seq + 1, 100.0, 3.0).view());
    let s3 = floor.estimate(e, at(160.0)).mean;
    assert!(
        (s3 / (3.0 * prior) - 1.0).abs() < 0.15,
        "a floor at 3 x is followed from its second pass: {s3:.1} s (truth {:.1} s)",
        3.0 * prior
    );
}

/// ... and a quiet pass on the same floor soon after (the other way down
/// the aisle) says the same as the next pass of the edge would: a first
/// pass at 2.5 × is forgotten.
#[test]
fn a_quiet_neighbour_contradicts_a_held_pass() {
    let (m, data, end) = odd_world_sim(0.01);
    let rev = |e: EdgeIdx| m.edge_between(m.edge(e).dest, m.edge(e).origin).unwrap();
    let mut inner = FleetEstimator::new(Common::new(&cfg(EstimatorKind::Spatial), &m, "r0"), &m);
    for (x, o) in &data {
        inner.observe(*x, o.view());
    }
    // An edge learned to share its floor with its reverse.
    let e = (0..8)
        .max_by(|&a, &b| {
            inner
                .floor_shared(a, rev(a))
                .total_cmp(&inner.floor_shared(b, rev(b)))
        })
        .unwrap();
    assert!(
        inner.floor_shared(e, rev(e)) > 0.9,
        "some aisle is learned as one floor"
    );
    let rev = rev(e);
    let prior = m.edge(e).length / 0.5;
    let at = |s: f64| ((end + s) * S as f64) as u64;
    let seq = data.len() as u64 + 10;
    let mut spatial = feed(EstimatorKind::Spatial, &m, &data);
    let before = spatial.estimate(e, at(0.0)).mean;
    spatial.observe(e, obs("r1", seq, end, 2.5 * prior).view());
    let after_odd = spatial.estimate(e, at(40.0)).mean;
    spatial.observe(rev, obs("r2", seq + 1, end + 30.0, prior).view());
    let after_rev = spatial.estimate(e, at(40.0)).mean;
    assert!(
        (after_rev / before - 1.0).abs() < 0.15 && after_rev < after_odd,
        "before {before:.1} s, after a pass at 2.5 x {after_odd:.1} s, after a quiet pass the other way {after_rev:.1} s"
    );
}

/// Where no pass is held, `spatial` learns no such share: a floor that
/// changes (both ways of its aisle) is followed from its first pass, as
/// before.
#[test]
fn without_held_passes_a_changed_floor_is_followed_from_its_first_pass() {
    let (m, data, end) = odd_world_sim(0.0);
    let mut inner = FleetEstimator::new(Common::new(&cfg(EstimatorKind::Spatial), &m, "r0"), &m);
    for (x, o) in &data {
        inner.observe(*x, o.view());
    }
    for z in [0.5, 1.0, 1.5, 2.0, 3.0] {
        let r = inner.odd_share(z, 0.05);
        assert!(
            r < 0.01,
            "no pass was held, yet one {z} above its level is taken for one at {r:.2}"
        );
    }
    let e: EdgeIdx = 0;
    let rev = m.edge_between(m.edge(e).dest, m.edge(e).origin).unwrap();
    let prior = m.edge(e).length / 0.5;
    let mut spatial = feed(EstimatorKind::Spatial, &m, &data);
    let seq = data.len() as u64 + 10;
    spatial.observe(e, obs("r1", seq, end, 3.0 * prior).view());
    spatial.observe(rev, obs("r2", seq + 1, end + 30.0, 3.0 * prior).view());
    let got = spatial.estimate(e, ((end + 60.0) * S as f64) as u64).mean;
    assert!(
        (got / (3.0 * prior) - 1.0).abs() < 0.15,
        "one pass each way at 3 x: {got:.1} s (truth {:.1} s)",
        3.0 * prior
    );
}

/// A slow robot (0.7 × nominal speed) and a fast one (1.3 ×) on the same
/// floor as a nominal one: each one's speed is learned as its own, not as
/// the floors': the nominal robot's estimates of edges only they drove
/// lately stay near its own time.
#[test]
fn each_robots_speed_is_learned_as_its_own() {
    let m = map();
    let speed = |r: &str| match r {
        "slow" => 0.7,
        "fast" => 1.3,
        _ => 1.0,
    };
    let floor = |e: EdgeIdx| 1.0 + 0.5 * ((e % 5) as f64 / 4.0);
    let mut rng = synthetic::Rng::new(17);
    for k in [EstimatorKind::Fleet, EstimatorKind::Spatial] {
        let mut me = FleetEstimator::new(Common::new(&cfg(k), &m, "me"), &m);
        let (mut seq, mut t) = (0, 0.0);
        let mut last_by: Vec<&str> = vec![""; m.edge_count()];
        for _ in 0..150 {
            for r in ["me", "slow", "fast"] {
                let e = rng.below(m.edge_count()) as EdgeIdx;
                seq += 1;
                let tt = m.edge(e).length / 0.5 * floor(e) / speed(r) * (0.03 * rng.normal()).exp();
                me.observe(e, obs(r, seq, t, tt).view());
                last_by[e as usize] = r;
            }
            t += 20.0;
        }
        let now = ((t + 10.0) * S as f64) as u64;
        let (w_me, _) = me.robot_factor("me", now);
        for (r, s) in [("slow", 0.7f64), ("fast", 1.3)] {
            let (w, _) = me.robot_factor(r, now);
            assert!(
                ((w - w_me) + s.ln()).abs() < 0.07,
                "{k}: {r}'s factor against mine {:.3}, want {:.3}",
                w - w_me,
                -s.ln()
            );
            let theirs: Vec<EdgeIdx> = (0..m.edge_count() as EdgeIdx)
                .filter(|&e| last_by[e as usize] == r)
                .collect();
            let err = theirs
                .iter()
                .map(|&e| {
                    (me.estimate(e, now).mean / (m.edge(e).length / 0.5 * floor(e)))
                        .ln()
                        .abs()
                })
                .sum::<f64>()
                / theirs.len() as f64;
            assert!(
                err < 0.08,
                "{k}: my estimates of the {} edges {r} drove last are off by {:.1} %",
                theirs.len(),
                100.0 * err
            );
        }
    }
}

/// Every time a real fleet sees is UNIX time (about 1.8e18 ns), every
/// time the experiment sees counts from 0: estimators must answer the
/// same to either, as they only take differences of times.
#[test]
fn every_estimator_answers_the_same_in_unix_time_as_from_zero() {
    const UNIX: u64 = 1_797_000_000 * S; // December 2026
    let (m, _, data, _, now) = floors_sim(true);
    let shifted: Vec<(EdgeIdx, Observation)> = data
        .iter()
        .map(|(e, o)| {
            let mut o = o.clone();
            o.started_at += UNIX;
            o.finished_at += UNIX;
            (*e, o)
        })
        .collect();
    for kind in EstimatorKind::ALL {
        let (mut a, mut b) = (feed(kind, &m, &data), feed(kind, &m, &shifted));
        for e in 0..m.edge_count() as EdgeIdx {
            for ahead_s in [0, 600] {
                let t = now + ahead_s * S;
                let (x, y) = (a.estimate(e, t), b.estimate(e, t + UNIX));
                let close = |p: f64, q: f64| (p - q).abs() <= 1e-6 * p.abs().max(1e-9);
                assert!(
                    close(x.mean, y.mean) && close(x.variance, y.variance),
                    "{kind}, edge {e}, {ahead_s} s on: from zero {x:?}, in UNIX time {y:?}"
                );
            }
        }
    }
}

/// A pass that arrives after its robot's factor has moved on (a peer's
/// observation fetched late) is measured against a robot factor that may
/// have changed since: that staleness is extra noise, so the pass moves
/// its edge less than the same pass by a robot known only as of then.
#[test]
fn a_late_pass_counts_for_less_once_its_robot_has_moved_on() {
    let m = map();
    let (a, b) = (0, m.edge_count() as EdgeIdx - 1);
    let nominal = |e: EdgeIdx| m.edge(e).length / 0.5;
    for k in [EstimatorKind::Fleet, EstimatorKind::Spatial] {
        // The share of the way to the pass's 2 x that edge `a` moves.
        let moved = |late_by: &str| {
            let mut e = est(k, &m, "me");
            e.observe(a, obs("q", 1, 0.0, nominal(a)).view());
            e.observe(b, obs("r", 1, 1e6, nominal(b)).view());
            e.observe(a, obs(late_by, 2, 100.0, 2.0 * nominal(a)).view());
            (e.estimate_mean(a, 100 * S) / nominal(a)).ln() / 2f64.ln()
        };
        let (late, timely) = (moved("r"), moved("s"));
        assert!(
            late > 0.0 && late < timely,
            "{k}: a pass at 2 x by a robot heard of 11 days later moves its edge {:.0} % of the way, by a robot heard of then {:.0} %",
            100.0 * late,
            100.0 * timely
        );
    }
}

/// One pass, however odd, moves the fleet-wide level (the starting point
/// of every edge nobody drove) by exactly the clip: `FLEET_CLIP_SD` sds of
/// the filters' `sqrt(edge_sd² + noise_sd²)`, shared with `FLEET_PRIOR`
/// pseudo-passes of a nominal floor.
#[test]
fn one_pass_at_8x_moves_an_unseen_edge_by_the_clip() {
    use crate::fleet::{FLEET_CLIP_SD, FLEET_PRIOR};
    let m = map();
    let c = cfg(EstimatorKind::Fleet);
    let nominal = |e: EdgeIdx| m.edge(e).length / 0.5;
    let unseen = m.edge_count() as EdgeIdx - 1;
    let mut e = est(EstimatorKind::Fleet, &m, "me");
    e.observe(0, obs("q", 1, 0.0, 8.0 * nominal(0)).view());
    let moved = (e.estimate_mean(unseen, 1_000_000 * S) / nominal(unseen)).ln();
    let clip =
        FLEET_CLIP_SD * (c.edge_sd.powi(2) + c.noise_sd.powi(2)).sqrt() / (1.0 + FLEET_PRIOR);
    assert!(
        (moved - clip).abs() < 1e-12,
        "an unseen edge moved {moved:.6} in log, the clip is {clip:.6}"
    );
}

/// A slow robot (0.7 × nominal speed) alone on two edges: its slowness is
/// learned as its own where it shares edges with a nominal robot, so once
/// those two edges' filters have reverted, their long-run level lies below
/// the slow robot's times. Not at nominal: a robot 2.4 prior sds
/// (`robot_sd`) off nominal leaves about half its slowness (in log) on
/// the edges only it drives (1.19 × here).
#[test]
fn a_slow_robots_passes_leave_no_slow_floor_behind() {
    let m = map();
    let n = m.edge_count();
    let nominal = |e: EdgeIdx| m.edge(e).length / 0.5;
    for k in [EstimatorKind::Fleet, EstimatorKind::Spatial] {
        let mut rng = synthetic::Rng::new(5);
        let mut e = est(k, &m, "me");
        let (mut seq, mut t) = (0, 0.0);
        for i in 0..300u64 {
            let shared = 2 + rng.below(n - 2) as EdgeIdx;
            seq += 1;
            let tt = nominal(shared) * (0.03 * rng.normal()).exp();
            e.observe(shared, obs("me", seq, t, tt).view());
            let x = if i % 2 == 0 {
                (i / 2 % 2) as EdgeIdx
            } else {
                2 + rng.below(n - 2) as EdgeIdx
            };
            seq += 1;
            let tt = nominal(x) / 0.7 * (0.03 * rng.normal()).exp();
            e.observe(x, obs("slow", seq, t, tt).view());
            t += 20.0;
        }
        let far = ((t + 1e6) * S as f64) as u64;
        for only_slow in [0, 1] {
            let got = e.estimate_mean(only_slow, far) / nominal(only_slow);
            assert!(
                got > 1.0 && got < 1.0 / 0.7,
                "{k}: edge {only_slow}, driven only by the robot at 0.7 x, is {got:.2} x nominal in the long run, want between 1 and its times' {:.2} x",
                1.0 / 0.7
            );
        }
    }
}

/// `spatial`: a pass taken for its own with share `odd` says nothing of
/// the floor with that share: it enters its edge's long-run level and the
/// fleet's with weight `1 - odd`.
#[test]
fn a_pass_enters_the_levels_less_the_share_taken_for_its_own() {
    let (m, data, _) = odd_world_sim(0.03);
    let mut inner = FleetEstimator::new(Common::new(&cfg(EstimatorKind::Spatial), &m, "r0"), &m);
    let mut want = vec![0.0; m.edge_count()];
    let (mut fleet, mut taken_as_own) = (0.0, 0);
    for (x, o) in &data {
        inner.observe(*x, o.view());
        let (_, _, odd) = inner.level_weights(*x);
        want[*x as usize] += 1.0 - odd;
        fleet += 1.0 - odd;
        taken_as_own += usize::from(odd > 0.5);
    }
    assert!(
        taken_as_own >= 10,
        "only {taken_as_own} passes were taken as more likely their own"
    );
    for (e, want) in want.iter().enumerate() {
        let (got, _, _) = inner.level_weights(e as EdgeIdx);
        assert!(
            (got - want).abs() < 1e-9,
            "edge {e}'s level weighs {got:.4} passes, want {want:.4}"
        );
    }
    let (_, got, _) = inner.level_weights(0);
    assert!(
        (got - fleet).abs() < 1e-6,
        "the fleet's level weighs {got:.4} passes, want {fleet:.4}"
    );
}

/// Zone tying: one pass on an edge moves an unseen edge of its zone by
/// the zone filter's gain, with the robot's uncertainty and the passing
/// edge's own deviation from its zone (half the stationary variance) as
/// noise; an edge of another zone stays at the fleet's level.
#[test]
fn zone_tying_moves_an_unseen_edge_of_the_zone_by_the_zone_filters_gain() {
    let m = map();
    let c = EstimatorConfig {
        zone_tying: true,
        ..cfg(EstimatorKind::Fleet)
    };
    let n = m.edge_count() as EdgeIdx;
    let a: EdgeIdx = 0;
    let same = (1..n).find(|&e| m.edge_zone(e) == m.edge_zone(a)).unwrap();
    let other = (1..n).find(|&e| m.edge_zone(e) != m.edge_zone(a)).unwrap();
    let nominal = |e: EdgeIdx| m.edge(e).length / 0.5;
    let mut e = build(&c, m.clone(), "me").unwrap();
    let y = 1.5f64.ln();
    e.observe(a, obs("q", 1, 0.0, 1.5 * nominal(a)).view());
    let mut log_moved = |x: EdgeIdx| (e.estimate_mean(x, 0) / nominal(x)).ln();
    let (got_same, got_other) = (log_moved(same), log_moved(other));
    // The pass's own update: a fresh edge and a fresh robot.
    let (su, sw, noise) = (c.edge_sd.powi(2), c.robot_sd.powi(2), c.noise_sd.powi(2));
    let s = su + sw + noise;
    let (w_mean, w_var) = (sw / s * y, sw * (su + noise) / s);
    let fleet = (y - w_mean) / (1.0 + crate::fleet::FLEET_PRIOR);
    let zone = fleet + su / (su + noise + 0.5 * su + w_var) * (y - fleet - w_mean);
    assert!(
        (got_same - zone).abs() < 1e-12 && (got_other - fleet).abs() < 1e-12,
        "an unseen edge of the zone moved {got_same:.6} (want {zone:.6}), of another zone {got_other:.6} (want {fleet:.6})"
    );
    // A later pass elsewhere in the zone, made before the zone's factor was
    // last updated (fetched late), counts for less than one made then: the
    // zone's factor may have moved in between.
    let third = (1..n)
        .find(|&e| e != same && m.edge_zone(e) == m.edge_zone(a))
        .unwrap();
    let zone_moved = |first_s: f64| {
        let mut e = build(&c, m.clone(), "me").unwrap();
        e.observe(a, obs("q", 1, first_s, 1.5 * nominal(a)).view());
        let before = (e.estimate_mean(same, 0) / nominal(same)).ln();
        e.observe(third, obs("p", 1, 0.0, 2.0 * nominal(third)).view());
        (e.estimate_mean(same, 0) / nominal(same)).ln() - before
    };
    let (late, timely) = (zone_moved(1000.0), zone_moved(0.0));
    assert!(
        late > 0.0 && late < timely,
        "a pass at 2 x made 1000 s before the zone's last update moved an unseen edge of it {late:.4}, one made with it {timely:.4}"
    );
}
