use protocol::codec::Encode as _;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use proptest::prelude::*;

use super::*;

fn obs(robot: &str, seq: u64, o: &str, d: &str, finished_s: u64) -> Observation {
    let finished_at = finished_s * NS;
    Observation {
        robot: robot.into(),
        seq,
        origin: o.into(),
        dest: d.into(),
        started_at: finished_at.saturating_sub(2 * NS),
        finished_at,
        travel_time_s: 2.0,
        held_s: 0.0,
    }
}
const NS: u64 = ontology::NS_PER_S;

fn keys(v: &[Observation]) -> Vec<(String, u64)> {
    v.iter().map(|o| (o.robot.clone(), o.seq)).collect()
}

#[test]
fn deduplicates_on_robot_and_seq() {
    let mut s = Store::in_memory(Retention::default());
    assert!(s.insert(obs("r1", 1, "a", "b", 10)).unwrap());
    assert!(!s.insert(obs("r1", 1, "a", "b", 10)).unwrap());
    // Same (robot, seq) with different content is still the same observation.
    assert!(!s.insert(obs("r1", 1, "b", "c", 99)).unwrap());
    assert!(s.insert(obs("r2", 1, "a", "b", 11)).unwrap());
    assert_eq!(
        s.insert_batch(vec![
            obs("r1", 1, "a", "b", 10),
            obs("r1", 2, "a", "b", 12),
            obs("r1", 2, "a", "b", 12)
        ])
        .unwrap(),
        1
    );
    assert!(!s.insert_own(obs("r2", 1, "a", "b", 11)).unwrap());
    assert_eq!(s.len(), 3);
    assert_eq!(s.edge_count(), 1);
    assert_eq!(s.count_edge("a", "b"), 3);
    assert!(s.contains("r1", 2) && !s.contains("r1", 3) && !s.contains("r9", 1));
    assert_eq!(s.robots(), vec!["r1".to_string(), "r2".to_string()]);
}

#[test]
fn held_seqs_lists_each_robots_seqs_in_the_window() {
    let mut s = Store::in_memory(Retention::default());
    s.insert_batch(vec![
        obs("r2", 1, "a", "b", 10),
        obs("r1", 1, "a", "b", 11),
        obs("r1", 2, "b", "c", 20),
        obs("r1", 3, "a", "b", 30),
        obs("r2", 2, "b", "c", 31),
    ])
    .unwrap();
    let sorted = |v: Vec<(&str, Vec<u64>)>| -> Vec<(String, Vec<u64>)> {
        v.into_iter()
            .map(|(r, mut s)| {
                s.sort();
                (r.to_string(), s)
            })
            .collect()
    };
    assert_eq!(
        sorted(s.held_seqs(0)),
        vec![("r1".into(), vec![1, 2, 3]), ("r2".into(), vec![1, 2])]
    );
    assert_eq!(
        sorted(s.held_seqs(20 * NS)),
        vec![("r1".into(), vec![2, 3]), ("r2".into(), vec![2])]
    );
    assert!(s.held_seqs(32 * NS).is_empty());
}

#[test]
fn refuses_invalid_observations() {
    let mut s = Store::in_memory(Retention::default());
    let bad = Observation {
        seq: 0,
        ..obs("r1", 1, "a", "b", 10)
    };
    assert!(matches!(
        s.insert(bad.clone()),
        Err(StoreError::Invalid(ObservationError::ZeroSeq))
    ));
    assert!(matches!(
        s.insert_batch(vec![obs("r1", 1, "a", "b", 10), bad]),
        Err(StoreError::Invalid(_))
    ));
    assert!(s.is_empty(), "a refused batch inserts nothing");
    assert!(matches!(
        s.next_seq("a/b"),
        Err(StoreError::Invalid(ObservationError::Robot(_)))
    ));
}

#[test]
fn insert_many_marked_says_which_were_new() {
    let mut s = Store::in_memory(Retention::unbounded());
    s.insert(obs("r1", 1, "a", "b", 10)).unwrap();
    let batch = vec![
        obs("r1", 1, "a", "b", 10), // held already
        obs("r2", 1, "a", "b", 11),
        obs("r2", 1, "a", "b", 11), // repeated within the batch
        obs("r1", 2, "b", "a", 12),
    ];
    let mut stored = vec![true; 9];
    assert_eq!(s.insert_many_marked(&batch, &mut stored).unwrap(), 2);
    assert_eq!(stored, [false, true, false, true]);
    let bad = Observation {
        seq: 0,
        ..obs("r3", 1, "a", "b", 10)
    };
    assert!(s.insert_many_marked(&[bad], &mut stored).is_err());
    assert!(stored.is_empty(), "a refused batch marks nothing");
    assert_eq!(s.len(), 3);
}

#[test]
fn newest_queries_order_and_filter() {
    let mut s = Store::in_memory(Retention::unbounded());
    // Out of order on purpose: exercises the binary-search insert.
    for (r, seq, t) in [
        ("r1", 1, 30),
        ("r2", 1, 10),
        ("r1", 2, 50),
        ("r2", 2, 20),
        ("r1", 3, 40),
    ] {
        s.insert(obs(r, seq, "a", "b", t)).unwrap();
    }
    s.insert(obs("r3", 1, "b", "a", 5)).unwrap();
    let times = |v: Vec<Observation>| v.iter().map(|o| o.finished_at / NS).collect::<Vec<_>>();
    assert_eq!(times(s.newest("a", "b", 3)), vec![50, 40, 30]);
    assert_eq!(times(s.newest_by_robot("a", "b", "r2", 5)), vec![20, 10]);
    assert!(s.newest_by_robot("a", "b", "r3", 5).is_empty());
    assert!(s.newest("x", "y", 5).is_empty());
    assert_eq!(s.newest_finished_at("a", "b"), Some(50 * NS));
    assert_eq!(s.newest_finished_at("a", "x"), None);
    assert_eq!(times(s.newest_per_edge()), vec![50, 5]);
    assert_eq!(times(s.iter().collect()), vec![10, 20, 30, 40, 50, 5]);
    let q = Query {
        since: Some(20 * NS),
        until: Some(40 * NS),
        ..Query::edge("a", "b")
    };
    assert_eq!(times(s.query(&q)), vec![20, 30, 40]);
    let q = Query {
        limit_per_edge: Some(1),
        ..Query::default()
    };
    assert_eq!(times(s.query(&q)), vec![50, 5]);
    let only_ab = s.query_matching(|o, d| o == "a" && d == "b", &Query::default());
    assert_eq!(only_ab.len(), 5);
}

/// The reference: a plain list, filtered and sorted the slow way.
fn reference(all: &[Observation], retention: Retention, q: &Query) -> Vec<Observation> {
    let mut uniq: Vec<Observation> = Vec::new();
    for o in all {
        if !uniq.iter().any(|u| u.robot == o.robot && u.seq == o.seq) {
            uniq.push(o.clone());
        }
    }
    let order = |a: &Observation, b: &Observation| {
        (&a.origin, &a.dest, a.finished_at, &a.robot, a.seq).cmp(&(
            &b.origin,
            &b.dest,
            b.finished_at,
            &b.robot,
            b.seq,
        ))
    };
    uniq.sort_by(order);
    // Retention: newest per_edge of each edge (the inserts below never age anything out).
    let mut kept: Vec<Observation> = Vec::new();
    for o in &uniq {
        let newer = uniq
            .iter()
            .filter(|u| u.origin == o.origin && u.dest == o.dest && order(u, o).is_gt())
            .count();
        if retention.per_edge.is_none_or(|n| newer < n) {
            kept.push(o.clone());
        }
    }
    let mut out: Vec<Observation> = kept
        .into_iter()
        .filter(|o| q.origin.as_ref().is_none_or(|x| *x == o.origin))
        .filter(|o| q.dest.as_ref().is_none_or(|x| *x == o.dest))
        .filter(|o| q.robot.as_ref().is_none_or(|x| *x == o.robot))
        .filter(|o| q.since.is_none_or(|s| o.finished_at >= s))
        .filter(|o| q.until.is_none_or(|u| o.finished_at <= u))
        .collect();
    if let Some(n) = q.limit_per_edge {
        let all = out.clone();
        out.retain(|o| {
            all.iter()
                .filter(|u| u.origin == o.origin && u.dest == o.dest && order(u, o).is_gt())
                .count()
                < n
        });
    }
    out
}

/// Observations with distinct `(robot, seq)`, then a random arrival order
/// with repeats (an honest mesh: the same key always carries the same content).
fn arb_arrivals() -> impl Strategy<Value = Vec<Observation>> {
    proptest::collection::btree_map(("r[1-4]", 1u64..12), ("[a-c]", "[a-c]", 0u64..30), 0..60)
        .prop_map(|m| {
            m.into_iter()
                .map(|((r, seq), (o, d, t))| obs(&r, seq, &o, &d, t + 3))
                .collect::<Vec<_>>()
        })
        .prop_flat_map(|pool| {
            let n = pool.len();
            let picks = proptest::collection::vec(0..n.max(1), 0..(n * 2 + 1));
            (Just(pool), picks)
        })
        .prop_map(|(pool, picks)| {
            picks
                .into_iter()
                .filter_map(|i| pool.get(i).cloned())
                .collect()
        })
}

