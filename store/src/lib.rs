//! # store: what an agent knows, kept
//!
//! The per-agent observation store: every [`Observation`] an agent knows,
//! its own and its peers', indexed by edge and time.
//!
//! - De-duplicated on `(robot, seq)`: the same observation arriving by push,
//!   by several query replies and after a restart is stored once.
//! - Queries by edge (exact, or any predicate on `(origin, dest)` such as a
//!   zenoh key-expression test), time range on `finished_at`, robot, and
//!   newest `n` per edge; answers come from memory.
//! - Durable ([`Store::open`]): backed by a redb file `<dir>/store.redb`. The
//!   agent's own observations and seq allocations are committed with
//!   `Durability::Immediate` before the call returns; peers' observations
//!   are written behind as one log record per write (see `disk`), synced
//!   by the next own commit or at most [`WRITE_BEHIND_SYNC`] later (always
//!   crash-safe: a crash may lose the last few, which the peers still hold).
//!   Reopening restores everything.
//! - In memory ([`Store::in_memory`]): the same store without any file, for
//!   experiments and tests.
//! - Bounded by a [`Retention`] policy, in memory and on disk alike.
//!
//! Not for: validating observations against a map, or judging whether a
//! timestamp is plausible (the receiver does that before inserting); the
//! store only refuses observations whose fields break the protocol's rules.
//!
//! ```
//! use ontology::Observation;
//! use store::{Query, Retention, Store};
//! let mut store = Store::in_memory(Retention::default());
//! let obs = Observation { robot: "r1".into(), seq: 1, origin: "a".into(), dest: "b".into(),
//!     started_at: 0, finished_at: 3_000_000_000, travel_time_s: 3.0, held_s: 0.0 };
//! assert!(store.insert(obs.clone()).unwrap());
//! assert!(!store.insert(obs).unwrap()); // same (robot, seq): a no-op
//! let q = Query { origin: Some("a".into()), dest: Some("b".into()), ..Query::default() };
//! assert_eq!(store.query(&q).len(), 1);
//! ```

mod disk;
mod index;
#[cfg(test)]
mod tests;

use ontology::FastHashMap as HashMap;
use std::path::{Path, PathBuf};

use redb::Durability;
use thiserror::Error;

pub use disk::CACHE_BYTES as DISK_CACHE_BYTES;
use disk::{Batch, Disk};
use index::{Index, Key, Outcome};
use ontology::ids::check_id;
use ontology::{MissionTime, Observation, ObservationError, ObservationRef, TimeBase};
pub use protocol::params::in_ranges;

/// How much history a store keeps.
///
/// Default: the newest [`Retention::DEFAULT_PER_EDGE`] (1000) observations per
/// edge, no age limit. Ages are measured in mission time from the newest
/// `finished_at` the store has seen (or the `now` given to [`Store::prune`]):
/// the store never reads a clock.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Retention {
    /// Keep at most this many observations per edge (the newest by `finished_at`).
    pub per_edge: Option<usize>,
    /// Drop observations that finished more than this long ago (ns).
    pub max_age_ns: Option<u64>,
}

impl Retention {
    /// Observations kept per edge by default.
    pub const DEFAULT_PER_EDGE: usize = 1000;

    /// Keeps everything (memory grows without bound: for tests and replays).
    pub fn unbounded() -> Retention {
        Retention {
            per_edge: None,
            max_age_ns: None,
        }
    }
}

impl Default for Retention {
    fn default() -> Retention {
        Retention {
            per_edge: Some(Self::DEFAULT_PER_EDGE),
            max_age_ns: None,
        }
    }
}

