//! # protocol: the knowmesh protocol, written once, with no transport
//!
//! Everything a knowmesh process does with the mesh's bytes, whoever it is
//! (an agent, the monitor, `knowmesh query`) and whatever carries them:
//! - [`keys`]: the key space (`edge/<o>/<d>`, `agent/<id>`, ...);
//! - [`params`]: selector parameters of a fetch (`since`, `until`, `limit`,
//!   `robot`, `have`);
//! - [`codec`]: an observation's plain encoding, version 1, or 3 for a pass
//!   the robot was held on (what a plain push carries and a store keeps);
//! - [`wire`]: an observation's wire formats, plain (v1, v3) and signed
//!   (v2, v4), one decoder for all;
//! - [`signing`]: Ed25519 keys, the fleet's keys, signing and verifying;
//! - [`receive`]: what a receiver checks, refuses and counts ([`Receiver`]);
//! - [`replies`]: an `edge/**` answer, encoded;
//! - [`status`]: the `agent/<id>/status` payload;
//! - [`clocks`]: peers' clock offsets, from the pushes a receiver gets;
//! - [`sample`]: a sample's key and payload, as a receiver reads them.
//!
//! Not for: sessions, sockets, async runtimes or clocks. This crate knows
//! nothing of zenoh or tokio (the `mesh` crate carries these bytes over
//! zenoh), so it is pure, deterministic and fast to test.
//!
//! ```
//! use protocol::{receive::{Receiver, Trust}, keys, codec::Encode};
//! use ontology::Observation;
//! let obs = Observation { robot: "r1".into(), seq: 1, origin: "a".into(), dest: "b".into(),
//!     started_at: 0, finished_at: 2_000_000_000, travel_time_s: 2.0, held_s: 0.0 };
//! let (key, payload) = (keys::edge_key(&obs.origin, &obs.dest), obs.encode());
//! let got = Receiver::new(Trust::Unverified).check(&key, &payload, None, None).unwrap();
//! assert_eq!(got.observation, obs.view());
//! ```

pub mod clocks;
pub mod closure;
pub mod codec;
pub mod keys;
pub mod params;
pub mod receive;
pub mod replies;
pub mod sample;
pub mod signing;
pub mod status;
pub mod wire;

pub use receive::{Receiver, Reject, Trust};
pub use replies::Replies;
pub use sample::{RawSample, SampleView};