fn arb_query() -> impl Strategy<Value = Query> {
    (
        proptest::option::of("[a-d]"),
        proptest::option::of("[a-d]"),
        proptest::option::of(0u64..40),
        proptest::option::of(0u64..40),
        proptest::option::of(0usize..5),
        proptest::option::of("r[1-5]"),
    )
        .prop_map(
            |(origin, dest, since, until, limit_per_edge, robot)| Query {
                origin,
                dest,
                since: since.map(|s| s * NS),
                until: until.map(|u| u * NS),
                limit_per_edge,
                robot,
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    #[test]
    fn queries_match_a_brute_force_reference(
        all in arb_arrivals(),
        queries in proptest::collection::vec(arb_query(), 1..8),
        per_edge in proptest::option::of(1usize..6),
        batched in any::<bool>(),
    ) {
        let retention = Retention { per_edge, max_age_ns: None };
        let mut s = Store::in_memory(retention);
        if batched {
            s.insert_batch(all.clone()).unwrap();
        } else {
            for o in &all {
                s.insert(o.clone()).unwrap();
            }
        }
        let everything = reference(&all, retention, &Query::default());
        prop_assert_eq!(s.len(), everything.len());
        prop_assert_eq!(s.iter().collect::<Vec<_>>(), everything.clone());
        for q in &queries {
            prop_assert_eq!(s.query(q), reference(&all, retention, q), "query {:?}", q);
        }
        for o in &everything {
            prop_assert!(s.contains(&o.robot, o.seq));
            let newest = s.newest(&o.origin, &o.dest, 2);
            let r = reference(&all, retention, &Query { limit_per_edge: Some(2), ..Query::edge(&o.origin, &o.dest) });
            prop_assert_eq!(newest, r.into_iter().rev().collect::<Vec<_>>());
        }
    }
}

/// Held ranges per robot, sorted and disjoint, as a fetch's `have` carries.
fn arb_held() -> impl Strategy<Value = std::collections::BTreeMap<String, Vec<(u64, u64)>>> {
    proptest::collection::btree_map(
        "r[1-5]",
        proptest::collection::vec((0u64..12, 0u64..4), 0..4).prop_map(|spans| {
            let mut out: Vec<(u64, u64)> = Vec::new();
            let mut next = 0;
            for (gap, len) in spans {
                let lo = next + gap;
                out.push((lo, lo + len));
                next = lo + len + 2;
            }
            out
        }),
        0..5,
    )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(256))]
    #[test]
    fn a_query_lacking_what_is_held_is_the_query_with_the_held_left_out(
        all in arb_arrivals(),
        queries in proptest::collection::vec(arb_query(), 1..6),
        held in arb_held(),
    ) {
        let mut s = Store::in_memory(Retention::default());
        s.insert_batch(all).unwrap();
        let is_held = |robot: &str, seq: u64| {
            held.get(robot).is_some_and(|rs| rs.iter().any(|&(lo, hi)| lo <= seq && seq <= hi))
        };
        for q in &queries {
            let want: Vec<Observation> =
                s.query(q).into_iter().filter(|o| !is_held(&o.robot, o.seq)).collect();
            let got: Vec<Observation> = s
                .query_lacking(|_, _| true, q, |r| held.get(r).map(Vec::as_slice))
                .into_iter()
                .map(|o| o.to_owned())
                .collect();
            prop_assert_eq!(got, want, "query {:?}, held {:?}", q, held);
        }
    }
}

#[test]
fn retention_bounds_each_edge() {
    let mut s = Store::in_memory(Retention {
        per_edge: Some(3),
        max_age_ns: None,
    });
    for seq in 1..=10 {
        s.insert(obs("r1", seq, "a", "b", seq * 10)).unwrap();
        s.insert(obs("r2", seq, "b", "c", seq * 10)).unwrap();
    }
    assert_eq!(s.count_edge("a", "b"), 3);
    assert_eq!(s.len(), 6);
    assert_eq!(
        keys(&s.newest("a", "b", 10)),
        vec![("r1".into(), 10), ("r1".into(), 9), ("r1".into(), 8)]
    );
    // Something older than all that is kept is not new: it would go at once.
    assert!(!s.insert(obs("r3", 1, "a", "b", 5)).unwrap());
    assert!(!s.contains("r3", 1));
    // The seq high-water mark stays, even though the observations are gone.
    assert_eq!(s.next_seq("r1").unwrap(), 11);
    let before = s.approx_heap_bytes();
    for seq in 11..=2000 {
        s.insert(obs("r1", seq, "a", "b", seq * 10)).unwrap();
    }
    assert_eq!(s.len(), 6);
    assert!(
        s.approx_heap_bytes() <= before + 1024,
        "memory grows: {before} -> {}",
        s.approx_heap_bytes()
    );
}

#[test]
fn retention_bounds_age() {
    let mut s = Store::in_memory(Retention {
        per_edge: None,
        max_age_ns: Some(100 * NS),
    });
    s.insert(obs("r1", 1, "a", "b", 10)).unwrap();
    s.insert(obs("r1", 2, "c", "d", 70)).unwrap();
    s.insert(obs("r1", 3, "a", "b", 100)).unwrap();
    assert_eq!(s.len(), 3);
    // The store's clock moves to 160: "a->b"@10 is now too old; "c->d"@70,
    // on an edge nobody touches, is not yet.
    s.insert(obs("r1", 4, "e", "f", 160)).unwrap();
    assert!(!s.contains("r1", 1), "aged out");
    assert!(s.contains("r1", 2) && s.contains("r1", 3));
    assert!(
        !s.insert(obs("r2", 1, "a", "b", 20)).unwrap(),
        "too old to keep"
    );
    // An explicit "now" ages the rest.
    assert_eq!(s.prune(255 * NS).unwrap(), 2);
    assert_eq!(keys(&s.iter().collect::<Vec<_>>()), vec![("r1".into(), 4)]);
}

#[test]
fn next_seq_continues_past_known_observations() {
    let mut s = Store::in_memory(Retention::default());
    assert_eq!(s.next_seq("me").unwrap(), 1);
    assert_eq!(s.next_seq("me").unwrap(), 2);
    s.insert(obs("me", 7, "a", "b", 10)).unwrap();
    assert_eq!(s.next_seq("me").unwrap(), 8);
    let o = s.record_own(obs("me", 0, "a", "b", 11)).unwrap();
    assert_eq!(o.seq, 9);
    assert!(s.contains("me", 9));
    assert_eq!(s.next_seq("other").unwrap(), 1);
}

#[test]
fn durable_store_survives_drop_and_reopen() {
    let dir = tempfile::tempdir().unwrap();
    {
        let mut s = Store::open(dir.path(), Retention::default()).unwrap();
        assert!(s.is_durable());
        assert_eq!(s.path(), Some(dir.path().join("store.redb").as_path()));
        for _ in 0..3 {
            let seq = s.next_seq("me").unwrap();
            assert!(s.insert_own(obs("me", seq, "a", "b", 10 + seq)).unwrap());
        }
        s.record_own(obs("me", 0, "b", "a", 20)).unwrap();
        assert!(s.insert(obs("peer", 5, "a", "b", 9)).unwrap());
        assert_eq!(
            s.insert_batch(vec![
                obs("peer", 6, "b", "c", 30),
                obs("peer", 7, "b", "c", 31)
            ])
            .unwrap(),
            2
        );
        // An allocated but unused seq must not come back either.
        assert_eq!(s.next_seq("me").unwrap(), 5);
        // Dropped without flush: Eventual commits are still in the file for
        // the next open in this process.
    }
    let mut s = Store::open(dir.path(), Retention::default()).unwrap();
    assert_eq!(s.len(), 7);
    assert_eq!(s.skipped_on_open(), 0);
    for (r, seq) in [
        ("me", 1),
        ("me", 2),
        ("me", 3),
        ("me", 4),
        ("peer", 5),
        ("peer", 6),
        ("peer", 7),
    ] {
        assert!(s.contains(r, seq), "{r}/{seq}");
    }
    assert_eq!(s.newest("a", "b", 1)[0], obs("me", 3, "a", "b", 13));
    assert_eq!(s.next_seq("me").unwrap(), 6);
    assert!(
        !s.insert(obs("peer", 5, "a", "b", 9)).unwrap(),
        "dedup survives reopen"
    );
}

