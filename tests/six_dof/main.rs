//! Issue 23, six degrees of freedom: one test binary for the area (`cargo test --test
//! six_dof`). Each file drives its part through the library's public interface, with
//! expectations from closed forms, published figures or independent computations.

mod arm;
mod imu;
mod iso;
mod lab;
mod live;
mod nav;
mod rt_alloc;

/// Counts the heap operations of the threads that ask ([`rt_alloc::watching`]), for
/// the real-time loop's invariant: it never allocates after start.
struct Counting;

thread_local! {
    static WATCH: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}
static HEAP_OPS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);

fn count() {
    if WATCH.try_with(|w| w.get()).unwrap_or(false) {
        HEAP_OPS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    }
}

// SAFETY: forwards every call to the system allocator unchanged.
unsafe impl std::alloc::GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: std::alloc::Layout) -> *mut u8 {
        count();
        unsafe { std::alloc::System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: std::alloc::Layout) {
        count();
        unsafe { std::alloc::System.dealloc(p, l) }
    }
    unsafe fn alloc_zeroed(&self, l: std::alloc::Layout) -> *mut u8 {
        count();
        unsafe { std::alloc::System.alloc_zeroed(l) }
    }
    unsafe fn realloc(&self, p: *mut u8, l: std::alloc::Layout, n: usize) -> *mut u8 {
        count();
        unsafe { std::alloc::System.realloc(p, l, n) }
    }
}

#[global_allocator]
static ALLOC: Counting = Counting;