/// Why the store could not do what was asked. Every variant about the file
/// names it.
#[derive(Debug, Error)]
pub enum StoreError {
    #[error("cannot create the data directory {path}: {source}")]
    CreateDir {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("cannot open the store {path}: {source} (if the file is damaged, move it aside and the agent starts empty; its peers still hold what it knew)")]
    Open {
        path: PathBuf,
        #[source]
        source: Box<redb::Error>,
    },
    #[error(
        "the store {path} is already open (another agent with the same data directory is running)"
    )]
    Locked { path: PathBuf },
    #[error("the store {path} has schema version {found}, this build reads version {expected}")]
    Schema {
        path: PathBuf,
        found: u64,
        expected: u64,
    },
    #[error("the store {path}: {op} failed: {source}")]
    Disk {
        path: PathBuf,
        op: &'static str,
        #[source]
        source: Box<redb::Error>,
    },
    #[error("observation refused: {0}")]
    Invalid(#[from] ObservationError),
    #[error("no sequence number left for robot {robot:?}")]
    SeqExhausted { robot: String },
    #[error("{}", time_base_mismatch(path, found, wanted))]
    TimeBaseMismatch {
        path: PathBuf,
        found: TimeBase,
        wanted: TimeBase,
    },
    #[error(
        "the store {path} holds {observations} observations from a knowmesh that recorded no \
         time base: their times count from the start of the process that wrote them, which this \
         store does not know. Convert it with `knowmesh store migrate --data-dir {dir} --epoch \
         <that process's --epoch>` (add its --speedup if not 1), or keep only the robot's \
         sequence numbers with `knowmesh store migrate --data-dir {dir} --drop-observations` \
         (peers still hold what they learned)",
        dir = path.parent().unwrap_or(path).display()
    )]
    TimeBaseUnknown { path: PathBuf, observations: usize },
    #[error("the store {path} records a damaged time base (time/* in its meta table)")]
    TimeBaseDamaged { path: PathBuf },
    #[error("the store {path} already counts time in {found}: nothing to migrate")]
    AlreadyTimed { path: PathBuf, found: TimeBase },
}

/// What to do about a store whose time base is not this agent's, in one line.
fn time_base_mismatch(path: &Path, found: &TimeBase, wanted: &TimeBase) -> String {
    let head = format!(
        "the store {} counts time in {found}, this agent in {wanted}, so its times would be misread",
        path.display()
    );
    let fix = match found {
        TimeBase::Unix => "run this agent at --speedup 1 (real time) to use it".to_string(),
        TimeBase::Simulated {
            epoch_unix_ns,
            speedup,
        } => format!(
            "start this agent with --epoch {epoch_unix_ns} --speedup {speedup} to continue that simulation"
        ),
    };
    format!(
        "{head}: {fix}, or give it another --data-dir (keep this one: it holds the robot's sequence numbers)"
    )
}

/// How [`Store::migrate`] turns a store that recorded no time base into one
/// that does.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Migration {
    /// Add `by_ns` to every time (the epoch of the process that wrote them:
    /// its times counted from there) and record `to`.
    Shift { by_ns: u64, to: TimeBase },
    /// Drop every observation, keep the seq high-water marks, record `to`.
    DropObservations { to: TimeBase },
}

/// A query: every field `None` means "any". Time bounds are inclusive, on
/// `finished_at` (ns of mission time).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Query {
    pub origin: Option<String>,
    pub dest: Option<String>,
    /// Only observations with `finished_at >= since`.
    pub since: Option<MissionTime>,
    /// Only observations with `finished_at <= until`.
    pub until: Option<MissionTime>,
    /// Only the newest `n` per edge (after the other filters).
    pub limit_per_edge: Option<usize>,
    /// Only this robot's observations.
    pub robot: Option<String>,
}

impl Query {
    /// What a peer's fetch asks for (over whatever edges match its key).
    pub fn of_fetch(params: &protocol::params::FetchParams) -> Query {
        Query {
            since: params.since,
            until: params.until,
            limit_per_edge: params.limit,
            robot: params.robot.clone(),
            ..Query::default()
        }
    }

    /// Everything about one edge.
    pub fn edge(origin: &str, dest: &str) -> Query {
        Query {
            origin: Some(origin.to_string()),
            dest: Some(dest.to_string()),
            ..Query::default()
        }
    }
}

/// The per-agent observation store (see the module documentation).
pub struct Store {
    index: Index,
    /// Shared with [`OwnCommit`]s, which write without the store.
    disk: Option<std::sync::Arc<Disk>>,
    /// Seq high-water marks: the highest seq ever allocated per robot.
    high_water: HashMap<String, u64>,
    skipped_on_open: usize,
    /// What the times count in, once recorded ([`Self::claim_time_base`]).
    time_base: Option<TimeBase>,
    /// Scratch space for keys evicted by retention, reused across inserts.
    evicted: Vec<Key>,
    /// Write-behind of peers' observations ([`Self::set_write_behind`]).
    write_behind: bool,
    /// Written behind: where each new peer's observation sits in the index
    /// (rebuilt from there when written, so queueing one allocates nothing),
    /// and the keys retention evicted meanwhile.
    deferred_put: Vec<index::Loc>,
    deferred_delete: Vec<Key>,
    /// When the write-behind first saw something deferred (it writes once
    /// that is [`WRITE_BEHIND_AGE`] old).
    deferred_seen: Option<std::time::Instant>,
    /// [`OwnCommit`]s begun and not yet dropped: the write-behind waits for
    /// them rather than queue behind their disk sync.
    own_in_flight: std::sync::Arc<std::sync::atomic::AtomicUsize>,
}