#[test]
fn seq_survives_retention_across_restart() {
    let dir = tempfile::tempdir().unwrap();
    let keep_two = Retention {
        per_edge: Some(2),
        max_age_ns: None,
    };
    {
        let mut s = Store::open(dir.path(), keep_two).unwrap();
        for t in 0..6 {
            s.record_own(obs("me", 0, "a", "b", 10 + t)).unwrap();
        }
        assert_eq!(s.len(), 2);
    }
    {
        // Retention dropped seqs 1..=4 on disk too.
        let s = Store::open(dir.path(), Retention::unbounded()).unwrap();
        assert_eq!(
            keys(&s.iter().collect::<Vec<_>>()),
            vec![("me".into(), 5), ("me".into(), 6)]
        );
    }
    // A tighter policy on reopen applies to the file as well.
    {
        let s = Store::open(
            dir.path(),
            Retention {
                per_edge: Some(1),
                max_age_ns: None,
            },
        )
        .unwrap();
        assert_eq!(s.len(), 1);
    }
    let mut s = Store::open(dir.path(), Retention::unbounded()).unwrap();
    assert_eq!(s.len(), 1);
    assert_eq!(s.next_seq("me").unwrap(), 7);
}

#[test]
fn second_open_of_same_dir_is_a_typed_error() {
    let dir = tempfile::tempdir().unwrap();
    let _s = Store::open(dir.path(), Retention::default()).unwrap();
    let err = Store::open(dir.path(), Retention::default()).unwrap_err();
    assert!(matches!(err, StoreError::Locked { .. }), "{err}");
    assert!(err.to_string().contains("store.redb"), "{err}");
}

#[test]
fn corrupt_file_is_a_typed_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("store.redb");
    for garbage in [
        b"this is not a redb database at all".repeat(200),
        vec![0u8; 4096],
        vec![],
    ] {
        std::fs::write(&path, &garbage).unwrap();
        match Store::open(dir.path(), Retention::default()) {
            Err(err @ StoreError::Open { .. }) => {
                assert!(err.to_string().contains("store.redb"), "{err}")
            }
            // redb treats an empty file as a new database.
            Ok(s) if garbage.is_empty() => assert!(s.is_empty()),
            other => panic!("garbage of {} bytes gave {other:?}", garbage.len()),
        }
    }
    // A real store with its middle scribbled over: an error or a store, never a panic.
    let dir = tempfile::tempdir().unwrap();
    {
        let mut s = Store::open(dir.path(), Retention::default()).unwrap();
        s.insert_batch((1..500).map(|i| obs("p", i, "a", "b", i)).collect())
            .unwrap();
        s.flush().unwrap();
    }
    let path = dir.path().join("store.redb");
    let mut bytes = std::fs::read(&path).unwrap();
    let mid = bytes.len() / 2;
    for b in &mut bytes[mid..mid + 512] {
        *b ^= 0x5a;
    }
    std::fs::write(&path, &bytes).unwrap();
    if let Ok(s) = Store::open(dir.path(), Retention::default()) {
        assert!(s.len() + s.skipped_on_open() <= 499);
    }
    // A file that is a directory cannot be opened at all.
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("store.redb")).unwrap();
    let err = Store::open(dir.path(), Retention::default()).unwrap_err();
    assert!(err.to_string().contains("store.redb"), "{err}");
}

#[test]
fn undecodable_records_are_skipped_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    {
        let mut s = Store::open(dir.path(), Retention::default()).unwrap();
        s.insert(obs("p", 1, "a", "b", 10)).unwrap();
        s.insert(obs("p", 2, "a", "b", 11)).unwrap();
    }
    {
        // Write records behind the store's back: one that does not decode,
        // one from a future format version, one that disagrees with its key.
        let db = redb::Database::create(dir.path().join("store.redb")).unwrap();
        let t = db.begin_write().unwrap();
        {
            let table: redb::TableDefinition<(&str, u64), &[u8]> =
                redb::TableDefinition::new("observations");
            let mut table = t.open_table(table).unwrap();
            table
                .insert(("p", 3), [1u8, 0xff, 0xff].as_slice())
                .unwrap();
            let mut future = obs("p", 4, "a", "b", 12).encode();
            future[0] = 99;
            table.insert(("p", 4), future.as_slice()).unwrap();
            table
                .insert(("p", 5), obs("q", 5, "a", "b", 12).encode().as_slice())
                .unwrap();
        }
        t.commit().unwrap();
    }
    let s = Store::open(dir.path(), Retention::default()).unwrap();
    assert_eq!(s.len(), 2);
    assert_eq!(s.skipped_on_open(), 3);
}

const WRITER_ENV: &str = "KNOWMESH_STORE_TEST_WRITER_DIR";

/// Runs in the child process: writes own observations forever, printing each
/// seq only after `insert_own` returned.
fn act_as_writer(dir: &str) -> ! {
    use std::io::Write;
    let mut s = Store::open(Path::new(dir), Retention::default()).expect("writer opens the store");
    let mut out = std::io::stdout();
    let mut t = 10;
    loop {
        t += 1;
        let seq = s.next_seq("w1").expect("next_seq");
        s.insert_own(obs("w1", seq, "a", "b", t))
            .expect("insert_own");
        writeln!(out, "committed {seq}")
            .and_then(|_| out.flush())
            .expect("stdout");
        // Peer traffic in between, so the kill may land in any kind of write.
        let peers: Vec<Observation> = (0..20)
            .map(|i| obs("peer", t * 100 + i, "b", "c", t))
            .collect();
        s.insert_batch(peers).expect("insert_batch");
    }
}

#[test]
fn killed_writer_loses_nothing_it_committed() {
    if let Ok(dir) = std::env::var(WRITER_ENV) {
        act_as_writer(&dir);
    }
    let dir = tempfile::tempdir().unwrap();
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "tests::killed_writer_loses_nothing_it_committed",
            "--nocapture",
            "--test-threads=1",
        ])
        .env(WRITER_ENV, dir.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { break };
            if let Some(seq) = line
                .strip_prefix("committed ")
                .and_then(|s| s.trim().parse::<u64>().ok())
            {
                let _ = tx.send(seq);
            }
        }
    });
    // Let it commit a few, then kill it at an arbitrary point.
    let deadline = Instant::now() + Duration::from_secs(30);
    let mut printed = Vec::new();
    while printed.len() < 25 && Instant::now() < deadline {
        if let Ok(seq) = rx.recv_timeout(Duration::from_millis(100)) {
            printed.push(seq);
        }
    }
    std::thread::sleep(Duration::from_millis(7));
    let pid = child.id() as libc::pid_t;
    // SAFETY: a plain syscall on the pid of a child we spawned and have not reaped.
    let rc = unsafe { libc::kill(pid, libc::SIGKILL) };
    assert_eq!(rc, 0, "kill failed");
    let status = child.wait().unwrap();
    assert!(!status.success());
    reader.join().unwrap();
    printed.extend(rx.try_iter());
    assert!(
        printed.len() >= 25,
        "the writer committed only {} observations in 30 s",
        printed.len()
    );
    let mut s = Store::open(dir.path(), Retention::default()).unwrap();
    let last = *printed.iter().max().unwrap();
    for seq in printed.iter().copied().chain(1..=last) {
        assert!(
            s.contains("w1", seq),
            "committed seq {seq} lost (last printed {last})"
        );
    }
    assert!(s.next_seq("w1").unwrap() > last);
}

#[test]
fn write_behind_is_visible_at_once_and_durable_after_a_write() {
    let dir = tempfile::tempdir().unwrap();
    {
        let mut store = Store::open(dir.path(), Retention::default()).unwrap();
        store.set_write_behind(true);
        let batch: Vec<Observation> = (1..=10).map(|s| obs("peer", s, "a", "b", s)).collect();
        assert_eq!(store.insert_batch(batch).unwrap(), 10);
        // Queries see them before they reach the disk.
        assert_eq!(store.count_edge("a", "b"), 10);
        assert_eq!(store.deferred_len(), 10);
        assert_eq!(store.write_deferred().unwrap(), 10);
        assert_eq!(store.deferred_len(), 0);
        store
            .insert_batch(vec![obs("peer", 11, "a", "b", 11)])
            .unwrap();
        // An own commit takes the pending ones along.
        store.record_own(obs("me", 0, "b", "a", 12)).unwrap();
        assert_eq!(store.deferred_len(), 0);
        store
            .insert_batch(vec![obs("peer", 12, "a", "b", 13)])
            .unwrap();
        // Dropped without flush: the drop writes them.
    }
    let store = Store::open(dir.path(), Retention::default()).unwrap();
    assert_eq!(store.count_edge("a", "b"), 12);
    assert_eq!(store.count_edge("b", "a"), 1);
}

