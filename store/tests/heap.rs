//! Memory per stored observation, measured by a counting allocator (not by
//! the store's own arithmetic): the in-memory store's target is at most 150
//! bytes per observation, and `Store::approx_heap_bytes` must be close to
//! what the allocator saw; and a durable store holds little more heap than
//! the same store in memory, however much it has written.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicIsize, Ordering};
use std::sync::Mutex;

use ontology::Observation;
use store::{Retention, Store};

struct Counting;

static LIVE: AtomicIsize = AtomicIsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        LIVE.fetch_add(l.size() as isize, Ordering::Relaxed);
        // SAFETY: the caller's contract, handed on to the system allocator.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        LIVE.fetch_sub(l.size() as isize, Ordering::Relaxed);
        // SAFETY: as for alloc.
        unsafe { System.dealloc(p, l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: Layout, new: usize) -> *mut u8 {
        LIVE.fetch_add(new as isize - l.size() as isize, Ordering::Relaxed);
        // SAFETY: as for alloc.
        unsafe { System.realloc(p, l, new) }
    }
}

#[global_allocator]
static A: Counting = Counting;

/// One measurement at a time: the count is the whole process's.
static ONE_AT_A_TIME: Mutex<()> = Mutex::new(());

/// `n` observations of 7 robots on 50 edges, as a small fleet's store holds them.
fn observations(n: u64) -> Vec<Observation> {
    (1..=n)
        .map(|i| Observation {
            robot: format!("r{}", i % 7),
            seq: i,
            origin: format!("n{}", i % 50),
            dest: "x".into(),
            started_at: i,
            finished_at: i + 1,
            travel_time_s: 1.0,
            held_s: 0.0,
        })
        .collect()
}

/// The in-memory store's target, bytes per stored observation (issue 2).
const TARGET: f64 = 150.0;

#[test]
fn a_stored_observation_costs_at_most_150_bytes_of_heap() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    let n = 100_000u64;
    let batch = observations(n);
    let mut s = Store::in_memory(Retention::unbounded());
    let before = LIVE.load(Ordering::Relaxed);
    for chunk in batch.chunks(1024) {
        s.insert_batch(chunk.to_vec()).unwrap();
    }
    let used = (LIVE.load(Ordering::Relaxed) - before) as f64;
    drop(batch);
    let per = used / n as f64;
    assert_eq!(s.len(), n as usize);
    assert!(
        per <= TARGET,
        "{per:.1} bytes of heap per observation (target {TARGET})"
    );
    // The store's own estimate is within a quarter of the allocator's count.
    let approx = s.approx_heap_bytes() as f64;
    assert!(
        (approx / used - 1.0).abs() < 0.25,
        "approx_heap_bytes says {approx:.0}, the allocator {used:.0}"
    );
    eprintln!(
        "store: {per:.1} bytes per observation (allocator), approx_heap_bytes {:.1}",
        approx / n as f64
    );
}

/// Heap the store `fill` leaves behind, as the allocator counts it.
fn heap_after(fill: impl FnOnce() -> Store) -> (isize, Store) {
    let before = LIVE.load(Ordering::Relaxed);
    let s = fill();
    (LIVE.load(Ordering::Relaxed) - before, s)
}

#[test]
fn a_durable_store_holds_at_most_2_1_mib_more_heap_than_one_in_memory_however_much_it_wrote() {
    let _one = ONE_AT_A_TIME.lock().unwrap_or_else(|p| p.into_inner());
    // As an agent's write-behind stores peers' pushes: a batch at a time,
    // 500 observations each, 200k in all (a file many times the cache).
    let n = 200_000u64;
    let all = observations(n);
    let (in_memory, mem) = heap_after(|| {
        let mut s = Store::in_memory(Retention::unbounded());
        for chunk in all.chunks(500) {
            s.insert_batch(chunk.to_vec()).unwrap();
        }
        s
    });
    let dir = tempfile::tempdir().unwrap();
    let (durable, disk) = heap_after(|| {
        let mut s = Store::open(dir.path(), Retention::unbounded()).unwrap();
        s.set_write_behind(true);
        for chunk in all.chunks(500) {
            s.insert_batch(chunk.to_vec()).unwrap();
            s.write_deferred().unwrap();
        }
        s
    });
    assert_eq!((mem.len(), disk.len()), (n as usize, n as usize));
    let file = std::fs::metadata(dir.path().join("store.redb"))
        .unwrap()
        .len();
    assert!(
        file > 8 * store::DISK_CACHE_BYTES as u64,
        "the file ({file} bytes) is not many times redb's cache: the test proves nothing"
    );
    let mib = |b: f64| b / (1 << 20) as f64;
    let extra = mib((durable - in_memory) as f64);
    eprintln!(
        "durable store: {extra:.2} MiB of heap more than in memory, file {:.1} MiB",
        mib(file as f64)
    );
    // redb's own state (its allocator's bitmaps and its region header, about
    // 1.1 MiB in a bench member, heaptrack) and its 1 MiB cache, which fills
    // as the file grows.
    assert!(
        extra <= 2.1,
        "a durable store holds {extra:.2} MiB more heap than the same store in memory \
         (redb's own 1.1 MiB and its 1 MiB cache allowed)"
    );
}
