//! The iceoryx2 service variant every stage uses: iceoryx2 0.10's `ipc::Service` in every
//! shared-memory respect — the same storage, connection, event and allocator types, so the same
//! files, layouts and wire behaviour — except for one process-local detail: the reference-counted
//! handle iceoryx2 creates per loaned sample ([`iceoryx2::service::Service::ArcThreadSafetyPolicy`]).
//!
//! `ipc::Service` makes that handle an `Rc`, so every loan allocates (48 bytes) and every send
//! frees. Here it is a [`PooledRc`]: the same single-threaded reference count, its memory taken
//! from a per-thread free list that keeps what a dropped handle gave back. After the first
//! publishes of a topic a loan no longer reaches the heap, which is what "no allocation per scan"
//! asks of the stages (`tests/no_alloc.rs` counts).
//!
//! Upgrading iceoryx2: the variant implements its `#[doc(hidden)]` `ServiceInternal` marker and
//! copies `ipc::Service`'s associated types, so compare them with the new release's `ipc.rs`;
//! the test that reads the variant's samples through a plain `ipc::Service` catches a mismatch.

use core::alloc::Layout;
use core::cell::Cell;
use core::fmt::Debug;
use core::marker::PhantomData;
use core::ops::Deref;
use core::ptr::NonNull;

use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_bb_elementary_traits::zero_copy_send::ZeroCopySend;
use iceoryx2_cal::arc_sync_policy::{ArcSyncPolicy, ArcSyncPolicyCreationError, LockGuard};
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::*;

/// iceoryx2's inter-process service with pooled per-sample handles (see the module text).
#[derive(Debug, Clone)]
pub struct Ipc {}

// The associated types are `iceoryx2::service::ipc::Service`'s, one for one; only
// `ArcThreadSafetyPolicy` differs.
impl iceoryx2::service::Service for Ipc {
    type StaticStorage = static_storage::recommended::Ipc;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::PersistentIpc<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> = dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = zero_copy_connection::recommended::Ipc;
    type Event = event::recommended::Ipc;
    type Monitoring = monitoring::recommended::Ipc;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> = PooledRc<T>;
    type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> = dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

impl iceoryx2::service::internal::ServiceInternal<Ipc> for Ipc {}

/// Blocks up to this size (bytes, including the count) are pooled; larger ones — per-port state,
/// made once per publisher or subscriber — go to the heap as usual.
const POOLED_MAX: usize = 256;
/// Pool granularity and the largest alignment served from the pool.
const CLASS: usize = 16;
const CLASSES: usize = POOLED_MAX / CLASS;

thread_local! {
    /// Per size class, the first free block; a free block's first word points to the next.
    /// No destructor: usable until the thread's very end (blocks stay with the thread).
    static FREE: [Cell<*mut u8>; CLASSES] = const { [const { Cell::new(core::ptr::null_mut()) }; CLASSES] };
}

/// Size class of `layout`, `None` when it is not pooled.
fn class_of(layout: Layout) -> Option<usize> {
    (layout.size() <= POOLED_MAX && layout.align() <= CLASS).then(|| layout.size().max(1).div_ceil(CLASS) - 1)
}

fn take(layout: Layout) -> *mut u8 {
    let Some(class) = class_of(layout) else {
        // SAFETY: non-zero size (the block holds a count).
        return unsafe { std::alloc::alloc(layout) };
    };
    let reused = FREE.with(|free| {
        let head = free[class].get();
        if !head.is_null() {
            // SAFETY: a block on the free list holds the next pointer in its first word.
            free[class].set(unsafe { head.cast::<*mut u8>().read() });
        }
        head
    });
    if !reused.is_null() {
        return reused;
    }
    // SAFETY: the class's full size and alignment, non-zero.
    unsafe { std::alloc::alloc(Layout::from_size_align_unchecked((class + 1) * CLASS, CLASS)) }
}

/// # Safety
/// `block` came from [`take`] with the same `layout`, on this thread, and is not used again.
unsafe fn give_back(block: *mut u8, layout: Layout) {
    match class_of(layout) {
        None => unsafe { std::alloc::dealloc(block, layout) },
        Some(class) => FREE.with(|free| {
            // SAFETY: the block is at least 16 bytes, 16-aligned, and ours now.
            unsafe { block.cast::<*mut u8>().write(free[class].get()) };
            free[class].set(block);
        }),
    }
}

struct Counted<T> {
    count: Cell<usize>,
    value: T,
}

/// A single-threaded reference-counted box whose memory comes from the per-thread pool. Like
/// `Rc` it is neither `Send` nor `Sync`, so a block is always given back on the thread that took
/// it.
pub struct PooledRc<T: Send + Debug + Abandonable> {
    ptr: NonNull<Counted<T>>,
    _not_send: PhantomData<*const ()>,
}

impl<T: Send + Debug + Abandonable> PooledRc<T> {
    fn counted(&self) -> &Counted<T> {
        // SAFETY: alive while any handle is.
        unsafe { self.ptr.as_ref() }
    }