#[test]
fn the_write_behind_syncs_the_disk_only_once_the_last_sync_is_old() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path(), Retention::default()).unwrap();
    store.set_write_behind(true);
    store
        .insert_batch(vec![obs("peer", 1, "a", "b", 1)])
        .unwrap();
    // Opening synced: within WRITE_BEHIND_SYNC of it, written, not synced.
    assert_eq!(
        store
            .write_behind(Duration::ZERO, WRITE_BEHIND_SYNC)
            .unwrap(),
        1
    );
    assert!(store.unsynced(), "a write-behind soon after a sync syncs");
    // An own commit syncs what came before it.
    store.record_own(obs("me", 0, "b", "a", 2)).unwrap();
    assert!(!store.unsynced(), "an own commit left a write unsynced");
    store
        .insert_batch(vec![obs("peer", 2, "a", "b", 3)])
        .unwrap();
    assert_eq!(
        store
            .write_behind(Duration::ZERO, WRITE_BEHIND_SYNC)
            .unwrap(),
        1
    );
    assert!(store.unsynced());
    // Nothing new, last sync recent: nothing to do.
    assert_eq!(
        store.write_deferred_synced_within(Duration::MAX).unwrap(),
        0
    );
    assert!(
        store.unsynced(),
        "synced with nothing deferred and the last sync recent"
    );
    // Nothing new, last sync old: the unsynced write is synced.
    assert_eq!(
        store.write_deferred_synced_within(Duration::ZERO).unwrap(),
        0
    );
    assert!(!store.unsynced(), "an old unsynced write stayed unsynced");
    // Something new, last sync old: written and synced.
    store
        .insert_batch(vec![obs("peer", 3, "a", "b", 4)])
        .unwrap();
    assert_eq!(
        store.write_deferred_synced_within(Duration::ZERO).unwrap(),
        1
    );
    assert!(!store.unsynced());
    // write_deferred (flush, drop) syncs an unsynced write, deferred or not.
    store
        .insert_batch(vec![obs("peer", 4, "a", "b", 5)])
        .unwrap();
    assert_eq!(
        store
            .write_behind(Duration::ZERO, WRITE_BEHIND_SYNC)
            .unwrap(),
        1
    );
    assert!(store.unsynced());
    assert_eq!(store.write_deferred().unwrap(), 0);
    assert!(!store.unsynced(), "write_deferred left a write unsynced");
    drop(store);
    let store = Store::open(dir.path(), Retention::default()).unwrap();
    assert_eq!(store.count_edge("a", "b"), 4);
    assert_eq!(store.count_edge("b", "a"), 1);
}

#[test]
fn the_write_behind_counts_deletes_it_holds_and_syncs_when_it_holds_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let retention = Retention {
        per_edge: Some(1),
        max_age_ns: None,
    };
    let mut store = Store::open(dir.path(), retention).unwrap();
    store.set_write_behind(true);
    store
        .insert_batch(vec![obs("peer", 1, "a", "b", 1)])
        .unwrap();
    assert_eq!(store.write_deferred().unwrap(), 1);
    // The newer evicts the older: one put and one delete held, both young.
    store
        .insert_batch(vec![obs("peer", 2, "a", "b", 2)])
        .unwrap();
    assert_eq!(
        store.write_behind(Duration::MAX, Duration::ZERO).unwrap(),
        0,
        "a young put and delete were written before they were old or many"
    );
    // Written without a sync (the last one is recent), then nothing held:
    // the tick syncs the unsynced write at once, whatever the age span.
    assert_eq!(
        store.write_deferred_synced_within(Duration::MAX).unwrap(),
        1
    );
    assert!(store.unsynced());
    assert_eq!(
        store.write_behind(Duration::MAX, Duration::ZERO).unwrap(),
        0
    );
    assert!(
        !store.unsynced(),
        "holding nothing, the tick waited on an age instead of syncing"
    );
    drop(store);
    let store = Store::open(dir.path(), retention).unwrap();
    assert_eq!(store.count_edge("a", "b"), 1, "the delete was not written");
}

#[test]
fn the_write_behind_waits_until_what_it_holds_is_old_or_many() {
    let dir = tempfile::tempdir().unwrap();
    let mut store = Store::open(dir.path(), Retention::unbounded()).unwrap();
    store.set_write_behind(true);
    store
        .insert_batch(vec![obs("peer", 1, "a", "b", 1)])
        .unwrap();
    assert_eq!(
        store
            .write_behind(Duration::MAX, WRITE_BEHIND_SYNC)
            .unwrap(),
        0
    );
    assert_eq!(store.deferred_len(), 1, "a few young ones were written");
    assert_eq!(
        store
            .write_behind(Duration::ZERO, WRITE_BEHIND_SYNC)
            .unwrap(),
        1
    );
    assert_eq!(store.deferred_len(), 0, "old ones were not written");
    let many: Vec<Observation> = (2..2 + WRITE_BEHIND_BATCH as u64)
        .map(|s| obs("peer", s, "a", "b", s))
        .collect();
    store.insert_batch(many).unwrap();
    assert_eq!(
        store.write_deferred_unless_busy().unwrap(),
        WRITE_BEHIND_BATCH
    );
    assert_eq!(store.deferred_len(), 0, "many young ones were not written");
    store
        .insert_batch(vec![obs("peer", 9999, "a", "b", 9999)])
        .unwrap();
    assert_eq!(
        store.write_deferred_unless_busy().unwrap(),
        0,
        "young again after a write"
    );
    drop(store);
    let store = Store::open(dir.path(), Retention::unbounded()).unwrap();
    assert_eq!(store.count_edge("a", "b"), WRITE_BEHIND_BATCH + 2);
}

#[test]
fn write_behind_writes_each_observation_as_it_was_taken() {
    let dir = tempfile::tempdir().unwrap();
    let keep = Retention {
        per_edge: Some(3),
        max_age_ns: None,
    };
    let odd = |mut o: Observation, tt: f64| {
        o.travel_time_s = tt;
        o.started_at = o.finished_at - (tt * NS as f64) as u64;
        o
    };
    let held: Vec<Observation>;
    {
        let mut store = Store::open(dir.path(), keep).unwrap();
        store.set_write_behind(true);
        // Out of time order, two robots at the same instant, three edges.
        store
            .insert_batch(vec![
                odd(obs("p2", 1, "a", "b", 20), 1.25),
                odd(obs("p1", 1, "a", "b", 20), 2.5),
                odd(obs("p1", 2, "a", "b", 10), 3.75),
                odd(obs("p1", 3, "b", "c", 30), 4.0),
                odd(obs("p2", 2, "c", "a", 5), 0.5),
            ])
            .unwrap();
        // Two newer ones on a/b: retention (3 per edge) evicts p1/2 and one
        // of the two at 20 s before anything reached the disk.
        store
            .insert_batch(vec![
                odd(obs("p3", 1, "a", "b", 40), 6.0),
                odd(obs("p3", 2, "a", "b", 50), 7.0),
            ])
            .unwrap();
        assert_eq!(store.deferred_len(), 7);
        let mut v: Vec<Observation> = store.iter().collect();
        v.sort_by(|a, b| (&a.robot, a.seq).cmp(&(&b.robot, b.seq)));
        assert_eq!(v.len(), 5);
        held = v;
        assert_eq!(store.write_deferred().unwrap(), 5);
    }
    let back = Store::open(dir.path(), Retention::unbounded()).unwrap();
    let mut v: Vec<Observation> = back.iter().collect();
    v.sort_by(|a, b| (&a.robot, a.seq).cmp(&(&b.robot, b.seq)));
    assert_eq!(v, held, "the disk holds exactly what the index held");
}

#[test]
fn write_behind_respects_retention_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    let keep = Retention {
        per_edge: Some(3),
        max_age_ns: None,
    };
    {
        let mut store = Store::open(dir.path(), keep).unwrap();
        store.set_write_behind(true);
        store
            .insert_batch((1..=5).map(|s| obs("peer", s, "a", "b", s)).collect())
            .unwrap();
        store
            .insert_batch((6..=8).map(|s| obs("peer", s, "a", "b", s)).collect())
            .unwrap();
        store.flush().unwrap();
    }
    let store = Store::open(dir.path(), Retention::unbounded()).unwrap();
    let seqs: Vec<u64> = store.iter().map(|o| o.seq).collect();
    assert_eq!(seqs, vec![6, 7, 8]);
}

