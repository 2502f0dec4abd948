//! # mesh: knowmesh over zenoh
//!
//! The zenoh layer, and nothing else: the session ([`Mesh`]) that publishes
//! observations and statuses, serves `edge/**` and text queryables, fetches
//! with every target and no consolidation, and tracks presence by
//! liveliness; and its configuration from a file plus the usual flags
//! ([`config`]). What the bytes mean (keys, parameters, wire formats,
//! validation, replies, status) is the `protocol` crate's, which this crate
//! carries and never re-implements.
//!
//! Not for: estimation, planning or simulation (those crates know nothing of
//! zenoh), nor terminal output. The `cli` feature derives clap flags for
//! [`ZenohArgs`]; libraries build without it.
//!
//! ```no_run
//! # async fn demo() -> anyhow::Result<()> {
//! use mesh::{Mesh, ZenohArgs};
//! use protocol::params::FetchParams;
//! let config = ZenohArgs { no_multicast_scouting: true, ..Default::default() }.to_config()?;
//! let mesh = Mesh::open(config).await?;
//! let reply = mesh.fetch("edge/**", &FetchParams { limit: Some(10), ..Default::default() },
//!                        std::time::Duration::from_secs(1)).await?;
//! println!("{} observations", reply.samples.len());
//! # Ok(()) }
//! ```

pub mod config;
pub mod ports;
pub mod session;

pub use config::{ConfigError, ZenohArgs};
pub use session::{FetchMode, FetchReply, Mesh, MeshError, Presence, Push, Reply};