/// An own observation between [`Store::begin_own`] and [`Store::finish_own`]:
/// its seq is allocated, and it is not yet on disk nor visible.
#[must_use = "an own observation is lost unless written and finished"]
pub struct OwnCommit {
    obs: Observation,
    disk: Option<std::sync::Arc<Disk>>,
    _in_flight: InFlight,
}

/// Counts an [`OwnCommit`] in flight, until dropped.
struct InFlight(std::sync::Arc<std::sync::atomic::AtomicUsize>);

impl InFlight {
    fn new(counter: &std::sync::Arc<std::sync::atomic::AtomicUsize>) -> InFlight {
        counter.fetch_add(1, std::sync::atomic::Ordering::AcqRel);
        InFlight(counter.clone())
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        self.0.fetch_sub(1, std::sync::atomic::Ordering::AcqRel);
    }
}

impl std::fmt::Debug for OwnCommit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OwnCommit")
            .field("obs", &self.obs)
            .field("durable", &self.disk.is_some())
            .finish()
    }
}

impl OwnCommit {
    /// The observation, with its seq.
    pub fn observation(&self) -> &Observation {
        &self.obs
    }

    /// Commits the observation and the robot's new high-water mark in one
    /// immediate (synced) transaction; nothing to do in memory. Safe to
    /// call while other threads use the store: redb orders transactions.
    pub fn write(&self) -> Result<(), StoreError> {
        match &self.disk {
            Some(disk) => disk.write(
                &Batch {
                    put: vec![self.obs.view()],
                    high_water: vec![(&self.obs.robot, self.obs.seq)],
                    ..Batch::default()
                },
                Durability::Immediate,
            ),
            None => Ok(()),
        }
    }
}

/// A closure payload as kept on disk, by `(by, seq)`.
pub type StoredClosure = ((String, u64), Vec<u8>);

/// Deferred peer observations written at once when this many are pending.
pub const WRITE_BEHIND_MAX: usize = 4096;

/// How long peers' observations written behind may stay on disk without a
/// disk sync ([`Store::write_deferred_unless_busy`]): written at once, they
/// are synced by the next own commit, or by a write-behind once the last
/// sync is this old. A sync per write-behind cost an agent that receives a
/// push every few seconds a tenth of its CPU (BENCHMARKS.md).
pub const WRITE_BEHIND_SYNC: std::time::Duration = std::time::Duration::from_secs(10);

/// The write-behind ([`Store::write_deferred_unless_busy`]) waits until
/// what it holds is this old, or [`WRITE_BEHIND_BATCH`] many: a commit has
/// a fixed cost, and an agent receiving a push every few seconds paid it
/// for a handful of rows every second.
pub const WRITE_BEHIND_AGE: std::time::Duration = std::time::Duration::from_secs(5);

/// Peers' observations (and evictions) the write-behind writes at once,
/// however young.
pub const WRITE_BEHIND_BATCH: usize = 512;

/// The peer log is rewritten once it holds more than twice the store's
/// observations plus this many entries (a small store is not rewritten for
/// every few writes).
pub const LOG_COMPACT_FLOOR: u64 = 16_384;

impl std::fmt::Debug for Store {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Store")
            .field("path", &self.path())
            .field("len", &self.len())
            .field("edges", &self.edge_count())
            .finish()
    }
}

impl Store {
    /// A store without any file.
    pub fn in_memory(retention: Retention) -> Store {
        Store {
            index: Index::new(retention),
            disk: None,
            high_water: HashMap::default(),
            skipped_on_open: 0,
            time_base: None,
            evicted: Vec::new(),
            write_behind: false,
            deferred_put: Vec::new(),
            deferred_delete: Vec::new(),
            deferred_seen: None,
            own_in_flight: Default::default(),
        }
    }

    /// Write-behind for peers' observations: [`Self::insert_batch`] puts them
    /// in the in-memory index at once (queries see them) and writes them to
    /// disk later, in bulk: at [`Self::write_deferred`], [`Self::flush`], the
    /// next own commit, or when [`WRITE_BEHIND_MAX`] are pending. A crash may
    /// lose peers' observations not yet written (peers still hold them and a
    /// catch-up fetches them again); own observations are never deferred.
    pub fn set_write_behind(&mut self, on: bool) {
        self.write_behind = on;
    }

    /// Peers' observations in memory that are not on disk yet.
    pub fn deferred_len(&self) -> usize {
        self.deferred_put.len()
    }

