//! The redb file behind a durable [`Store`](crate::Store): `<dir>/store.redb`.
//!
//! Two tables: `observations`, keyed by `(robot, seq)`, holding each
//! observation in its wire encoding (so the file format is the protocol's
//! own, versioned by its first byte); and `meta`, holding the schema version,
//! one seq high-water mark per robot (`seq/<robot>`), which only grows, and
//! the time base the observations' times count in (`time/base`, with
//! `time/epoch` and `time/speedup` for a simulated clock), written by the
//! first agent that claims the store.

use std::path::{Path, PathBuf};

use redb::{
    Database, Durability, ReadableTable, ReadableTableMetadata, TableDefinition, WriteTransaction,
};

use ontology::{Observation, ObservationRef, TimeBase};
use protocol::codec::{self, Encode};

use crate::StoreError;

const OBSERVATIONS: TableDefinition<(&str, u64), &[u8]> = TableDefinition::new("observations");
const META: TableDefinition<&str, u64> = TableDefinition::new("meta");
/// Closures and openings of edges, by `(by, seq)`, each as it came on the
/// wire (`protocol::closure`; signed ones with their signature).
const CLOSURES: TableDefinition<(&str, u64), &[u8]> = TableDefinition::new("closures");
const SCHEMA_KEY: &str = "schema";
const SCHEMA_VERSION: u64 = 1;
const TIME_BASE_KEY: &str = "time/base";
const TIME_EPOCH_KEY: &str = "time/epoch";
const TIME_SPEEDUP_KEY: &str = "time/speedup";
/// `time/base` values.
const BASE_UNIX: u64 = 0;
const BASE_SIMULATED: u64 = 1;
/// redb's page cache (its default is 1 GiB). The in-memory index answers
/// every query, so redb reads only at open and along the B-tree paths a
/// commit rewrites; a few MiB keep those hot, and an agent's memory bounded
/// as its file grows (BENCHMARKS.md, scale).
const CACHE_BYTES: usize = 8 << 20;

pub(crate) fn seq_key(robot: &str) -> String {
    format!("seq/{robot}")
}

/// What was on disk when the store was opened.
pub(crate) struct Loaded {
    pub observations: Vec<Observation>,
    /// The time base recorded, if any (`None`: a new store, or one written
    /// before knowmesh recorded it).
    pub time_base: Option<TimeBase>,
    /// Records that failed to decode or disagreed with their key.
    pub skipped: usize,
    /// `(robot, high-water seq)`.
    pub high_water: Vec<(String, u64)>,
}

/// Writes `base` into the meta table of `txn`.
fn write_time_base(txn: &WriteTransaction, base: TimeBase) -> Result<(), Box<redb::Error>> {
    let mut meta = txn.open_table(META).map_err(|e| Box::new(e.into()))?;
    let (kind, epoch, speedup) = match base {
        TimeBase::Unix => (BASE_UNIX, 0, 1.0f64),
        TimeBase::Simulated {
            epoch_unix_ns,
            speedup,
        } => (BASE_SIMULATED, epoch_unix_ns, speedup),
    };
    for (k, v) in [
        (TIME_BASE_KEY, kind),
        (TIME_EPOCH_KEY, epoch),
        (TIME_SPEEDUP_KEY, speedup.to_bits()),
    ] {
        meta.insert(k, v).map_err(|e| Box::new(e.into()))?;
    }
    Ok(())
}

pub(crate) struct Disk {
    db: Database,
    path: PathBuf,
}

/// One write to make in a single transaction.
#[derive(Default)]
pub(crate) struct Batch<'a> {
    pub put: Vec<ObservationRef<'a>>,
    pub delete: Vec<(&'a str, u64)>,
    pub high_water: Vec<(&'a str, u64)>,
}

impl Batch<'_> {
    pub fn is_empty(&self) -> bool {
        self.put.is_empty() && self.delete.is_empty() && self.high_water.is_empty()
    }
}

