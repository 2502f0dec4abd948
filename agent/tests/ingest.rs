//! Peers' pushes over real zenoh sessions into a brain ([`ingest_pushes`]):
//! stored in zenoh's receive callback while the brain is free, queued while
//! it is held, and in both cases every push stored once, in the order sent.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use knowmesh_agent::brain::{Brain, BrainConfig};
use knowmesh_agent::clock::{unix_now_ns, FleetClock};
use knowmesh_agent::node::ingest_pushes;
use mesh::{Mesh, ZenohArgs};
use ontology::map::{EdgeSpec, Map, Node, NodeKind};
use ontology::Observation;
use protocol::keys;
use store::{Retention, Store};

fn config(listen: Option<u16>, connect: Option<u16>) -> zenoh::Config {
    let ep = |p: Option<u16>| {
        p.map(|p| vec![format!("tcp/127.0.0.1:{p}")])
            .unwrap_or_default()
    };
    ZenohArgs {
        no_multicast_scouting: true,
        listen: ep(listen),
        connect: ep(connect),
        namespace: Some(format!("knowmesh/ingest-test-{}", std::process::id())),
        ..Default::default()
    }
    .to_config()
    .unwrap()
}

fn line() -> Arc<Map> {
    let node = |id: &str, x: f64| Node {
        id: id.into(),
        x,
        y: 0.0,
        kind: NodeKind::Port,
        zone: None,
        region: None,
    };
    let edge = EdgeSpec {
        origin: "a".into(),
        dest: "b".into(),
        length: None,
        zone: None,
        speed_limit: None,
        bidirectional: true,
    };
    Arc::new(
        Map::new(
            "line",
            "test",
            vec![node("a", 0.0), node("b", 10.0)],
            vec![edge],
        )
        .unwrap(),
    )
}