    /// The write-behind's periodic write (call it every second or so): it
    /// writes what is deferred once that is [`WRITE_BEHIND_AGE`] old or
    /// [`WRITE_BEHIND_BATCH`] many, and not while an [`OwnCommit`] is in
    /// flight: its disk sync would hold this write up, and whoever holds the
    /// store with it (`Ok(0)`; a later call writes them). The write has no
    /// disk sync of its own while the last one is younger than
    /// [`WRITE_BEHIND_SYNC`] (a crash may then lose it as it may lose what
    /// is deferred; peers still hold them), and is synced otherwise.
    pub fn write_deferred_unless_busy(&mut self) -> Result<usize, StoreError> {
        self.write_behind(WRITE_BEHIND_AGE, WRITE_BEHIND_SYNC)
    }

    /// [`Self::write_deferred_unless_busy`] with its age and sync spans.
    fn write_behind(
        &mut self,
        age: std::time::Duration,
        sync: std::time::Duration,
    ) -> Result<usize, StoreError> {
        if self
            .own_in_flight
            .load(std::sync::atomic::Ordering::Acquire)
            > 0
        {
            return Ok(0);
        }
        let held = self.deferred_put.len() + self.deferred_delete.len();
        if held > 0 && held < WRITE_BEHIND_BATCH {
            let since = *self
                .deferred_seen
                .get_or_insert_with(std::time::Instant::now);
            if since.elapsed() < age {
                return Ok(0);
            }
        }
        self.write_deferred_synced_within(sync)
    }

    /// Writes the deferred peers' observations (one Eventual transaction,
    /// synced); a write left unsynced before is synced too.
    pub fn write_deferred(&mut self) -> Result<usize, StoreError> {
        self.write_deferred_synced_within(std::time::Duration::ZERO)
    }

    /// Whether a write since the last disk sync is not synced yet (lost in
    /// a crash).
    pub fn unsynced(&self) -> bool {
        self.disk.as_ref().is_some_and(|d| d.undurable().0)
    }

    /// Writes the deferred peers' observations in one transaction, synced
    /// to disk unless the last sync is younger than `within`.
    fn write_deferred_synced_within(
        &mut self,
        within: std::time::Duration,
    ) -> Result<usize, StoreError> {
        let Some(disk) = &self.disk else {
            self.deferred_put.clear();
            self.deferred_delete.clear();
            self.deferred_seen = None;
            return Ok(0);
        };
        let (unsynced, since_sync) = disk.undurable();
        let durability = if since_sync < within {
            Durability::None
        } else {
            Durability::Eventual
        };
        if self.deferred_put.is_empty() && self.deferred_delete.is_empty() {
            if unsynced && !matches!(durability, Durability::None) {
                disk.flush()?;
            }
            return Ok(0);
        }
        let index = &self.index;
        // Retention may have dropped some before they were written.
        let put: Vec<ObservationRef<'_>> = self
            .deferred_put
            .iter()
            .filter_map(|loc| index.view_at(loc))
            .collect();
        let delete: Vec<(&str, u64)> = self
            .deferred_delete
            .iter()
            .filter(|&&key| !index.contains_key(key))
            .map(|&(r, s)| (index.robot_name(r), s))
            .collect();
        let n = put.len();
        // The log holds at most twice what the store does (and a floor):
        // past that it is rewritten as what the store holds.
        let compact = disk.log_entries() + (put.len() + delete.len()) as u64
            > 2 * index.len() as u64 + LOG_COMPACT_FLOOR;
        if compact {
            disk.compact_log(index.iter(), &delete, Durability::Eventual)?;
        } else {
            let batch = Batch {
                log_put: put,
                delete,
                ..Batch::default()
            };
            if !batch.is_empty() {
                disk.write(&batch, durability)?;
            } else if unsynced && !matches!(durability, Durability::None) {
                disk.flush()?;
            }
        }
        self.deferred_put.clear();
        self.deferred_delete.clear();
        self.deferred_seen = None;
        Ok(n)
    }

    /// Opens (or creates) the durable store `<dir>/store.redb` and loads it.
    /// Records that fail to decode are skipped and counted
    /// ([`Self::skipped_on_open`]); a file that is not a readable redb
    /// database is an error naming it. Retention is applied to what was
    /// loaded, on disk too.
    pub fn open(dir: &Path, retention: Retention) -> Result<Store, StoreError> {
        let (disk, loaded) = Disk::open(dir)?;
        let mut store = Store::in_memory(retention);
        store.skipped_on_open = loaded.skipped;
        store.time_base = loaded.time_base;
        store.high_water = loaded.high_water.into_iter().collect();
        let mut evicted = Vec::new();
        for obs in &loaded.observations {
            store.index.insert(obs.view(), &mut evicted);
        }
        if !evicted.is_empty() {
            let batch = Batch {
                delete: evicted
                    .iter()
                    .map(|&(r, s)| (store.index.robot_name(r), s))
                    .collect(),
                ..Batch::default()
            };
            disk.write(&batch, Durability::Immediate)?;
        }
        store.disk = Some(std::sync::Arc::new(disk));
        Ok(store)
    }

