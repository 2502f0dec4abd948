//! The redb file behind a durable [`Store`](crate::Store): `<dir>/store.redb`.
//!
//! Three tables: `observations`, keyed by `(robot, seq)`, holding each
//! observation in its wire encoding (so the file format is the protocol's
//! own, versioned by its first byte): the robot's own, and peers' taken one
//! at a time; `peer_log`, keyed by a growing number, where the write-behind
//! appends each of its batches of peers' observations as one record (puts
//! and deletes, [`LogRecord`]), compacted when it grows to twice what it
//! holds; and `meta`, holding the schema version,
//! one seq high-water mark per robot (`seq/<robot>`), which only grows, and
//! the time base the observations' times count in (`time/base`, with
//! `time/epoch` and `time/speedup` for a simulated clock), written by the
//! first agent that claims the store.

use std::collections::{BTreeMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use redb::{
    Database, Durability, ReadableTable, ReadableTableMetadata, TableDefinition, WriteTransaction,
};

use ontology::{Observation, ObservationRef, TimeBase};
use protocol::codec::{self, Encode};

use crate::StoreError;

const OBSERVATIONS: TableDefinition<(&str, u64), &[u8]> = TableDefinition::new("observations");
const META: TableDefinition<&str, u64> = TableDefinition::new("meta");
/// Peers' observations written behind, a record per write ([`LogRecord`]):
/// one insert per batch, where a row per observation cost a B-tree insert
/// each (BENCHMARKS.md, "Where an agent's CPU goes").
const LOG: TableDefinition<u64, &[u8]> = TableDefinition::new("peer_log");
/// Closures and openings of edges, by `(by, seq)`, each as it came on the
/// wire (`protocol::closure`; signed ones with their signature).
const CLOSURES: TableDefinition<(&str, u64), &[u8]> = TableDefinition::new("closures");
const SCHEMA_KEY: &str = "schema";
/// 2: `peer_log` added. 3: observations may be held passes (their plain
/// encoding is version 3, with the held time). A version-1 or -2 file is
/// read and upgraded; a build that reads only an older schema refuses a
/// newer file, where it would skip what it cannot read and then, rewriting
/// its log, delete it.
const SCHEMA_VERSION: u64 = 3;
const TIME_BASE_KEY: &str = "time/base";
const TIME_EPOCH_KEY: &str = "time/epoch";
const TIME_SPEEDUP_KEY: &str = "time/speedup";
/// `time/base` values.
const BASE_UNIX: u64 = 0;
const BASE_SIMULATED: u64 = 1;
/// redb's page cache (its default is 1 GiB). The in-memory index answers
/// every query, so redb reads only at open and along the B-tree paths a
/// commit rewrites, which 1 MiB keeps hot. What the cache holds is heap an
/// agent keeps, and it fills as the file grows: a store that had written
/// 600k observations held 4.1 MiB more heap than the same store in memory
/// at 8 MiB, 1.5 MiB at 1 MiB (with the default retention, after 200k:
/// 2.5 and 1.5 MiB; below about 40k, a 2.5 MiB file, the two do not
/// differ; `tests/heap.rs`). At 512 KiB, commits of large batches without
/// write-behind ran at half the speed (BENCHMARKS.md, "Where an agent's
/// memory goes").
pub const CACHE_BYTES: usize = 1 << 20;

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
    /// The key of the next `peer_log` record.
    log_next: AtomicU64,
    /// Puts and deletes the log holds (0: empty, and no delete need go there).
    log_entries: AtomicU64,
    /// When the last durable commit ended, and whether a commit with
    /// `Durability::None` came after it (lost in a crash until the next
    /// durable one).
    durable: std::sync::Mutex<(std::time::Instant, bool)>,
}

/// One write to make in a single transaction.
#[derive(Default)]
pub(crate) struct Batch<'a> {
    /// Into `observations`, a row each.
    pub put: Vec<ObservationRef<'a>>,
    /// Into `peer_log`, one record for them all (the write-behind's).
    pub log_put: Vec<ObservationRef<'a>>,
    /// Deleted from `observations`, and from the log when it holds anything.
    pub delete: Vec<(&'a str, u64)>,
    pub high_water: Vec<(&'a str, u64)>,
}

impl Batch<'_> {
    pub fn is_empty(&self) -> bool {
        self.put.is_empty()
            && self.log_put.is_empty()
            && self.delete.is_empty()
            && self.high_water.is_empty()
    }
}