#[test]
fn own_commit_in_three_steps_is_durable_before_visible() {
    let dir = tempfile::tempdir().unwrap();
    {
        let mut store = Store::open(dir.path(), Retention::default()).unwrap();
        store.set_write_behind(true);
        let first = store.begin_own(obs("me", 0, "a", "b", 10)).unwrap();
        let second = store.begin_own(obs("me", 0, "b", "a", 11)).unwrap();
        assert_eq!(first.observation().seq, 1);
        assert_eq!(second.observation().seq, 2, "a begun seq is reserved");
        assert!(!store.contains("me", 1), "not visible before it is written");
        // While an own commit is in flight the write-behind waits.
        store
            .insert_batch(vec![obs("peer", 1, "a", "b", 9)])
            .unwrap();
        assert_eq!(store.write_deferred_unless_busy().unwrap(), 0);
        assert_eq!(store.deferred_len(), 1);
        // The write needs only the commit (another thread, no store lock).
        let first = std::thread::spawn(move || first.write().map(|()| first))
            .join()
            .unwrap()
            .unwrap();
        let stored = store.finish_own(first).unwrap();
        assert_eq!(stored.seq, 1);
        assert!(store.contains("me", 1));
        // A commit dropped unwritten leaves its seq unused.
        drop(second);
        assert_eq!(
            store
                .write_behind(Duration::ZERO, WRITE_BEHIND_SYNC)
                .unwrap(),
            1
        );
        let third = store.begin_own(obs("me", 0, "a", "b", 12)).unwrap();
        assert_eq!(third.observation().seq, 3);
        third.write().unwrap();
        // Written but never finished (a crash between): durable anyway.
        drop(third);
    }
    let mut store = Store::open(dir.path(), Retention::default()).unwrap();
    assert!(store.contains("me", 1));
    assert!(!store.contains("me", 2));
    assert!(store.contains("me", 3));
    assert!(store.contains("peer", 1));
    assert_eq!(store.next_seq("me").unwrap(), 4);
    // Bad input is refused before a seq is spent.
    let bad = Observation {
        travel_time_s: -1.0,
        ..obs("me", 0, "a", "b", 13)
    };
    assert!(matches!(
        store.begin_own(bad),
        Err(StoreError::Invalid(ObservationError::TravelTime(_)))
    ));
    assert_eq!(store.next_seq("me").unwrap(), 5);
}

#[test]
fn a_store_records_its_time_base_and_refuses_another_leaving_it_unchanged() {
    let dir = tempfile::tempdir().unwrap();
    let sim = TimeBase::Simulated {
        epoch_unix_ns: 1_797_000_000_000_000_000,
        speedup: 60.0,
    };
    {
        let mut s = Store::open(dir.path(), Retention::default()).unwrap();
        assert_eq!(s.time_base(), None, "a new store records nothing yet");
        s.claim_time_base(TimeBase::Unix).unwrap();
        s.record_own(obs("r1", 0, "a", "b", 1_797_000_000)).unwrap();
    }
    let mut s = Store::open(dir.path(), Retention::default()).unwrap();
    assert_eq!(s.time_base(), Some(TimeBase::Unix));
    s.claim_time_base(TimeBase::Unix).unwrap();
    let e = s.claim_time_base(sim).unwrap_err().to_string();
    assert!(
        e.contains("counts time in UNIX time, this agent in a simulated clock (--epoch 1797000000000000000 --speedup 60)")
            && e.contains("--speedup 1"),
        "{e}"
    );
    drop(s);
    // Refused, not changed: the base and the observation are still there.
    let mut s = Store::open(dir.path(), Retention::default()).unwrap();
    assert_eq!((s.time_base(), s.len()), (Some(TimeBase::Unix), 1));
    // A restart continues seqs as before.
    assert_eq!(
        s.record_own(obs("r1", 0, "a", "b", 1_797_000_010))
            .unwrap()
            .seq,
        2
    );

    let dir = tempfile::tempdir().unwrap();
    let mut s = Store::open(dir.path(), Retention::default()).unwrap();
    s.claim_time_base(sim).unwrap();
    let e = s.claim_time_base(TimeBase::Unix).unwrap_err().to_string();
    assert!(
        e.contains("start this agent with --epoch 1797000000000000000 --speedup 60"),
        "{e}"
    );
    let other = TimeBase::Simulated {
        epoch_unix_ns: 1_797_000_000_000_000_001,
        speedup: 60.0,
    };
    assert!(
        s.claim_time_base(other).is_err(),
        "another epoch is another base"
    );
}

/// A store as a knowmesh before time bases wrote it: observations timed
/// from 0, no `time/*` keys.
fn legacy_store(dir: &Path) {
    let mut s = Store::open(dir, Retention::default()).unwrap();
    s.record_own(obs("r1", 0, "a", "b", 30)).unwrap();
    s.record_own(obs("r1", 0, "b", "c", 40)).unwrap();
    s.insert(obs("r2", 7, "a", "b", 35)).unwrap();
    s.flush().unwrap();
}

#[test]
fn a_store_without_a_time_base_is_refused_then_migrated_whole() {
    let dir = tempfile::tempdir().unwrap();
    legacy_store(dir.path());
    let mut s = Store::open(dir.path(), Retention::default()).unwrap();
    let e = s.claim_time_base(TimeBase::Unix).unwrap_err();
    assert!(
        matches!(
            e,
            StoreError::TimeBaseUnknown {
                observations: 3,
                ..
            }
        ),
        "{e}"
    );
    let e = e.to_string();
    assert!(
        e.contains("knowmesh store migrate --data-dir") && e.contains("--drop-observations"),
        "{e}"
    );
    drop(s);

    let epoch = 1_797_000_000 * NS;
    let kept = Store::migrate(
        dir.path(),
        Migration::Shift {
            by_ns: epoch,
            to: TimeBase::Unix,
        },
    )
    .unwrap();
    assert_eq!(kept, 3);
    let mut s = Store::open(dir.path(), Retention::default()).unwrap();
    assert_eq!(s.time_base(), Some(TimeBase::Unix));
    s.claim_time_base(TimeBase::Unix).unwrap();
    let mut times: Vec<(u64, u64)> = s.iter().map(|o| (o.started_at, o.finished_at)).collect();
    times.sort();
    assert_eq!(
        times,
        vec![
            (epoch + 28 * NS, epoch + 30 * NS),
            (epoch + 33 * NS, epoch + 35 * NS),
            (epoch + 38 * NS, epoch + 40 * NS)
        ]
    );
    assert_eq!(
        s.record_own(obs("r1", 0, "a", "b", 1_797_000_100))
            .unwrap()
            .seq,
        3
    );
    drop(s);
    let e = Store::migrate(
        dir.path(),
        Migration::DropObservations { to: TimeBase::Unix },
    )
    .unwrap_err();
    assert!(matches!(e, StoreError::AlreadyTimed { .. }), "{e}");
}

#[test]
fn a_migration_that_drops_observations_keeps_the_robots_seqs() {
    let dir = tempfile::tempdir().unwrap();
    legacy_store(dir.path());
    let kept = Store::migrate(
        dir.path(),
        Migration::DropObservations { to: TimeBase::Unix },
    )
    .unwrap();
    assert_eq!(kept, 0);
    let mut s = Store::open(dir.path(), Retention::default()).unwrap();
    assert_eq!((s.len(), s.time_base()), (0, Some(TimeBase::Unix)));
    s.claim_time_base(TimeBase::Unix).unwrap();
    assert_eq!(
        s.record_own(obs("r1", 0, "a", "b", 1_797_000_100))
            .unwrap()
            .seq,
        3,
        "seqs are never reused: peers still hold r1's 1 and 2"
    );
}

#[test]
fn closures_are_kept_across_a_restart_and_deleted_when_asked() {
    let dir = tempfile::tempdir().unwrap();
    {
        let mut s = Store::open(dir.path(), Retention::default()).unwrap();
        s.put_closure("ops", 1, b"one").unwrap();
        s.put_closure("r2", 7, b"two").unwrap();
    }
    let mut s = Store::open(dir.path(), Retention::default()).unwrap();
    assert_eq!(
        s.closures().unwrap(),
        vec![
            (("ops".to_string(), 1), b"one".to_vec()),
            (("r2".to_string(), 7), b"two".to_vec())
        ]
    );
    s.delete_closures(&[("ops".to_string(), 1)]).unwrap();
    drop(s);
    let s = Store::open(dir.path(), Retention::default()).unwrap();
    assert_eq!(s.closures().unwrap().len(), 1);
}

#[test]
fn a_fetch_query_keeps_every_filter_of_the_fetch() {
    let params = protocol::params::FetchParams {
        since: Some(10 * NS),
        until: Some(20 * NS),
        limit: Some(2),
        robot: Some("r1".into()),
        ..Default::default()
    };
    assert_eq!(
        Query::of_fetch(&params),
        Query {
            origin: None,
            dest: None,
            since: Some(10 * NS),
            until: Some(20 * NS),
            limit_per_edge: Some(2),
            robot: Some("r1".into()),
        }
    );
    // And the query it makes filters as the fetch asked.
    let mut s = Store::in_memory(Retention::unbounded());
    for seq in 1..=6 {
        s.insert(obs("r1", seq, "a", "b", seq * 4)).unwrap();
        s.insert(obs("r2", seq, "a", "b", seq * 4)).unwrap();
    }
    // r1's finished at 12, 16, 20 are in [10, 20]; the newest 2 of them.
    assert_eq!(
        keys(&s.query(&Query::of_fetch(&params))),
        vec![("r1".into(), 4), ("r1".into(), 5)]
    );
}

