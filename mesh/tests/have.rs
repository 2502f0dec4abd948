//! A fetch's `have` crosses real zenoh sessions intact, even at its largest
//! (MAX_HAVE_RANGES fragmented ranges: a selector of about 10 KB).

use std::sync::{Arc, Mutex};
use std::time::Duration;

use mesh::Mesh;
use ontology::Observation;
use protocol::params::{FetchParams, Have, MAX_HAVE_RANGES};

mod common;

fn config(listen: Option<u16>, connect: Option<u16>) -> zenoh::Config {
    common::config("have-test", listen, connect)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_largest_have_reaches_the_peer_intact() {
    let port = common::free_port();
    let server = Mesh::open(config(Some(port), None)).await.unwrap();
    let asker = Mesh::open(config(None, Some(port))).await.unwrap();

    let seen: Arc<Mutex<Vec<FetchParams>>> = Arc::default();
    let s = seen.clone();
    let one = Observation {
        robot: "r9".into(),
        seq: 1,
        origin: "a".into(),
        dest: "b".into(),
        started_at: 0,
        finished_at: 1_000_000_000,
        travel_time_s: 1.0,
        held_s: 0.0,
    };
    let _serving = server
        .serve_edges(move |_, params| {
            s.lock().unwrap().push(params.clone());
            let mut replies = protocol::Replies::new();
            replies.push(one.view());
            replies
        })
        .await
        .unwrap();

    // Every other seq of 20 robots: far more ranges than the cap, so the
    // summary is cut to exactly MAX_HAVE_RANGES one-seq ranges.
    let per: Vec<(String, Vec<u64>)> = (0..20)
        .map(|r| (format!("robot-{r}"), (1..=500u64).map(|i| 2 * i).collect()))
        .collect();
    let have = Have::from_seqs(per.iter().map(|(r, v)| (r.as_str(), v.clone())));
    assert_eq!(have.range_count(), MAX_HAVE_RANGES);
    let params = FetchParams {
        since: Some(0),
        have: Some(have.clone()),
        ..FetchParams::default()
    };
    assert!(params.to_selector_params().len() > 8_000);

    let mut reply = None;
    for _ in 0..50 {
        let r = asker
            .fetch("edge/**", &params, Duration::from_secs(2))
            .await
            .unwrap();
        if !r.samples.is_empty() {
            reply = Some(r);
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    let reply = reply.expect("the server never answered");
    assert!(reply.errors.is_empty(), "{:?}", reply.errors);
    let got = seen.lock().unwrap().last().cloned().unwrap();
    assert_eq!(got.have.as_ref(), Some(&have), "have changed on the way");
    assert_eq!(got, params);
    asker.close(Duration::from_secs(2)).await;
    server.close(Duration::from_secs(2)).await;
}