    fn make(value: T) -> Result<Self, ArcSyncPolicyCreationError> {
        let block = take(Layout::new::<Counted<T>>()).cast::<Counted<T>>();
        let ptr = NonNull::new(block).ok_or(ArcSyncPolicyCreationError::InsufficientResources)?;
        // SAFETY: a fresh block of the right size and alignment.
        unsafe { ptr.write(Counted { count: Cell::new(1), value }) };
        Ok(Self { ptr, _not_send: PhantomData })
    }

    fn share(&self) -> Self {
        let c = self.counted();
        c.count.set(c.count.get() + 1);
        Self { ptr: self.ptr, _not_send: PhantomData }
    }
}

impl<T: Send + Debug + Abandonable> Drop for PooledRc<T> {
    fn drop(&mut self) {
        let c = self.counted();
        let left = c.count.get() - 1;
        c.count.set(left);
        if left == 0 {
            // SAFETY: the last handle: drop the value, then return the block it came in.
            unsafe {
                core::ptr::drop_in_place(self.ptr.as_ptr());
                give_back(self.ptr.as_ptr().cast(), Layout::new::<Counted<T>>());
            }
        }
    }
}

impl<T: Send + Debug + Abandonable> Clone for PooledRc<T> {
    fn clone(&self) -> Self {
        self.share()
    }
}

impl<T: Send + Debug + Abandonable> Debug for PooledRc<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("PooledRc").field("value", &self.counted().value).finish()
    }
}

impl<T: Send + Debug + Abandonable> Abandonable for PooledRc<T> {
    // As iceoryx2's `SingleThreaded`: the only handle abandons its value (and leaks the block),
    // a shared one just lets go.
    unsafe fn abandon_in_place(this: NonNull<Self>) {
        // SAFETY: `this` points at a live handle; its `ptr` owns the block, so the value's
        // pointer is derived from it (not from a shared reference, which may not be written
        // through).
        let block = unsafe { (*this.as_ptr()).ptr };
        if unsafe { (*block.as_ptr()).count.get() } == 1 {
            // SAFETY: the only handle: the value is ours to abandon.
            let value = unsafe { NonNull::new_unchecked(&raw mut (*block.as_ptr()).value) };
            unsafe { T::abandon_in_place(value) };
        } else {
            unsafe { core::ptr::drop_in_place(this.as_ptr()) };
        }
    }
}

/// Access to the value, holding a share of it like `SingleThreaded`'s guard does.
pub struct PooledGuard<'parent, T: Send + Debug + Abandonable> {
    handle: PooledRc<T>,
    _lifetime: PhantomData<&'parent ()>,
}

impl<T: Send + Debug + Abandonable> Deref for PooledGuard<'_, T> {
    type Target = T;

    fn deref(&self) -> &T {
        &self.handle.counted().value
    }
}

impl<'parent, T: Send + Debug + Abandonable> LockGuard<'parent, T> for PooledGuard<'parent, T> {}

impl<T: Send + Debug + Abandonable> ArcSyncPolicy<T> for PooledRc<T> {
    type LockGuard<'parent>
        = PooledGuard<'parent, T>
    where
        Self: 'parent,
        T: 'parent;