/// A `peer_log` record: a format byte ([`LOG_FORMAT`]), then entries, each
/// a tag byte and its body: `0` put (u32 LE length, the observation's wire
/// encoding), `1` delete (u16 LE length, the robot, u64 LE seq). Replayed in
/// key order at open: a put adds, a delete removes; `observations` rows are
/// added after, so a row always stands.
pub(crate) struct LogRecord;

const LOG_FORMAT: u8 = 1;
/// Observations per record when the log is rewritten whole.
const LOG_COMPACT_CHUNK: usize = 4096;
const LOG_PUT: u8 = 0;
const LOG_DELETE: u8 = 1;

/// A log entry read back.
#[derive(Debug, PartialEq)]
pub(crate) enum LogEntry<'a> {
    Put(&'a [u8]),
    Delete(&'a str, u64),
}

impl LogRecord {
    pub fn encode(put: &[ObservationRef<'_>], delete: &[(&str, u64)]) -> Vec<u8> {
        let mut out = Vec::with_capacity(1 + put.len() * 72 + delete.len() * 24);
        out.push(LOG_FORMAT);
        let mut obs = Vec::with_capacity(64);
        for o in put {
            obs.clear();
            o.encode_into(&mut obs);
            out.push(LOG_PUT);
            out.extend_from_slice(&(obs.len() as u32).to_le_bytes());
            out.extend_from_slice(&obs);
        }
        for &(robot, seq) in delete {
            out.push(LOG_DELETE);
            // Robot ids are checked short (ontology::ids::check_id).
            let r = &robot.as_bytes()[..robot.len().min(u16::MAX as usize)];
            out.extend_from_slice(&(r.len() as u16).to_le_bytes());
            out.extend_from_slice(r);
            out.extend_from_slice(&seq.to_le_bytes());
        }
        out
    }

    /// The entries of `bytes`, in order; `Err` with those read before a
    /// record that is not one (unknown format, cut short, a robot that is
    /// not UTF-8).
    pub fn decode(bytes: &[u8]) -> Result<Vec<LogEntry<'_>>, Vec<LogEntry<'_>>> {
        let mut out = Vec::new();
        let Some((&LOG_FORMAT, mut rest)) = bytes.split_first() else {
            return Err(out);
        };
        fn take<'a>(rest: &mut &'a [u8], n: usize) -> Option<&'a [u8]> {
            let (head, tail) = (rest.get(..n)?, rest.get(n..)?);
            *rest = tail;
            Some(head)
        }
        while let Some((&tag, tail)) = rest.split_first() {
            rest = tail;
            let entry = match tag {
                LOG_PUT => take(&mut rest, 4)
                    .map(|l| u32::from_le_bytes(l.try_into().unwrap()) as usize)
                    .and_then(|len| take(&mut rest, len))
                    .map(LogEntry::Put),
                LOG_DELETE => take(&mut rest, 2)
                    .map(|l| u16::from_le_bytes(l.try_into().unwrap()) as usize)
                    .and_then(|len| take(&mut rest, len))
                    .and_then(|r| std::str::from_utf8(r).ok())
                    .and_then(|r| {
                        let seq = take(&mut rest, 8)?;
                        Some(LogEntry::Delete(
                            r,
                            u64::from_le_bytes(seq.try_into().unwrap()),
                        ))
                    }),
                _ => None,
            };
            match entry {
                Some(e) => out.push(e),
                None => return Err(out),
            }
        }
        Ok(out)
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
        let disk = Disk {
            db,
            path,
            log_next: AtomicU64::new(0),
            log_entries: AtomicU64::new(0),
            durable: std::sync::Mutex::new((std::time::Instant::now(), false)),
        };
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
            txn.open_table(LOG).map_err(|e| open(e.into()))?;
            let mut meta = txn.open_table(META).map_err(|e| open(e.into()))?;
            let found = meta
                .get(SCHEMA_KEY)
                .map_err(|e| open(e.into()))?
                .map(|v| v.value());
            match found {
                // Version 1 lacks only the (now created) log; version 2
                // holds nothing version 3 does not read.
                None | Some(1) | Some(2) => {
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
        let observations = self.replay_log(&txn, observations, &mut skipped)?;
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

    /// Replays `peer_log` (key order) and adds `rows` (the `observations`
    /// table's) after it; counts what it could not read in `skipped`, and
    /// sets the log's counters. Returns the observations in `(robot, seq)`
    /// order, as the rows were.
    fn replay_log(
        &self,
        txn: &redb::ReadTransaction,
        rows: Vec<Observation>,
        skipped: &mut usize,
    ) -> Result<Vec<Observation>, StoreError> {
        let open = |e: redb::Error| StoreError::Open {
            path: self.path.clone(),
            source: Box::new(e),
        };
        let log = txn.open_table(LOG).map_err(|e| open(e.into()))?;
        let mut held: BTreeMap<(String, u64), Observation> = BTreeMap::new();
        let (mut next, mut entries) = (0u64, 0u64);
        for entry in log.iter().map_err(|e| open(e.into()))? {
            let Ok((k, v)) = entry else {
                *skipped += 1;
                tracing::warn!(path = %self.path.display(), "unreadable peer_log record in store; the rest of the log is skipped");
                break;
            };
            let id = k.value();
            next = next.max(id.saturating_add(1));
            let bytes = v.value();
            let read = LogRecord::decode(bytes).unwrap_or_else(|partial| {
                *skipped += 1;
                tracing::warn!(path = %self.path.display(), record = id, "peer_log record cut short or of an unknown format; the rest of it is skipped");
                partial
            });
            entries += read.len() as u64;
            for e in read {
                match e {
                    LogEntry::Put(b) => match codec::decode_owned_valid(b) {
                        Ok(obs) => {
                            held.insert((obs.robot.clone(), obs.seq), obs);
                        }
                        Err(e) => {
                            *skipped += 1;
                            tracing::warn!(path = %self.path.display(), record = id, error = %e, "observation in peer_log does not decode; skipped");
                        }
                    },
                    LogEntry::Delete(robot, seq) => {
                        held.remove(&(robot.to_string(), seq));
                    }
                }
            }
        }
        self.log_next.store(next, Ordering::Release);
        self.log_entries.store(entries, Ordering::Release);
        if held.is_empty() {
            return Ok(rows);
        }
        for obs in rows {
            held.insert((obs.robot.clone(), obs.seq), obs);
        }
        Ok(held.into_values().collect())
    }

    /// Puts and deletes the log holds.
    pub fn log_entries(&self) -> u64 {
        self.log_entries.load(Ordering::Acquire)
    }

    /// Rewrites the log as `keep` (what the store holds, in memory) less
    /// what `observations` rows hold, and deletes `delete` from those rows,
    /// in one transaction. A row committed meanwhile by an own commit stays
    /// a row, whether or not `keep` has it yet.
    pub fn compact_log(
        &self,
        keep: impl Iterator<Item = Observation>,
        delete: &[(&str, u64)],
        durability: Durability,
    ) -> Result<usize, StoreError> {
        let werr = self.err("compact the peer log");
        let mut txn = self.db.begin_write().map_err(|e| werr(e.into()))?;
        txn.set_durability(durability);
        let mut written = 0;
        {
            let mut rows = txn.open_table(OBSERVATIONS).map_err(|e| werr(e.into()))?;
            for &(robot, seq) in delete {
                rows.remove((robot, seq)).map_err(|e| werr(e.into()))?;
            }
            // Rows are the robot's own (and peers' taken one at a time):
            // only an observation of a robot that has rows is looked up.
            let mut row_robots: HashSet<String> = HashSet::new();
            for entry in rows.iter().map_err(|e| werr(e.into()))? {
                let (k, _) = entry.map_err(|e| werr(e.into()))?;
                let (robot, _) = k.value();
                if !row_robots.contains(robot) {
                    row_robots.insert(robot.to_string());
                }
            }
            let mut log = txn.open_table(LOG).map_err(|e| werr(e.into()))?;
            log.retain(|_, _| false).map_err(|e| werr(e.into()))?;
            let mut next = self.log_next.load(Ordering::Acquire);
            // A chunk at a time: memory stays that of one record.
            let mut chunk: Vec<Observation> = Vec::with_capacity(LOG_COMPACT_CHUNK);
            let mut keep = keep.peekable();
            while keep.peek().is_some() {
                chunk.clear();
                for o in keep.by_ref() {
                    let is_row = row_robots.contains(o.robot.as_str())
                        && rows
                            .get((o.robot.as_str(), o.seq))
                            .map_err(|e| werr(e.into()))?
                            .is_some();
                    if !is_row {
                        chunk.push(o);
                        if chunk.len() == LOG_COMPACT_CHUNK {
                            break;
                        }
                    }
                }
                if chunk.is_empty() {
                    break;
                }
                let views: Vec<ObservationRef<'_>> = chunk.iter().map(Observation::view).collect();
                log.insert(next, LogRecord::encode(&views, &[]).as_slice())
                    .map_err(|e| werr(e.into()))?;
                next += 1;
                written += chunk.len();
            }
            self.log_next.store(next, Ordering::Release);
        }
        txn.commit().map_err(|e| werr(e.into()))?;
        self.committed(durability);
        self.log_entries.store(written as u64, Ordering::Release);
        Ok(written)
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
            // Everything kept is a row now.
            let mut log = txn.open_table(LOG).map_err(|e| werr(e.into()))?;
            log.retain(|_, _| false).map_err(|e| werr(e.into()))?;
        }
        write_time_base(&txn, base).map_err(|e| werr(*e))?;
        txn.commit().map_err(|e| werr(e.into()))?;
        self.log_entries.store(0, Ordering::Release);
        Ok(kept)
    }

    /// Writes one batch in one transaction with the given durability.
    pub fn write(&self, batch: &Batch<'_>, durability: Durability) -> Result<(), StoreError> {
        let mut txn = self
            .db
            .begin_write()
            .map_err(|e| self.err("begin write")(e.into()))?;
        txn.set_durability(durability);
        let logged = self.fill(&txn, batch)?;
        txn.commit().map_err(|e| self.err("commit")(e.into()))?;
        self.committed(durability);
        self.log_entries.fetch_add(logged, Ordering::AcqRel);
        Ok(())
    }

    /// Notes a commit's durability (an immediate or eventual one makes every
    /// earlier commit durable).
    fn committed(&self, durability: Durability) {
        let mut d = self.durable.lock().unwrap_or_else(|p| p.into_inner());
        if matches!(durability, Durability::None) {
            d.1 = true;
        } else {
            *d = (std::time::Instant::now(), false);
        }
    }

    /// Whether a commit since the last durable one is not durable yet, and
    /// how long ago that durable commit ended.
    pub fn undurable(&self) -> (bool, std::time::Duration) {
        let d = self.durable.lock().unwrap_or_else(|p| p.into_inner());
        (d.1, d.0.elapsed())
    }

    /// Fills `txn` with `batch`; returns how many entries went to the log.
    fn fill(&self, txn: &WriteTransaction, batch: &Batch<'_>) -> Result<u64, StoreError> {
        let werr = self.err("write");
        let mut obs = txn.open_table(OBSERVATIONS).map_err(|e| werr(e.into()))?;
        for o in &batch.put {
            obs.insert((o.robot, o.seq), o.encode().as_slice())
                .map_err(|e| werr(e.into()))?;
        }
        for &(robot, seq) in &batch.delete {
            obs.remove((robot, seq)).map_err(|e| werr(e.into()))?;
        }
        // A delete must reach the log too once it holds anything: the key
        // may be one of its puts.
        let tombstones = if self.log_entries() > 0 {
            &batch.delete[..]
        } else {
            &[]
        };
        if !batch.log_put.is_empty() || !tombstones.is_empty() {
            let mut log = txn.open_table(LOG).map_err(|e| werr(e.into()))?;
            let id = self.log_next.fetch_add(1, Ordering::AcqRel);
            log.insert(id, LogRecord::encode(&batch.log_put, tombstones).as_slice())
                .map_err(|e| werr(e.into()))?;
        }
        let logged = (batch.log_put.len() + tombstones.len()) as u64;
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
        Ok(logged)
    }

    /// An empty immediate commit: makes every earlier eventual commit durable.
    pub fn flush(&self) -> Result<(), StoreError> {
        let mut txn = self
            .db
            .begin_write()
            .map_err(|e| self.err("begin write")(e.into()))?;
        txn.set_durability(Durability::Immediate);
        txn.commit().map_err(|e| self.err("flush")(e.into()))?;
        self.committed(Durability::Immediate);
        Ok(())
    }
}
