//! # ontology: what a knowmesh agent knows
//!
//! The vocabulary and the knowledge base every agent carries: floor maps
//! ([`map`]), the [`Observation`] the mesh shares, the per-agent
//! [`store`] (indexed by edge and time, durable on disk with redb), and the
//! RDF view of it all ([`rdf`]: Turtle export and SPARQL SELECT with
//! oxigraph). The OWL schema is in `ontology/knowmesh.ttl`.
//!
//! Not for: networking, clocks or terminals. This crate knows nothing of
//! zenoh or tokio; it is pure, deterministic and fast to test.
//!
//! ```
//! use ontology::{Observation, map::builtin};
//! let map = builtin::load("map1").unwrap();
//! let obs = Observation { robot: "r1".into(), seq: 1, origin: map.node(0).id.clone(),
//!     dest: map.node(1).id.clone(), started_at: 0, finished_at: 2_000_000_000, travel_time_s: 2.0 };
//! let bytes = obs.encode();
//! assert_eq!(Observation::decode_valid(&bytes).unwrap(), obs);
//! ```

pub mod ids;
pub mod map;
pub mod observation;
pub mod rdf;
pub mod store;
pub mod time;

/// A hash map with foldhash's fast, per-process randomly seeded hasher: the
/// indexes hash robot names, node ids and `(robot, seq)` keys on every
/// observation, where std's SipHash was a tenth of the ingest time.
pub type FastHashMap<K, V> = std::collections::HashMap<K, V, foldhash::fast::RandomState>;
/// A hash set with the hasher of [`FastHashMap`].
pub type FastHashSet<K> = std::collections::HashSet<K, foldhash::fast::RandomState>;

pub use map::{EdgeIdx, Map, MapError, NodeIdx, NodeKind};
pub use observation::{MissionTime, Observation, ObservationError, ObservationRef, NS_PER_S};
pub use time::TimeBase;