impl Disk {
    pub fn open(dir: &Path) -> Result<(Disk, Loaded), StoreError> {
        std::fs::create_dir_all(dir).map_err(|source| StoreError::CreateDir {
            path: dir.to_path_buf(),
            source,
        })?;
        let path = dir.join("store.redb");
        let db = redb::Builder::new()
            .set_cache_size(CACHE_BYTES)
            .create(&path)
            .map_err(|e| match e {
                redb::DatabaseError::DatabaseAlreadyOpen => {
                    StoreError::Locked { path: path.clone() }
                }
                other => StoreError::Open {
                    path: path.clone(),
                    source: Box::new(other.into()),
                },
            })?;
        let disk = Disk { db, path };
        disk.init()?;
        let loaded = disk.load()?;
        Ok((disk, loaded))
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    fn err(&self, op: &'static str) -> impl Fn(redb::Error) -> StoreError + '_ {
        move |source| StoreError::Disk {
            path: self.path.clone(),
            op,
            source: Box::new(source),
        }
    }

    /// Creates the tables and checks the schema version.
    fn init(&self) -> Result<(), StoreError> {
        let open = |e: redb::Error| StoreError::Open {
            path: self.path.clone(),
            source: Box::new(e),
        };
        let txn = self.db.begin_write().map_err(|e| open(e.into()))?;
        {
            txn.open_table(OBSERVATIONS).map_err(|e| open(e.into()))?;
            txn.open_table(CLOSURES).map_err(|e| open(e.into()))?;
            let mut meta = txn.open_table(META).map_err(|e| open(e.into()))?;
            let found = meta
                .get(SCHEMA_KEY)
                .map_err(|e| open(e.into()))?
                .map(|v| v.value());
            match found {
                None => {
                    meta.insert(SCHEMA_KEY, SCHEMA_VERSION)
                        .map_err(|e| open(e.into()))?;
                }
                Some(SCHEMA_VERSION) => {}
                Some(v) => {
                    return Err(StoreError::Schema {
                        path: self.path.clone(),
                        found: v,
                        expected: SCHEMA_VERSION,
                    })
                }
            }
        }
        txn.commit().map_err(|e| open(e.into()))
    }

    fn load(&self) -> Result<Loaded, StoreError> {
        let open = |e: redb::Error| StoreError::Open {
            path: self.path.clone(),
            source: Box::new(e),
        };
        let txn = self.db.begin_read().map_err(|e| open(e.into()))?;
        let table = txn.open_table(OBSERVATIONS).map_err(|e| open(e.into()))?;
        let mut observations = Vec::with_capacity(table.len().unwrap_or(0) as usize);
        let mut skipped = 0;
        for entry in table.iter().map_err(|e| open(e.into()))? {
            let Ok((k, v)) = entry else {
                // A damaged page: count it and stop reading this table rather
                // than risk looping over the same failure.
                skipped += 1;
                tracing::warn!(path = %self.path.display(), "unreadable record in store; the rest of the table is skipped");
                break;
            };
            let (robot, seq) = k.value();
            match codec::decode_owned_valid(v.value()) {
                Ok(obs) if obs.robot == robot && obs.seq == seq => observations.push(obs),
                Ok(_) => {
                    skipped += 1;
                    tracing::warn!(path = %self.path.display(), robot, seq, "stored record disagrees with its key; skipped");
                }
                Err(e) => {
                    skipped += 1;
                    tracing::warn!(path = %self.path.display(), robot, seq, error = %e, "stored record does not decode; skipped");
                }
            }
        }
        let meta = txn.open_table(META).map_err(|e| open(e.into()))?;
        let mut high_water = Vec::new();
        let mut time = [None; 3];
        for entry in meta.iter().map_err(|e| open(e.into()))? {
            let (k, v) = entry.map_err(|e| open(e.into()))?;
            let k = k.value();
            if let Some(robot) = k.strip_prefix("seq/") {
                high_water.push((robot.to_string(), v.value()));
            }
            let slot = [TIME_BASE_KEY, TIME_EPOCH_KEY, TIME_SPEEDUP_KEY]
                .iter()
                .position(|t| *t == k);
            if let Some(i) = slot {
                time[i] = Some(v.value());
            }
        }
        let time_base = match time {
            [None, ..] => None,
            [Some(BASE_UNIX), ..] => Some(TimeBase::Unix),
            [Some(BASE_SIMULATED), Some(epoch_unix_ns), Some(bits)] => Some(TimeBase::Simulated {
                epoch_unix_ns,
                speedup: f64::from_bits(bits),
            }),
            _ => {
                return Err(StoreError::TimeBaseDamaged {
                    path: self.path.clone(),
                })
            }
        };
        Ok(Loaded {
            observations,
            time_base,
            skipped,
            high_water,
        })
    }

    /// Every closure payload on disk, by `(by, seq)`.
    pub fn closures(&self) -> Result<Vec<crate::StoredClosure>, StoreError> {
        let open = |e: redb::Error| StoreError::Open {
            path: self.path.clone(),
            source: Box::new(e),
        };
        let txn = self.db.begin_read().map_err(|e| open(e.into()))?;
        let table = txn.open_table(CLOSURES).map_err(|e| open(e.into()))?;
        let mut out = Vec::new();
        for entry in table.iter().map_err(|e| open(e.into()))? {
            let (k, v) = entry.map_err(|e| open(e.into()))?;
            let (by, seq) = k.value();
            out.push(((by.to_string(), seq), v.value().to_vec()));
        }
        Ok(out)
    }

    /// Puts and deletes closure payloads in one immediate commit.
    pub fn write_closures(
        &self,
        put: &[((&str, u64), &[u8])],
        delete: &[(&str, u64)],
    ) -> Result<(), StoreError> {
        let werr = self.err("write closures");
        let mut txn = self.db.begin_write().map_err(|e| werr(e.into()))?;
        txn.set_durability(Durability::Immediate);
        {
            let mut t = txn.open_table(CLOSURES).map_err(|e| werr(e.into()))?;
            for &(k, v) in put {
                t.insert(k, v).map_err(|e| werr(e.into()))?;
            }
            for &k in delete {
                t.remove(k).map_err(|e| werr(e.into()))?;
            }
        }
        txn.commit().map_err(|e| werr(e.into()))
    }

    /// Records the time base the store's times count in (one immediate commit).
    pub fn set_time_base(&self, base: TimeBase) -> Result<(), StoreError> {
        let werr = self.err("record the time base");
        let txn = self.db.begin_write().map_err(|e| werr(e.into()))?;
        write_time_base(&txn, base).map_err(|e| werr(*e))?;
        txn.commit().map_err(|e| werr(e.into()))
    }

    /// Rewrites every observation as `rewrite` says (`None` drops it) and
    /// records `base`, in one immediate transaction: a migration happens
    /// whole or not at all. Seq high-water marks are kept. Returns how many
    /// observations were kept.
    pub fn rewrite_all(
        &self,
        rewrite: impl Fn(Observation) -> Option<Observation>,
        base: TimeBase,
    ) -> Result<usize, StoreError> {
        let werr = self.err("migrate");
        let loaded = self.load()?;
        let txn = self.db.begin_write().map_err(|e| werr(e.into()))?;
        let mut kept = 0;
        {
            let mut table = txn.open_table(OBSERVATIONS).map_err(|e| werr(e.into()))?;
            for obs in loaded.observations {
                let (robot, seq) = (obs.robot.clone(), obs.seq);
                table
                    .remove((robot.as_str(), seq))
                    .map_err(|e| werr(e.into()))?;
                if let Some(new) = rewrite(obs) {
                    table
                        .insert((new.robot.as_str(), new.seq), new.encode().as_slice())
                        .map_err(|e| werr(e.into()))?;
                    kept += 1;
                }
            }
        }
        write_time_base(&txn, base).map_err(|e| werr(*e))?;
        txn.commit().map_err(|e| werr(e.into()))?;
        Ok(kept)
    }

    /// Writes one batch in one transaction with the given durability.
    pub fn write(&self, batch: &Batch<'_>, durability: Durability) -> Result<(), StoreError> {
        let mut txn = self
            .db
            .begin_write()
            .map_err(|e| self.err("begin write")(e.into()))?;
        txn.set_durability(durability);
        self.fill(&txn, batch)?;
        txn.commit().map_err(|e| self.err("commit")(e.into()))
    }

    fn fill(&self, txn: &WriteTransaction, batch: &Batch<'_>) -> Result<(), StoreError> {
        let werr = self.err("write");
        let mut obs = txn.open_table(OBSERVATIONS).map_err(|e| werr(e.into()))?;
        for o in &batch.put {
            obs.insert((o.robot, o.seq), o.encode().as_slice())
                .map_err(|e| werr(e.into()))?;
        }
        for &(robot, seq) in &batch.delete {
            obs.remove((robot, seq)).map_err(|e| werr(e.into()))?;
        }
        if !batch.high_water.is_empty() {
            let mut meta = txn.open_table(META).map_err(|e| werr(e.into()))?;
            for &(robot, seq) in &batch.high_water {
                let key = seq_key(robot);
                let old = meta
                    .get(key.as_str())
                    .map_err(|e| werr(e.into()))?
                    .map_or(0, |v| v.value());
                if seq > old {
                    meta.insert(key.as_str(), seq).map_err(|e| werr(e.into()))?;
                }
            }
        }
        Ok(())
    }

    /// An empty immediate commit: makes every earlier eventual commit durable.
    pub fn flush(&self) -> Result<(), StoreError> {
        let mut txn = self
            .db
            .begin_write()
            .map_err(|e| self.err("begin write")(e.into()))?;
        txn.set_durability(Durability::Immediate);
        txn.commit().map_err(|e| self.err("flush")(e.into()))
    }
}