    /// What the store's times count in, once an agent claimed it.
    pub fn time_base(&self) -> Option<TimeBase> {
        self.time_base
    }

    /// Claims the store for an agent whose clock counts in `base`: a store
    /// that records `base` (or a new, empty one, which records it now) is
    /// fine; one that records another base, or holds observations from a
    /// knowmesh that recorded none, is refused with what to do, and nothing
    /// in it is changed.
    pub fn claim_time_base(&mut self, base: TimeBase) -> Result<(), StoreError> {
        let path = || {
            self.path()
                .map(Path::to_path_buf)
                .unwrap_or_else(|| PathBuf::from("(memory)"))
        };
        match self.time_base {
            Some(found) if found == base => Ok(()),
            Some(found) => Err(StoreError::TimeBaseMismatch {
                path: path(),
                found,
                wanted: base,
            }),
            None if !self.is_empty() && self.is_durable() => Err(StoreError::TimeBaseUnknown {
                path: path(),
                observations: self.len(),
            }),
            None => {
                if let Some(disk) = &self.disk {
                    disk.set_time_base(base)?;
                }
                self.time_base = Some(base);
                Ok(())
            }
        }
    }

    /// Gives the store in `dir`, written by a knowmesh that recorded no
    /// time base, one (see [`Migration`]), in one transaction. Refuses a
    /// store that already records one. Returns how many observations it
    /// kept.
    pub fn migrate(dir: &Path, how: Migration) -> Result<usize, StoreError> {
        let (disk, loaded) = Disk::open(dir)?;
        if let Some(found) = loaded.time_base {
            return Err(StoreError::AlreadyTimed {
                path: disk.path().to_path_buf(),
                found,
            });
        }
        match how {
            Migration::Shift { by_ns, to } => disk.rewrite_all(
                |mut o| {
                    o.started_at = o.started_at.checked_add(by_ns)?;
                    o.finished_at = o.finished_at.checked_add(by_ns)?;
                    Some(o)
                },
                to,
            ),
            Migration::DropObservations { to } => disk.rewrite_all(|_| None, to),
        }
    }

    /// The closure payloads kept on disk (`protocol::closure`, as they came
    /// on the wire), by `(by, seq)`; none for a store in memory (its
    /// owner holds them).
    pub fn closures(&self) -> Result<Vec<StoredClosure>, StoreError> {
        match &self.disk {
            Some(d) => d.closures(),
            None => Ok(Vec::new()),
        }
    }

    /// Keeps a closure payload durably (committed before this returns), by
    /// `(by, seq)`; nothing in memory.
    pub fn put_closure(&mut self, by: &str, seq: u64, payload: &[u8]) -> Result<(), StoreError> {
        match &self.disk {
            Some(d) => d.write_closures(&[((by, seq), payload)], &[]),
            None => Ok(()),
        }
    }

    /// Forgets closure payloads (pruned: no longer in force).
    pub fn delete_closures(&mut self, keys: &[(String, u64)]) -> Result<(), StoreError> {
        let keys: Vec<(&str, u64)> = keys.iter().map(|(b, s)| (b.as_str(), *s)).collect();
        match &self.disk {
            Some(d) if !keys.is_empty() => d.write_closures(&[], &keys),
            _ => Ok(()),
        }
    }

    /// True when backed by a file.
    pub fn is_durable(&self) -> bool {
        self.disk.is_some()
    }

    /// The store file, when durable.
    pub fn path(&self) -> Option<&Path> {
        self.disk.as_deref().map(Disk::path)
    }

    /// Inserts a peer's observation. `Ok(true)` if it is new and kept;
    /// `Ok(false)` if `(robot, seq)` is already stored, or retention drops it
    /// at once (it is older than everything kept for its edge). Durable
    /// stores commit it with `Durability::Eventual`. On a disk error the
    /// observation stays in memory for this run.
    pub fn insert(&mut self, obs: Observation) -> Result<bool, StoreError> {
        self.insert_one(obs, false, Durability::Eventual)
    }

    /// This agent's own observation: like [`Self::insert`], but committed
    /// with `Durability::Immediate` before returning, and its seq raises the
    /// robot's high-water mark.
    pub fn insert_own(&mut self, obs: Observation) -> Result<bool, StoreError> {
        self.insert_one(obs, true, Durability::Immediate)
    }