    fn new(value: T) -> Result<Self, ArcSyncPolicyCreationError> {
        Self::make(value)
    }

    fn lock(&self) -> Self::LockGuard<'_> {
        PooledGuard { handle: self.share(), _lifetime: PhantomData }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::rc::Rc;

    #[derive(Debug)]
    struct Noted(Rc<Cell<u32>>);
    impl Drop for Noted {
        fn drop(&mut self) {
            self.0.set(self.0.get() + 1);
        }
    }
    impl Abandonable for Noted {
        unsafe fn abandon_in_place(_this: NonNull<Self>) {}
    }
    // SAFETY (test only): never sent anywhere.
    unsafe impl Send for Noted {}

    #[test]
    fn abandoning_a_shared_handle_lets_go_and_the_only_one_leaves_its_value() {
        let drops = Rc::new(Cell::new(0));
        let a = PooledRc::new(Noted(drops.clone())).unwrap();
        let mut b = core::mem::ManuallyDrop::new(a.clone());
        // SAFETY: b is a live handle and never used again.
        unsafe { PooledRc::abandon_in_place(NonNull::from(&mut *b)) };
        assert_eq!(a.counted().count.get(), 1, "the shared handle let go");
        let mut a = core::mem::ManuallyDrop::new(a);
        // SAFETY: as above; the value is abandoned (its block leaks by design).
        unsafe { PooledRc::abandon_in_place(NonNull::from(&mut *a)) };
        assert_eq!(drops.get(), 0, "abandoned, never dropped");
    }

    #[test]
    fn the_last_handle_drops_the_value_once_and_its_block_is_reused() {
        let drops = Rc::new(Cell::new(0));
        let a = PooledRc::new(Noted(drops.clone())).unwrap();
        let first = a.ptr.as_ptr() as usize;
        let b = a.clone();
        {
            let g = a.lock();
            assert_eq!(g.0.get(), 0);
        }
        drop(a);
        assert_eq!(drops.get(), 0, "a share is left");
        drop(b);
        assert_eq!(drops.get(), 1);
        // Same size class: the block just given back is the one taken next.
        let c = PooledRc::new(Noted(drops.clone())).unwrap();
        assert_eq!(c.ptr.as_ptr() as usize, first);
        drop(c);
        assert_eq!(drops.get(), 2);
    }

    #[test]
    fn a_plain_iceoryx2_ipc_subscriber_reads_what_the_variant_publishes() {
        use iceoryx2::prelude::*;
        let prefix = format!("tvariant{}_", std::process::id());
        let rt = crate::Runtime::new(&prefix, "variant").unwrap();
        let out = rt.publisher::<swarm_schemas::PointScan>("t/interop").unwrap();
        // Same resources, opened as iceoryx2's own `ipc::Service` (as a non-Rust-runtime plug-in would).
        let node = NodeBuilder::new().config(rt.config()).create::<ipc::Service>().unwrap();
        let service = node
            .service_builder(&"swarm/t/interop".try_into().unwrap())
            .publish_subscribe::<swarm_schemas::PointScan>()
            .open()
            .unwrap();
        let sub = service.subscriber_builder().create().unwrap();
        out.publish(|p| {
            p.header.sequence = 42;
            true
        })
        .unwrap();
        let got = sub.receive().unwrap().expect("a sample");
        assert_eq!(got.header.sequence, 42);
        drop((got, sub, service, node, out, rt));
        crate::cleanup_instance(&prefix).unwrap();
    }

    #[test]
    fn size_classes_cover_small_blocks_and_leave_large_or_overaligned_ones_to_the_heap() {
        assert_eq!(class_of(Layout::from_size_align(1, 1).unwrap()), Some(0));
        assert_eq!(class_of(Layout::from_size_align(48, 8).unwrap()), Some(2));
        assert_eq!(class_of(Layout::from_size_align(256, 16).unwrap()), Some(15));
        assert_eq!(class_of(Layout::from_size_align(257, 8).unwrap()), None);
        assert_eq!(class_of(Layout::from_size_align(64, 64).unwrap()), None);
    }
}
