//! Stepping allocates nothing: a counting global allocator watches 2,000 decisions.
//! (With a thread pool, rayon's job queue allocates once every 63 steps; see below.)
//!
//! One test per binary, so no other test allocates while it counts.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use forage_sim::{ArenaBatch, BatchConfig, Condition, ConditionSchedule, StepBuffers};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations_over(threads: usize, decisions: usize) -> usize {
    let n = 64;
    let mut batch = ArenaBatch::new(BatchConfig {
        num_arenas: n,
        threads,
        conditions: ConditionSchedule::PerTrial(vec![Condition::Normal, Condition::Fog]),
        ..BatchConfig::default()
    })
    .unwrap();
    let mut out = StepBuffers::new(n);
    // Turning while walking: agents wander into trunks and trials end and reset.
    let actions: Vec<[f32; 3]> = (0..n)
        .map(|i| [0.3, 1.0, (i as f32 / n as f32) * 2.0 - 1.0])
        .collect();
    for _ in 0..200 {
        batch.step(&actions, &mut out.as_outputs()).unwrap();
    }
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let mut trials = 0;
    for _ in 0..decisions {
        batch.step(&actions, &mut out.as_outputs()).unwrap();
        trials += out.terminated.iter().filter(|t| **t == 1).count();
    }
    let after = ALLOCATIONS.load(Ordering::Relaxed);
    assert!(trials > 0, "no trial ended: resets went unexercised");
    after - before
}

#[test]
fn stepping_allocates_nothing() {
    assert_eq!(
        allocations_over(1, 2000),
        0,
        "allocations on the caller's thread"
    );
    // Handing a step to rayon's pool pushes one job onto its injector queue, which allocates a
    // block of 63 slots each time one fills: one allocation per 63 steps, whatever the arena
    // count, and none of ours.
    let pooled = allocations_over(2, 2000);
    assert!(
        pooled <= 2000 / 63 + 1,
        "{pooled} allocations in 2000 pooled steps"
    );
}
