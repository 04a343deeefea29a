//! `swarm stage KIND NAME`: one stage process, as the supervisor starts it.

use swarm::supervisor::StageKind;

use super::Outcome;

/// Counts heap allocations so stage heartbeats can show that the per-scan path makes none.
struct CountingAllocator;

static ALLOCATIONS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

// SAFETY: forwards to the system allocator; the counter is a relaxed atomic (no allocation).
unsafe impl std::alloc::GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: std::alloc::Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        unsafe { std::alloc::System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        unsafe { std::alloc::System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

/// Run one stage process (the supervisor starts these; config in SWARM_STAGE_CONFIG).
#[derive(clap::Args)]
pub struct Args {
    /// The stage's kind.
    #[arg(value_enum)]
    kind: StageKind,
    /// Stage name (its heartbeat topic).
    name: String,
}

pub fn run(args: Args) -> Outcome {
    swarm_runtime::init_logging();
    swarm_runtime::set_allocation_counter(|| ALLOCATIONS.load(std::sync::atomic::Ordering::Relaxed));
    let config = swarm_runtime::stage_config_text();
    args.kind.run(&args.name, &config).map_err(|e| format!("stage {}: {e}", args.name).into())
}