/// Waits until `pred` holds, for at most 20 s.
async fn until(what: &str, mut pred: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while !pred() {
        assert!(Instant::now() < deadline, "not within 20 s: {what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Each stored batch's sequence numbers, and the thread that stored it.
type Batches = Arc<Mutex<Vec<(Vec<u64>, String)>>>;

// The test holds the brain across awaits on purpose: as a plan or a disk
// write does, while pushes arrive.
#[allow(clippy::await_holding_lock)]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pushes_are_stored_in_order_whether_the_brain_is_free_or_held() {
    let port = mesh::ports::listen_ports(1).unwrap()[0];
    let receiver = Mesh::open(config(Some(port), None)).await.unwrap();
    let sender = Mesh::open(config(None, Some(port))).await.unwrap();
    let clock = FleetClock::new(unix_now_ns(), 1.0);
    let map = line();
    let brain = Brain::new(
        BrainConfig::new("me", Default::default(), true),
        map,
        Store::in_memory(Retention::default()),
    )
    .unwrap();
    let brain = Arc::new(Mutex::new(brain));
    // Each stored batch's sequence numbers, as `after` sees them, and the
    // name of the thread that stored it.
    let batches: Batches = Arc::default();
    let b = batches.clone();
    let (_sub, _task) = ingest_pushes(&receiver, brain.clone(), clock, move |batch, new| {
        let seqs: Vec<u64> = batch
            .iter()
            .map(|p| protocol::codec::decode_owned(p.payload()).unwrap().seq)
            .collect();
        // Each push is new once; the warm-up's push 1, repeated, at most once.
        let fresh = seqs.iter().filter(|&&q| q > 1).count();
        let ones = usize::from(seqs.contains(&1));
        assert!((fresh..=fresh + ones).contains(&new), "{seqs:?}: {new} new");
        let thread = std::thread::current().name().unwrap_or("").to_string();
        b.lock().unwrap().push((seqs, thread));
    })
    .await
    .unwrap();
    let key = keys::edge_key("a", "b");
    // As an agent publishes: the mesh's one call, a declared publisher.
    let put = |payload: Vec<u8>| {
        let (sender, key) = (&sender, &key);
        async move {
            sender
                .publish_edge(0, key, payload, protocol::wire::PLAIN_ENCODING)
                .await
                .unwrap()
        }
    };
    let stored = || brain.lock().unwrap().store().len();
    // Pushes after the warm-up's (seq 1, repeated) that reached the
    // receiver's session (a second subscriber).
    let arrived = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let a = arrived.clone();
    let _count = receiver
        .session()
        .declare_subscriber(keys::EDGE_ALL)
        .callback(move |s| {
            let seq = protocol::codec::decode_owned(&s.payload().to_bytes()).map(|o| o.seq);
            if seq.is_ok_and(|q| q > 1) {
                a.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
            }
        })
        .await
        .unwrap();
    let arrived = || arrived.load(std::sync::atomic::Ordering::SeqCst);
    let send = |seq: u64| {
        let now = clock.now();
        let obs = Observation {
            robot: "peer".into(),
            seq,
            origin: "a".into(),
            dest: "b".into(),
            started_at: now - 5_000_000_000,
            finished_at: now,
            travel_time_s: 5.0,
            held_s: 0.0,
        };
        protocol::wire::encode_plain(obs.view())
    };
    // The route from sender to receiver is up once a push gets through.
    let deadline = Instant::now() + Duration::from_secs(20);
    while stored() == 0 {
        assert!(
            Instant::now() < deadline,
            "no push got through in 20 s: {:?}",
            brain.lock().unwrap().counters()
        );
        put(send(1)).await;
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    // Held: pushes wait, none is stored, and all are once it is free.
    let held = brain.lock().unwrap();
    for seq in 2..=40 {
        put(send(seq)).await;
    }
    until("the held pushes reached the receiver", || arrived() == 39).await;
    assert_eq!(
        held.store().len(),
        1,
        "nothing is stored while the brain is held"
    );
    drop(held);
    until("the held pushes are stored", || stored() == 40).await;

    // Free: each push is stored alone, in the callback. (Waiting on what
    // `after` saw, not on the store: reading the store takes the brain.)
    let last_stored = || {
        batches
            .lock()
            .unwrap()
            .last()
            .and_then(|b| b.0.last().copied())
    };
    for seq in 41..=60 {
        put(send(seq)).await;
        until("a free push is stored", || last_stored() == Some(seq)).await;
    }
    // Held again, then freed while more pushes arrive: the newer ones wait
    // behind those queued.
    let held = brain.lock().unwrap();
    let before = arrived();
    for seq in 61..=100 {
        put(send(seq)).await;
    }
    until("the held pushes reached the receiver", || {
        arrived() == before + 40
    })
    .await;
    drop(held);
    for seq in 101..=140 {
        put(send(seq)).await;
    }
    until("every push is stored", || stored() == 140).await;
    let batches = batches.lock().unwrap().clone();
    // The warm-up's repeats of push 1 may land late: left out.
    let batches: Vec<(Vec<u64>, String)> = batches
        .into_iter()
        .map(|(seqs, thread)| (seqs.into_iter().filter(|&q| q > 1).collect(), thread))
        .filter(|b: &(Vec<u64>, String)| !b.0.is_empty())
        .collect();
    let order: Vec<u64> = batches.iter().flat_map(|b| b.0.clone()).collect();
    assert_eq!(
        order,
        (2..=140).collect::<Vec<_>>(),
        "stored once each, in order sent"
    );
    // Queued ones by the ingest task, on this test's runtime; free ones
    // each alone, in zenoh's callback.
    let worker = tokio::spawn(async { std::thread::current().name().map(str::to_string) })
        .await
        .unwrap()
        .expect("tokio names its workers");
    let (held, free): (Vec<_>, Vec<_>) = batches
        .iter()
        .filter(|b| b.0[0] <= 60)
        .partition(|b| b.0[0] <= 40);
    assert!(
        held.iter().all(|b| b.1 == worker),
        "held pushes are stored by the task: {held:?}"
    );
    assert!(
        free.iter().all(|b| b.0.len() == 1 && b.1 != worker),
        "a push to a free brain is stored on its own, in zenoh's callback: {free:?}"
    );
}
