//! # mesh: the knowmesh protocol over zenoh, written once
//!
//! Key expressions ([`keys`]), selector parameters ([`params`]), zenoh
//! configuration from a file and the usual flags ([`config`]), what a
//! receiver does with peers' input ([`inbound`]), the status payload
//! ([`status`]) and the zenoh session wrapper that publishes, serves,
//! fetches and tracks presence ([`session`]). Both the agent and the
//! monitor use this crate; neither re-implements any of it.
//!
//! Not for: estimation, planning or simulation (those crates know nothing of
//! zenoh), nor terminal output.
//!
//! ```no_run
//! # async fn demo() -> anyhow::Result<()> {
//! use mesh::{Mesh, ZenohArgs, params::FetchParams};
//! let config = ZenohArgs { no_multicast_scouting: true, ..Default::default() }.to_config()?;
//! let mesh = Mesh::open(config).await?;
//! let reply = mesh.fetch("edge/**", &FetchParams { limit: Some(10), ..Default::default() },
//!                        std::time::Duration::from_secs(1)).await?;
//! println!("{} observations", reply.samples.len());
//! # Ok(()) }
//! ```

pub mod config;
pub mod inbound;
pub mod keys;
pub mod params;
pub mod replies;
pub mod session;
pub mod signing;
pub mod status;

pub use config::{ConfigError, ZenohArgs};
pub use replies::Replies;
pub use session::{FetchReply, Mesh, MeshError, Presence, Push, RawSample, SampleView};
