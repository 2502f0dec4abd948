//! Declaring a map's edge keys ([`Mesh::declare_edge_keys`]) only changes how
//! zenoh routes pushes, never what arrives: over real sessions, pushes on
//! declared and undeclared keys both reach an `edge/**` subscriber, in order.

use protocol::codec::Encode as _;
use std::time::Duration;

use mesh::session::MAX_DECLARED_KEYS;
use mesh::Mesh;
use ontology::Observation;
use protocol::keys;

mod common;

fn config(listen: Option<u16>, connect: Option<u16>) -> zenoh::Config {
    common::config("declared-test", listen, connect)
}

fn obs(seq: u64, origin: &str, dest: &str) -> Observation {
    Observation {
        robot: "r1".into(),
        seq,
        origin: origin.into(),
        dest: dest.into(),
        started_at: 0,
        finished_at: seq * 1_000_000_000,
        travel_time_s: 1.0,
        held_s: 0.0,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pushes_on_declared_and_undeclared_keys_all_arrive() {
    let port = common::free_port();
    let receiver = Mesh::open(config(Some(port), None)).await.unwrap();
    let sender = Mesh::open(config(None, Some(port))).await.unwrap();

    let edges = [("a", "b"), ("b", "c")];
    assert_eq!(receiver.declare_edge_keys(edges).await.unwrap(), 2);
    // Again, and with one more: each key is declared once.
    assert_eq!(
        receiver
            .declare_edge_keys([("a", "b"), ("c", "d")])
            .await
            .unwrap(),
        3
    );
    assert_eq!(sender.declare_edge_keys(edges).await.unwrap(), 2);
    // A key zenoh refuses is named in the error.
    let err = sender
        .declare_edge_keys([("x*", "y")])
        .await
        .unwrap_err()
        .to_string();
    assert!(err.contains("edge/x*/y"), "{err}");

    let sub = receiver.subscribe(keys::EDGE_ALL).await.unwrap();
    // Declared on both sides, on the receiver only, on neither.
    let sent = [obs(1, "a", "b"), obs(2, "c", "d"), obs(3, "d", "e")];
    let mut got = Vec::new();
    for _ in 0..50 {
        for (slot, o) in sent.iter().enumerate() {
            let key = keys::edge_key(&o.origin, &o.dest);
            sender
                .publish_edge(slot, &key, o.encode(), protocol::wire::PLAIN_ENCODING)
                .await
                .unwrap();
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
        while let Ok(Some(s)) = sub.try_recv() {
            got.push((
                s.key_expr().as_str().to_string(),
                protocol::codec::decode_owned(&s.payload().to_bytes()).unwrap(),
            ));
        }
        if got.len() >= sent.len() {
            break;
        }
    }
    // The first rounds may be lost while the subscription propagates; a
    // round that arrives arrives whole and in order.
    assert!(got.len() >= sent.len(), "only {} pushes arrived", got.len());
    let last = &got[got.len() - sent.len()..];
    for (o, (key, back)) in sent.iter().zip(last) {
        assert_eq!(key, &keys::edge_key(&o.origin, &o.dest));
        assert_eq!(back, o);
    }
    sender.close(Duration::from_secs(2)).await;
    receiver.close(Duration::from_secs(2)).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn declared_keys_are_capped() {
    let mesh = Mesh::open(config(None, None)).await.unwrap();
    let names: Vec<String> = (0..MAX_DECLARED_KEYS + 10)
        .map(|i| format!("n{i}"))
        .collect();
    let edges = names.iter().map(|n| (n.as_str(), "hub"));
    assert_eq!(
        mesh.declare_edge_keys(edges).await.unwrap(),
        MAX_DECLARED_KEYS
    );
    assert_eq!(
        mesh.declare_edge_keys([("more", "hub")]).await.unwrap(),
        MAX_DECLARED_KEYS
    );
    mesh.close(Duration::from_secs(2)).await;
}