#[test]
fn a_store_reports_the_retention_it_was_given() {
    let r = Retention {
        per_edge: Some(7),
        max_age_ns: Some(42 * NS),
    };
    assert_ne!(r, Retention::default());
    assert_eq!(Store::in_memory(r).retention(), r);
    let dir = tempfile::tempdir().unwrap();
    assert_eq!(Store::open(dir.path(), r).unwrap().retention(), r);
}

#[test]
fn an_observation_exactly_max_age_old_is_kept() {
    let mut s = Store::in_memory(Retention {
        per_edge: None,
        max_age_ns: Some(100 * NS),
    });
    s.insert(obs("r1", 1, "a", "b", 10)).unwrap();
    // Clock 110: r1/1 finished exactly 100 s ago, not more.
    s.insert(obs("r1", 2, "a", "b", 110)).unwrap();
    assert!(s.contains("r1", 1));
    assert_eq!(s.prune(110 * NS).unwrap(), 0);
    assert!(s.contains("r1", 1));
    // One ns later it is too old.
    assert_eq!(s.prune(110 * NS + 1).unwrap(), 1);
    assert!(!s.contains("r1", 1) && s.contains("r1", 2));
}

#[test]
fn a_robot_whose_observations_all_went_is_no_longer_listed() {
    let mut s = Store::in_memory(Retention {
        per_edge: Some(1),
        max_age_ns: None,
    });
    s.insert(obs("r1", 1, "a", "b", 10)).unwrap();
    s.insert(obs("r2", 1, "a", "b", 20)).unwrap();
    assert!(!s.contains("r1", 1));
    assert_eq!(s.robots(), vec!["r2".to_string()]);
    s.insert(obs("r2", 2, "a", "b", 30)).unwrap();
    assert_eq!(s.robots(), vec!["r2".to_string()]);
    s.insert(obs("r3", 1, "a", "b", 40)).unwrap();
    assert_eq!(s.robots(), vec!["r3".to_string()]);
}

#[test]
fn untouched_edges_age_once_the_clock_moved_an_eighth_of_the_window() {
    let mut s = Store::in_memory(Retention {
        per_edge: None,
        max_age_ns: Some(100 * NS),
    });
    s.insert(obs("r1", 1, "a", "b", 10)).unwrap();
    // Clock 105 (a sweep, nothing too old yet), then 115: "a->b"@10 is too
    // old, but the clock moved only 10 s (< 12.5 s) since the sweep.
    s.insert(obs("r3", 1, "c", "d", 105)).unwrap();
    s.insert(obs("r3", 2, "c", "d", 115)).unwrap();
    assert!(s.contains("r1", 1), "not swept yet");
    // 118 is 13 s past the sweep: every edge ages.
    s.insert(obs("r3", 3, "c", "d", 118)).unwrap();
    assert!(!s.contains("r1", 1), "swept");
    assert_eq!(s.len(), 3);
}

#[test]
fn a_dropped_newcomer_still_deletes_what_it_aged_out_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    {
        let mut s = Store::open(
            dir.path(),
            Retention {
                per_edge: None,
                max_age_ns: Some(100 * NS),
            },
        )
        .unwrap();
        s.insert(obs("r1", 1, "a", "b", 10)).unwrap();
        s.insert(obs("r2", 5, "a", "b", 11)).unwrap();
        // Clock 105 (sweeps), then 115: no sweep, so "a->b" holds two
        // observations older than the cutoff (15).
        s.insert(obs("r3", 1, "c", "d", 105)).unwrap();
        s.insert(obs("r3", 2, "c", "d", 115)).unwrap();
        assert!(s.contains("r1", 1) && s.contains("r2", 5));
        // A newcomer on "a->b", too old itself: it ages out the edge's old
        // ones (same robot, other seq; other robot, same seq) and goes too.
        assert!(!s.insert(obs("r1", 5, "a", "b", 12)).unwrap());
        assert!(!s.contains("r1", 1) && !s.contains("r2", 5) && !s.contains("r1", 5));
    }
    let s = Store::open(dir.path(), Retention::unbounded()).unwrap();
    let mut held = keys(&s.iter().collect::<Vec<_>>());
    held.sort();
    assert_eq!(held, vec![("r3".into(), 1), ("r3".into(), 2)]);
}

#[test]
fn a_duplicate_in_a_batch_leaves_the_stored_record_on_disk_alone() {
    let dir = tempfile::tempdir().unwrap();
    {
        let mut s = Store::open(dir.path(), Retention::default()).unwrap();
        assert!(s.insert(obs("r1", 1, "a", "b", 10)).unwrap());
        // Same (robot, seq), other content: not new, not written.
        assert_eq!(
            s.insert_batch(vec![obs("r1", 1, "b", "c", 99), obs("r1", 2, "a", "b", 11)])
                .unwrap(),
            1
        );
    }
    let s = Store::open(dir.path(), Retention::default()).unwrap();
    assert_eq!(
        s.iter().collect::<Vec<_>>(),
        vec![obs("r1", 1, "a", "b", 10), obs("r1", 2, "a", "b", 11)]
    );
}

#[test]
fn a_finished_own_commit_deletes_what_it_evicted_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    let keep_one = Retention {
        per_edge: Some(1),
        max_age_ns: None,
    };
    {
        let mut s = Store::open(dir.path(), keep_one).unwrap();
        for t in [10, 11] {
            let c = s.begin_own(obs("me", 0, "a", "b", t)).unwrap();
            c.write().unwrap();
            s.finish_own(c).unwrap();
        }
        assert!(!s.contains("me", 1) && s.contains("me", 2));
    }
    let s = Store::open(dir.path(), Retention::unbounded()).unwrap();
    assert_eq!(keys(&s.iter().collect::<Vec<_>>()), vec![("me".into(), 2)]);
}

#[test]
fn prune_deletes_what_it_dropped_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    {
        let mut s = Store::open(
            dir.path(),
            Retention {
                per_edge: None,
                max_age_ns: Some(100 * NS),
            },
        )
        .unwrap();
        s.insert(obs("r1", 1, "a", "b", 10)).unwrap();
        s.insert(obs("r1", 2, "a", "b", 60)).unwrap();
        assert_eq!(s.prune(150 * NS).unwrap(), 1);
        assert_eq!(s.prune(150 * NS).unwrap(), 0);
    }
    let s = Store::open(dir.path(), Retention::unbounded()).unwrap();
    assert_eq!(keys(&s.iter().collect::<Vec<_>>()), vec![("r1".into(), 2)]);
}

#[test]
fn only_a_durable_write_behind_store_defers_and_only_batches() {
    // In memory nothing is ever pending, write-behind or not.
    let mut mem = Store::in_memory(Retention::default());
    mem.set_write_behind(true);
    assert_eq!(mem.insert_batch(vec![obs("p", 1, "a", "b", 1)]).unwrap(), 1);
    assert_eq!(mem.deferred_len(), 0);
    // A durable store without write-behind writes a batch at once.
    let dir = tempfile::tempdir().unwrap();
    let mut s = Store::open(dir.path(), Retention::default()).unwrap();
    assert_eq!(s.insert_batch(vec![obs("p", 1, "a", "b", 1)]).unwrap(), 1);
    assert_eq!(s.deferred_len(), 0);
    drop(s);
    // With write-behind a batch waits; a single peer insert is written on
    // its own and leaves it waiting; an own insert takes it along.
    let mut s = Store::open(dir.path(), Retention::default()).unwrap();
    s.set_write_behind(true);
    assert_eq!(s.insert_batch(vec![obs("p", 2, "a", "b", 2)]).unwrap(), 1);
    assert_eq!(s.deferred_len(), 1);
    assert!(s.insert(obs("p", 3, "a", "b", 3)).unwrap());
    assert_eq!(s.deferred_len(), 1);
    assert!(s.insert_own(obs("me", 1, "a", "b", 4)).unwrap());
    assert_eq!(s.deferred_len(), 0);
}

const LOG_TABLE: redb::TableDefinition<u64, &[u8]> = redb::TableDefinition::new("peer_log");
const ROWS_TABLE: redb::TableDefinition<(&str, u64), &[u8]> =
    redb::TableDefinition::new("observations");

/// `(rows in observations, records in peer_log, entries in them)` of a
/// closed store.
fn on_disk(dir: &Path) -> (u64, u64, u64) {
    use redb::{ReadableTable, ReadableTableMetadata};
    let db = redb::Database::create(dir.join("store.redb")).unwrap();
    let t = db.begin_read().unwrap();
    let rows = t.open_table(ROWS_TABLE).unwrap().len().unwrap();
    let log = t.open_table(LOG_TABLE).unwrap();
    let mut entries = 0;
    for r in log.iter().unwrap() {
        let (_, v) = r.unwrap();
        entries += crate::disk::LogRecord::decode(v.value()).unwrap().len() as u64;
    }
    (rows, log.len().unwrap(), entries)
}

