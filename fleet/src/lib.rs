//! A knowmesh fleet on one host, as processes: what `knowmesh launch`, the
//! benchmark (`knowmesh bench`) and the multi-process tests share to start
//! one.
//!
//! - [`zenohd`]: zenoh's own router, found in `$KNOWMESH_ZENOHD` or on
//!   `PATH` and checked to speak the zenoh of this build
//!   ([`ZENOH_VERSION`], the one place the version is written);
//! - [`routers`]: K routers on given loopback ports, with
//!   `deploy/router.json5`'s settings, connected in a chain or each to
//!   every earlier one, waited for until they listen, stopped in order;
//! - [`signals`]: a supervisor's stop signals, and children tied to it: a
//!   process group of their own and a death signal when it ends
//!   ([`signals::spawn_tied`]);
//! - [`output`]: a child's stdout read line by line on a thread of its own.
//!
//! Not for: zenoh sessions or anything an agent does (this crate has
//! neither zenoh nor tokio, and the agent library does not link it);
//! picking free ports (`mesh::ports`, whose callers hand the ports in).
//!
//! ```no_run
//! use knowmesh_fleet::routers::{Links, RouterOptions, Routers};
//! use knowmesh_fleet::zenohd::Zenohd;
//!
//! let zenohd = Zenohd::find()?;
//! let mut routers = Routers::start(zenohd.path(), &[17447, 17448], &RouterOptions::new(Links::Chain))?;
//! println!("site 1 at {}", routers.endpoint(0));
//! routers.stop();
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod output;
pub mod routers;
pub mod signals;
pub mod zenohd;

pub use zenohd::ZENOH_VERSION;