    /// Allocates the next seq for `obs.robot`, sets it, and inserts `obs` as
    /// an own observation, all in one immediate commit (one disk sync instead
    /// of the two of [`Self::next_seq`] + [`Self::insert_own`]). Returns the
    /// observation as stored.
    pub fn record_own(&mut self, mut obs: Observation) -> Result<Observation, StoreError> {
        obs.seq = self.following_seq(&obs.robot)?;
        self.insert_one(obs.clone(), true, Durability::Immediate)?;
        Ok(obs)
    }

    /// The first of the three steps of [`Self::record_own`], for callers
    /// that share the store behind a lock and must not hold it through a
    /// disk sync: allocates the next seq for `obs.robot` (reserved at once,
    /// so a second `begin_own` gets the one after) and validates `obs`.
    /// Then [`OwnCommit::write`] (durable before it returns; needs no
    /// access to the store) and [`Self::finish_own`] (makes it visible).
    ///
    /// Unlike `record_own`, peers' deferred observations do not ride along:
    /// the write-behind writes them. A commit that fails or is dropped
    /// leaves its seq unused, never reused within this run.
    pub fn begin_own(&mut self, mut obs: Observation) -> Result<OwnCommit, StoreError> {
        obs.seq = self.following_seq(&obs.robot)?;
        obs.validate()?;
        self.raise_high_water(&obs.robot, obs.seq);
        Ok(OwnCommit {
            obs,
            disk: self.disk.clone(),
            _in_flight: InFlight::new(&self.own_in_flight),
        })
    }

    /// The last step of [`Self::begin_own`]: puts the written observation in
    /// the index, where queries see it. Returns it.
    pub fn finish_own(&mut self, commit: OwnCommit) -> Result<Observation, StoreError> {
        let OwnCommit { obs, .. } = commit;
        self.evicted.clear();
        self.index.insert(obs.view(), &mut self.evicted);
        // Retention may evict older ones, or this one at once: it is on
        // disk either way, so every evicted key is deleted there.
        if let Some(disk) = &self.disk {
            if !self.evicted.is_empty() {
                let index = &self.index;
                if self.write_behind {
                    self.deferred_delete.extend_from_slice(&self.evicted);
                } else {
                    let batch = Batch {
                        delete: self
                            .evicted
                            .iter()
                            .map(|&(r, s)| (index.robot_name(r), s))
                            .collect(),
                        ..Batch::default()
                    };
                    disk.write(&batch, Durability::Eventual)?;
                }
            }
        }
        Ok(obs)
    }

    /// Many peer observations in one transaction (fetch replies, floods);
    /// returns how many were new and kept. The whole batch is refused, with
    /// nothing inserted, if one observation breaks the protocol's rules.
    pub fn insert_batch(&mut self, batch: Vec<Observation>) -> Result<usize, StoreError> {
        self.insert_many(&batch)
    }

    /// [`Self::insert_batch`] without giving up the observations.
    pub fn insert_many(&mut self, batch: &[Observation]) -> Result<usize, StoreError> {
        let mut stored = Vec::new();
        self.insert_many_marked(batch, &mut stored)
    }

    /// [`Self::insert_many`], also saying which observations were new:
    /// `stored[i]` is true when `batch[i]` was stored (`stored` is cleared
    /// first). Duplicates within the batch, or of what the store holds, are
    /// false, so a caller needs no de-duplication of its own.
    pub fn insert_many_marked(
        &mut self,
        batch: &[Observation],
        stored: &mut Vec<bool>,
    ) -> Result<usize, StoreError> {
        let views: Vec<ObservationRef<'_>> = batch.iter().map(Observation::view).collect();
        self.insert_views_marked(&views, stored)
    }

