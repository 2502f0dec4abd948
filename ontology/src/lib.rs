//! # ontology: the vocabulary every knowmesh crate speaks
//!
//! Ids ([`ids`]), floor maps and their file formats ([`map`]: built-in,
//! TOML/JSON, Nav2 GeoJSON), the [`Observation`] the mesh shares and when
//! it is valid, and the [`TimeBase`] its times count in.
//!
//! Not for: storing observations (the `store` crate), their RDF view
//! (`rdf`), or their bytes on the wire (`protocol`); networking, clocks or
//! terminals. No database, SPARQL engine or codec is linked here (checked
//! by `.ci/invariants`): every pure crate speaks this vocabulary cheaply.
//!
//! ```
//! use ontology::{Observation, map::builtin};
//! let map = builtin::load("map1").unwrap();
//! let obs = Observation { robot: "r1".into(), seq: 1, origin: map.node(0).id.clone(),
//!     dest: map.node(1).id.clone(), started_at: 0, finished_at: 2_000_000_000, travel_time_s: 2.0, held_s: 0.0 };
//! assert!(obs.validate().is_ok());
//! assert_eq!(obs.key(), format!("edge/{}/{}", obs.origin, obs.dest));
//! ```

pub mod ids;
pub mod map;
pub mod observation;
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