#[test]
fn a_log_record_reads_back_as_written_and_a_damaged_one_as_far_as_it_goes() {
    use crate::disk::{LogEntry, LogRecord};
    let a = obs("p1", 7, "a", "b", 10);
    let b = obs("p2", 9, "b", "c", 11);
    let bytes = LogRecord::encode(&[a.view(), b.view()], &[("p3", 4), ("p1", 2)]);
    let back = LogRecord::decode(&bytes).unwrap();
    assert_eq!(
        back,
        vec![
            LogEntry::Put(&a.encode()),
            LogEntry::Put(&b.encode()),
            LogEntry::Delete("p3", 4),
            LogEntry::Delete("p1", 2),
        ]
    );
    // Cut anywhere inside the last entry: the entries before it, as an error.
    for cut in bytes.len() - 12..bytes.len() {
        let partial = LogRecord::decode(&bytes[..cut]).unwrap_err();
        assert_eq!(partial.len(), 3, "cut at {cut} of {}", bytes.len());
    }
    // An unknown format, an unknown tag, a robot that is not UTF-8.
    assert_eq!(LogRecord::decode(&[9, 0]).unwrap_err(), vec![]);
    assert_eq!(LogRecord::decode(&[]).unwrap_err(), vec![]);
    assert_eq!(LogRecord::decode(&[1, 7]).unwrap_err(), vec![]);
    let bad = [1u8, 1, 1, 0, 0xff, 1, 0, 0, 0, 0, 0, 0, 0];
    assert_eq!(LogRecord::decode(&bad).unwrap_err(), vec![]);
    assert_eq!(LogRecord::decode(&[1]).unwrap(), vec![]);
}

#[test]
fn the_write_behind_writes_one_log_record_per_write_not_a_row_per_observation() {
    let dir = tempfile::tempdir().unwrap();
    {
        let mut s = Store::open(dir.path(), Retention::default()).unwrap();
        s.set_write_behind(true);
        s.insert_batch((1..=50).map(|i| obs("p", i, "a", "b", i)).collect())
            .unwrap();
        s.insert_batch((1..=30).map(|i| obs("q", i, "b", "a", i)).collect())
            .unwrap();
        assert_eq!(s.write_deferred().unwrap(), 80);
        s.insert_batch(vec![obs("p", 51, "a", "b", 51)]).unwrap();
        // An own observation is a row, written at once.
        s.record_own(obs("me", 0, "a", "b", 60)).unwrap();
    }
    assert_eq!(on_disk(dir.path()), (1, 2, 81));
    let s = Store::open(dir.path(), Retention::unbounded()).unwrap();
    assert_eq!(s.len(), 82);
    assert_eq!(s.count_edge("a", "b"), 52);
}

#[test]
fn the_log_is_rewritten_as_what_the_store_holds_once_it_outgrows_it() {
    let dir = tempfile::tempdir().unwrap();
    // Two per edge: nearly every write-behind puts one and deletes one.
    let keep = Retention {
        per_edge: Some(2),
        max_age_ns: None,
    };
    let edges = [("a", "b"), ("b", "c"), ("c", "a")];
    let mut held: Vec<Observation>;
    let mut seq = 0;
    let writes = (LOG_COMPACT_FLOOR as usize) / 10 + 50;
    {
        let mut s = Store::open(dir.path(), keep).unwrap();
        s.set_write_behind(true);
        // Own rows too: compaction leaves them rows, and keeps their deletes.
        for t in [1, 2, 3] {
            let c = s.begin_own(obs("me", 0, "a", "b", t)).unwrap();
            c.write().unwrap();
            s.finish_own(c).unwrap();
        }
        let mut peak = 0;
        for w in 0..writes {
            let batch: Vec<Observation> = (0..10)
                .map(|i| {
                    seq += 1;
                    let (o, d) = edges[i % 3];
                    obs("p", seq, o, d, 10 + seq)
                })
                .collect();
            s.insert_batch(batch).unwrap();
            s.write_deferred().unwrap();
            let entries = s.disk.as_ref().unwrap().log_entries();
            peak = peak.max(entries);
            assert!(
                entries <= 2 * s.len() as u64 + LOG_COMPACT_FLOOR,
                "write {w}: the log holds {entries} entries for a store of {}",
                s.len()
            );
        }
        // It did grow to its bound and was rewritten (16 entries a write:
        // 6 puts that outlived their batch, 10 deletes).
        assert!(peak > LOG_COMPACT_FLOOR, "peak {peak}");
        held = s.iter().collect();
    }
    let (rows, _, entries) = on_disk(dir.path());
    assert_eq!(rows, 0, "the own rows were evicted, and deleted as rows");
    assert!(
        entries < 16 * writes as u64 - LOG_COMPACT_FLOOR,
        "{entries}"
    );
    let back = Store::open(dir.path(), Retention::unbounded()).unwrap();
    let mut v: Vec<Observation> = back.iter().collect();
    v.sort_by(|a, b| (&a.robot, a.seq).cmp(&(&b.robot, b.seq)));
    held.sort_by(|a, b| (&a.robot, a.seq).cmp(&(&b.robot, b.seq)));
    assert_eq!(v, held, "the disk holds exactly what the index held");
    assert_eq!(v.len(), 6);
}

#[test]
fn a_row_committed_during_a_rewrite_of_the_log_stays_and_is_not_logged_twice() {
    let dir = tempfile::tempdir().unwrap();
    let mut s = Store::open(dir.path(), Retention::default()).unwrap();
    s.set_write_behind(true);
    // A row the index holds (our own, committed and finished).
    let c = s.begin_own(obs("me", 0, "a", "b", 1)).unwrap();
    c.write().unwrap();
    s.finish_own(c).unwrap();
    // Peers' observations, one of them our own from before a lost store:
    // logged, though its robot has rows.
    let mut batch: Vec<Observation> = (1..=5).map(|i| obs("p", i, "a", "b", i)).collect();
    batch.push(obs("me", 9, "b", "a", 2));
    s.insert_batch(batch).unwrap();
    // Written, not yet finished (the brain is free meanwhile): a row the
    // index does not hold yet.
    let c = s.begin_own(obs("me", 0, "a", "b", 9)).unwrap();
    assert_eq!(c.observation().seq, 10);
    c.write().unwrap();
    let keep: Vec<Observation> = s.iter().collect();
    let disk = s.disk.clone().unwrap();
    assert_eq!(
        disk.compact_log(keep.into_iter(), &[], Durability::Immediate)
            .unwrap(),
        6
    );
    s.finish_own(c).unwrap();
    s.deferred_put.clear();
    drop(s);
    drop(disk);
    assert_eq!(on_disk(dir.path()), (2, 1, 6));
    let back = Store::open(dir.path(), Retention::default()).unwrap();
    assert_eq!(back.len(), 8);
    assert!(back.contains("me", 1) && back.contains("me", 9) && back.contains("me", 10));
}

#[test]
fn a_version_1_store_is_read_and_upgraded_and_a_damaged_log_record_skipped() {
    let dir = tempfile::tempdir().unwrap();
    {
        // What a version-1 knowmesh wrote: rows and a schema of 1, no log.
        let db = redb::Database::create(dir.path().join("store.redb")).unwrap();
        let t = db.begin_write().unwrap();
        {
            let mut rows = t.open_table(ROWS_TABLE).unwrap();
            for i in 1..=3 {
                rows.insert(("p", i), obs("p", i, "a", "b", i).encode().as_slice())
                    .unwrap();
            }
            let meta: redb::TableDefinition<&str, u64> = redb::TableDefinition::new("meta");
            t.open_table(meta).unwrap().insert("schema", 1).unwrap();
        }
        t.commit().unwrap();
    }
    {
        let mut s = Store::open(dir.path(), Retention::default()).unwrap();
        assert_eq!(s.len(), 3);
        s.set_write_behind(true);
        s.insert_batch(vec![obs("q", 1, "a", "b", 4), obs("q", 2, "a", "b", 5)])
            .unwrap();
        s.write_deferred().unwrap();
    }
    {
        let db = redb::Database::create(dir.path().join("store.redb")).unwrap();
        let t = db.begin_write().unwrap();
        {
            let meta: redb::TableDefinition<&str, u64> = redb::TableDefinition::new("meta");
            let meta = t.open_table(meta).unwrap();
            assert_eq!(
                redb::ReadableTable::get(&meta, "schema")
                    .unwrap()
                    .unwrap()
                    .value(),
                3
            );
            // A record cut short after its first entry, after the good one.
            let mut log = t.open_table(LOG_TABLE).unwrap();
            let mut cut = crate::disk::LogRecord::encode(
                &[
                    obs("r", 1, "a", "b", 6).view(),
                    obs("r", 2, "a", "b", 7).view(),
                ],
                &[],
            );
            cut.truncate(cut.len() - 3);
            log.insert(1000, cut.as_slice()).unwrap();
            // A put that does not decode, between two that do.
            let mut bad = obs("s", 2, "a", "b", 8).encode();
            bad[0] = 99;
            let mut rec = vec![1u8];
            for b in [
                obs("s", 1, "a", "b", 8).encode(),
                bad,
                obs("s", 3, "a", "b", 9).encode(),
            ] {
                rec.push(0);
                rec.extend_from_slice(&(b.len() as u32).to_le_bytes());
                rec.extend_from_slice(&b);
            }
            log.insert(1001, rec.as_slice()).unwrap();
        }
        t.commit().unwrap();
    }
    let s = Store::open(dir.path(), Retention::default()).unwrap();
    assert_eq!(
        s.len(),
        8,
        "3 rows, 2 logged, the first of the cut record, 2 of the other"
    );
    assert!(s.contains("r", 1) && !s.contains("r", 2));
    assert!(s.contains("s", 1) && !s.contains("s", 2) && s.contains("s", 3));
    assert_eq!(s.skipped_on_open(), 2);
}