    /// [`Self::insert_many_marked`] of borrowed observations (as a receiver
    /// decodes them in place): nothing is copied but what the index keeps.
    pub fn insert_views_marked(
        &mut self,
        batch: &[ObservationRef<'_>],
        stored: &mut Vec<bool>,
    ) -> Result<usize, StoreError> {
        stored.clear();
        for obs in batch {
            obs.validate()?;
        }
        self.evicted.clear();
        if self.write_behind && self.disk.is_some() {
            // Written later, in bulk: what is new is queued as it is found.
            let mut new = 0;
            for &obs in batch {
                let (outcome, loc) = self.index.insert_loc(obs, &mut self.evicted);
                let stored_now = outcome == Outcome::Stored;
                stored.push(stored_now);
                if stored_now {
                    new += 1;
                    self.deferred_put.push(loc);
                }
            }
            self.deferred_delete.extend_from_slice(&self.evicted);
            if self.deferred_put.len() >= WRITE_BEHIND_MAX {
                self.write_deferred_unless_busy()?;
            }
            return Ok(new);
        }
        let mut put = Vec::new();
        for &obs in batch {
            let new = self.index.insert(obs, &mut self.evicted) == Outcome::Stored;
            stored.push(new);
            if new && self.disk.is_some() {
                put.push(obs);
            }
        }
        let new = stored.iter().filter(|&&s| s).count();
        if let Some(disk) = &self.disk {
            let batch = Batch {
                put,
                delete: self
                    .evicted
                    .iter()
                    .map(|&(r, s)| (self.index.robot_name(r), s))
                    .collect(),
                ..Batch::default()
            };
            if !batch.is_empty() {
                disk.write(&batch, Durability::Eventual)?;
            }
        }
        Ok(new)
    }

    fn insert_one(
        &mut self,
        obs: Observation,
        own: bool,
        durability: Durability,
    ) -> Result<bool, StoreError> {
        obs.validate()?;
        if own && !self.deferred_put.is_empty() {
            // Pending peers' observations ride along before our own commit.
            self.write_deferred()?;
        }
        self.evicted.clear();
        let outcome = self.index.insert(obs.view(), &mut self.evicted);
        if outcome == Outcome::Known {
            return Ok(false);
        }
        if let Some(disk) = &self.disk {
            let mut batch = Batch::default();
            if outcome == Outcome::Stored {
                batch.put.push(obs.view());
            }
            let index = &self.index;
            batch.delete.extend(
                self.evicted
                    .iter()
                    .map(|&(r, s)| (index.robot_name(r), s))
                    // A dropped newcomer was never written.
                    .filter(|&(r, s)| {
                        !(outcome == Outcome::Dropped && s == obs.seq && r == obs.robot)
                    }),
            );
            if own {
                batch.high_water.push((&obs.robot, obs.seq));
            }
            if !batch.is_empty() {
                disk.write(&batch, durability)?;
            }
        }
        if own {
            self.raise_high_water(&obs.robot, obs.seq);
        }
        Ok(outcome == Outcome::Stored)
    }

    fn raise_high_water(&mut self, robot: &str, seq: u64) {
        match self.high_water.get_mut(robot) {
            Some(hw) => *hw = (*hw).max(seq),
            None => {
                self.high_water.insert(robot.to_string(), seq);
            }
        }
    }

    /// The seq after every one `robot` may have used (nothing is reserved).
    fn following_seq(&self, robot: &str) -> Result<u64, StoreError> {
        check_id(robot).map_err(ObservationError::Robot)?;
        self.seq_floor(robot)
            .checked_add(1)
            .ok_or_else(|| StoreError::SeqExhausted {
                robot: robot.to_string(),
            })
    }

    /// The highest seq that `robot` may have used: the persisted high-water
    /// mark or any stored (or once stored) observation's, whichever is higher.
    fn seq_floor(&self, robot: &str) -> u64 {
        let hw = self.high_water.get(robot).copied().unwrap_or(0);
        hw.max(self.index.max_seq(robot))
    }

    /// Allocates the next seq for `robot` (from 1, never reused). In a durable
    /// store the new high-water mark is committed before this returns, so
    /// the sequence continues after a restart even if retention has dropped
    /// every observation that used it.
    pub fn next_seq(&mut self, robot: &str) -> Result<u64, StoreError> {
        let next = self.following_seq(robot)?;
        if let Some(disk) = &self.disk {
            let batch = Batch {
                high_water: vec![(robot, next)],
                ..Batch::default()
            };
            disk.write(&batch, Durability::Immediate)?;
        }
        self.raise_high_water(robot, next);
        Ok(next)
    }

    /// Applies retention now, measuring ages from `now` (or from the newest
    /// `finished_at` seen, if later). Returns how many observations went.
    pub fn prune(&mut self, now: MissionTime) -> Result<usize, StoreError> {
        self.evicted.clear();
        self.index.prune_all_at(now, &mut self.evicted);
        if let Some(disk) = &self.disk {
            if !self.evicted.is_empty() {
                let batch = Batch {
                    delete: self
                        .evicted
                        .iter()
                        .map(|&(r, s)| (self.index.robot_name(r), s))
                        .collect(),
                    ..Batch::default()
                };
                disk.write(&batch, Durability::Eventual)?;
            }
        }
        Ok(self.evicted.len())
    }

    /// Makes every earlier `Eventual` write durable (no-op in memory).
    pub fn flush(&mut self) -> Result<(), StoreError> {
        self.write_deferred()?;
        match &self.disk {
            Some(disk) => disk.flush(),
            None => Ok(()),
        }
    }

    /// Whether `(robot, seq)` is stored.
    pub fn contains(&self, robot: &str, seq: u64) -> bool {
        self.index.contains(robot, seq)
    }

    /// Number of stored observations.
    pub fn len(&self) -> usize {
        self.index.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Number of edges with at least one stored observation.
    pub fn edge_count(&self) -> usize {
        self.index.edge_count()
    }

    /// Number of stored observations of one edge.
    pub fn count_edge(&self, origin: &str, dest: &str) -> usize {
        self.index.count_edge(origin, dest)
    }

    /// Observations matching `q`, sorted by `(origin, dest, finished_at, robot, seq)`.
    pub fn query(&self, q: &Query) -> Vec<Observation> {
        self.index
            .query_matching(|_, _| true, q)
            .into_iter()
            .map(|o| o.to_owned())
            .collect()
    }

    /// Like [`Self::query`], restricted to edges for which `edge_filter(origin,
    /// dest)` holds (the mesh passes a zenoh key-expression intersection
    /// test), and borrowed from the store (to answer a query, encoding them
    /// as they are).
    pub fn query_matching(
        &self,
        edge_filter: impl Fn(&str, &str) -> bool,
        q: &Query,
    ) -> Vec<ObservationRef<'_>> {
        self.index.query_matching(edge_filter, q)
    }

    /// [`Self::query_matching`], leaving out the observations whose seq
    /// falls in `held(robot)`: sorted, disjoint, inclusive ranges (what a
    /// fetch's asker says it holds), asked once per robot. The same answer
    /// as filtering afterwards (`limit_per_edge` still counts the newest of
    /// the window, held or not), without building what is left out.
    pub fn query_lacking<'h>(
        &self,
        edge_filter: impl Fn(&str, &str) -> bool,
        q: &Query,
        held: impl Fn(&str) -> Option<&'h [(u64, u64)]>,
    ) -> Vec<ObservationRef<'_>> {
        self.index.query_lacking(edge_filter, q, held)
    }

    /// The newest `n` observations of one edge, newest first.
    pub fn newest(&self, origin: &str, dest: &str, n: usize) -> Vec<Observation> {
        self.index.newest(origin, dest, None, n)
    }

    /// The newest `n` observations of one edge by one robot, newest first.
    pub fn newest_by_robot(
        &self,
        origin: &str,
        dest: &str,
        robot: &str,
        n: usize,
    ) -> Vec<Observation> {
        self.index.newest(origin, dest, Some(robot), n)
    }

    /// The newest observation of every edge, sorted by `(origin, dest)`.
    pub fn newest_per_edge(&self) -> Vec<Observation> {
        self.index.newest_per_edge()
    }

    /// `finished_at` of the newest observation of one edge (for staleness checks).
    pub fn newest_finished_at(&self, origin: &str, dest: &str) -> Option<MissionTime> {
        self.index.newest_finished_at(origin, dest)
    }

    /// Every stored observation, in the order of [`Self::query`].
    pub fn iter(&self) -> impl Iterator<Item = Observation> + '_ {
        self.index.iter()
    }

    /// Every stored `(robot, seq)` finished at or after `since` (mission
    /// ns), grouped per robot in id order: what a fetch can say it already
    /// holds, so that peers send only the rest.
    pub fn held_seqs(&self, since: MissionTime) -> Vec<(&str, Vec<u64>)> {
        self.index.held_seqs(since)
    }

    /// Robots with at least one stored observation, sorted.
    pub fn robots(&self) -> Vec<String> {
        self.index.robots()
    }

    /// Records on disk that failed to decode when the store was opened.
    pub fn skipped_on_open(&self) -> usize {
        self.skipped_on_open
    }

    /// The retention policy in force.
    pub fn retention(&self) -> Retention {
        self.index.retention()
    }

    /// Approximate heap memory held by the in-memory index, in bytes.
    pub fn approx_heap_bytes(&self) -> usize {
        self.index.approx_heap_bytes()
            + self
                .high_water
                .keys()
                .map(|k| k.capacity() + 32)
                .sum::<usize>()
            + self.evicted.capacity() * std::mem::size_of::<Key>()
            + self.deferred_put.capacity() * std::mem::size_of::<index::Loc>()
            + self.deferred_delete.capacity() * std::mem::size_of::<Key>()
    }
}

impl Drop for Store {
    fn drop(&mut self) {
        // Best effort: peers' deferred observations go to disk on a clean drop.
        if let Err(e) = self.write_deferred() {
            tracing::warn!("writing deferred observations on close: {e}");
        }
    }
}
