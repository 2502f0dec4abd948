//! Memory per stored observation, measured by a counting allocator (not by
//! the store's own arithmetic): the in-memory store's target is at most 150
//! bytes per observation, and `Store::approx_heap_bytes` must be close to
//! what the allocator saw.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicIsize, Ordering};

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

/// The in-memory store's target, bytes per stored observation (issue 2).
const TARGET: f64 = 150.0;

#[test]
fn a_stored_observation_costs_at_most_150_bytes_of_heap() {
    let n = 100_000u64;
    // 7 robots on 50 edges, as a small fleet's store holds them.
    let batch: Vec<Observation> = (1..=n)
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
        .collect();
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