#[test]
fn an_own_commit_in_three_steps_keeps_its_seq_when_retention_drops_it() {
    let dir = tempfile::tempdir().unwrap();
    let keep_one = Retention {
        per_edge: Some(1),
        max_age_ns: None,
    };
    {
        let mut s = Store::open(dir.path(), keep_one).unwrap();
        let c = s.begin_own(obs("me", 0, "a", "b", 10)).unwrap();
        c.write().unwrap();
        s.finish_own(c).unwrap();
        // A peer's newer one on the edge evicts it, on disk too.
        assert!(s.insert(obs("p", 1, "a", "b", 20)).unwrap());
        assert!(!s.contains("me", 1));
    }
    let mut s = Store::open(dir.path(), keep_one).unwrap();
    assert!(!s.contains("me", 1));
    let c = s.begin_own(obs("me", 0, "b", "a", 30)).unwrap();
    assert_eq!(c.observation().seq, 2, "seq 1 is never handed out again");
}

#[test]
fn a_batch_without_write_behind_deletes_what_it_evicted_on_disk() {
    let dir = tempfile::tempdir().unwrap();
    let keep = Retention {
        per_edge: Some(2),
        max_age_ns: None,
    };
    {
        let mut s = Store::open(dir.path(), keep).unwrap();
        s.insert_batch((1..=5).map(|i| obs("p", i, "a", "b", i)).collect())
            .unwrap();
    }
    let s = Store::open(dir.path(), Retention::unbounded()).unwrap();
    assert_eq!(
        keys(&s.iter().collect::<Vec<_>>()),
        vec![("p".into(), 4), ("p".into(), 5)]
    );
}

#[test]
fn the_log_is_not_rewritten_while_it_holds_at_most_twice_the_store() {
    let dir = tempfile::tempdir().unwrap();
    let keep = Retention {
        per_edge: None,
        max_age_ns: Some(100_000 * NS),
    };
    let n = 20_000u64;
    {
        let mut s = Store::open(dir.path(), keep).unwrap();
        s.set_write_behind(true);
        for c in 0..n / 1000 {
            s.insert_batch(
                (1..=1000)
                    .map(|i| obs("p", c * 1000 + i, "a", "b", c * 1000 + i))
                    .collect(),
            )
            .unwrap();
            s.write_deferred().unwrap();
        }
        // Half of them age out: their deletes go to the log.
        assert_eq!(s.prune((100_000 + n / 2 + 1) * NS).unwrap(), n as usize / 2);
        s.insert_batch(vec![obs("p", n + 1, "a", "b", n + 1)])
            .unwrap();
        s.write_deferred().unwrap();
        // 30,001 entries for 10,001 observations: under 2 x 10,001 + the floor.
        assert_eq!(s.disk.as_ref().unwrap().log_entries(), 3 * n / 2 + 1);
    }
    assert_eq!(on_disk(dir.path()).2, 3 * n / 2 + 1);
    let back = Store::open(dir.path(), Retention::unbounded()).unwrap();
    assert_eq!(back.len(), n as usize / 2 + 1);
    // Reopened, the store counts the log's entries as they are.
    assert_eq!(back.disk.as_ref().unwrap().log_entries(), 3 * n / 2 + 1);
}

#[test]
fn a_rewrite_of_a_large_log_keeps_every_observation() {
    let dir = tempfile::tempdir().unwrap();
    let held: Vec<Observation> = (1..=9000).map(|i| obs("p", i, "a", "b", i)).collect();
    {
        let s = Store::open(dir.path(), Retention::unbounded()).unwrap();
        let disk = s.disk.clone().unwrap();
        assert_eq!(
            disk.compact_log(held.iter().cloned(), &[], Durability::Immediate)
                .unwrap(),
            9000
        );
        assert_eq!(disk.log_entries(), 9000);
    }
    let (rows, records, entries) = on_disk(dir.path());
    assert_eq!((rows, entries), (0, 9000));
    assert!(records >= 3, "{records} records");
    let back = Store::open(dir.path(), Retention::unbounded()).unwrap();
    assert_eq!(back.iter().collect::<Vec<_>>(), held);
}

/// A held pass keeps its held time in the index, in an own row, in the peer
/// log and in the rows of a plain insert, across a reopen.
#[test]
fn held_time_survives_every_path_to_disk_and_back() {
    let held = |mut o: Observation, h: f64| {
        o.held_s = h;
        o
    };
    let dir = tempfile::tempdir().unwrap();
    let own = {
        let mut s = Store::open(dir.path(), Retention::default()).unwrap();
        let own = s
            .record_own(held(obs("me", 0, "a", "b", 10), 0.75))
            .unwrap();
        assert!(s.insert(held(obs("peer", 1, "a", "b", 11), 0.5)).unwrap());
        s.set_write_behind(true);
        s.insert_batch(vec![
            held(obs("peer", 2, "a", "b", 12), 0.25),
            obs("peer", 3, "a", "b", 13),
        ])
        .unwrap();
        assert_eq!(s.write_deferred().unwrap(), 2);
        assert_eq!(s.newest("a", "b", 1)[0].held_s, 0.0);
        own
    };
    assert_eq!(own.held_s, 0.75);
    let s = Store::open(dir.path(), Retention::default()).unwrap();
    let got: Vec<(String, u64, f64)> = s
        .newest("a", "b", 10)
        .into_iter()
        .map(|o| (o.robot, o.seq, o.held_s))
        .collect();
    let want = [
        ("peer", 3, 0.0),
        ("peer", 2, 0.25),
        ("peer", 1, 0.5),
        ("me", 1, 0.75),
    ];
    assert_eq!(
        got,
        want.map(|(r, q, h)| (r.to_string(), q, h)).to_vec(),
        "newest first"
    );
}

/// A version-2 store (the peer log, no held passes) is read and upgraded to
/// 3; a store of a newer schema than this build reads is refused with an
/// error naming the file and both versions, and left as it was.
#[test]
fn a_version_2_store_is_upgraded_and_a_newer_one_refused() {
    let meta: redb::TableDefinition<&str, u64> = redb::TableDefinition::new("meta");
    let schema_of = |dir: &std::path::Path| {
        let db = redb::Database::create(dir.join("store.redb")).unwrap();
        let t = db.begin_read().unwrap();
        let m = t.open_table(meta).unwrap();
        let v = redb::ReadableTable::get(&m, "schema")
            .unwrap()
            .unwrap()
            .value();
        v
    };
    let set_schema = |dir: &std::path::Path, v: u64| {
        let db = redb::Database::create(dir.join("store.redb")).unwrap();
        let t = db.begin_write().unwrap();
        t.open_table(meta).unwrap().insert("schema", v).unwrap();
        t.commit().unwrap();
    };
    let dir = tempfile::tempdir().unwrap();
    {
        let mut s = Store::open(dir.path(), Retention::default()).unwrap();
        s.insert(obs("p", 1, "a", "b", 1)).unwrap();
    }
    set_schema(dir.path(), 2);
    {
        let s = Store::open(dir.path(), Retention::default()).unwrap();
        assert!(s.contains("p", 1));
    }
    assert_eq!(schema_of(dir.path()), 3);
    set_schema(dir.path(), 4);
    let err = match Store::open(dir.path(), Retention::default()) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("a schema-4 store was opened"),
    };
    assert!(
        err.contains("store.redb") && err.contains('4') && err.contains('3'),
        "{err}"
    );
    assert_eq!(schema_of(dir.path()), 4, "left as it was");
}
