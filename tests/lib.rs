//! Test support shared by the workspace's tests and benchmarks. The workspace
//! integration tests themselves live in `tests/tests/`.

pub mod alloc_count {
    //! A counting global allocator: a binary declares
    //! `#[global_allocator] static A: CountingAlloc = CountingAlloc;` and counts the
    //! allocations and frees made, on any thread, while counting is on.

    use std::alloc::{GlobalAlloc, Layout, System};
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering::SeqCst};

    static ON: AtomicBool = AtomicBool::new(false);
    static COUNT: AtomicUsize = AtomicUsize::new(0);

    pub struct CountingAlloc;

    unsafe impl GlobalAlloc for CountingAlloc {
        unsafe fn alloc(&self, l: Layout) -> *mut u8 {
            if ON.load(SeqCst) {
                COUNT.fetch_add(1, SeqCst);
            }
            unsafe { System.alloc(l) }
        }
        unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
            if ON.load(SeqCst) {
                COUNT.fetch_add(1, SeqCst);
            }
            unsafe { System.dealloc(p, l) }
        }
        unsafe fn realloc(&self, p: *mut u8, l: Layout, n: usize) -> *mut u8 {
            if ON.load(SeqCst) {
                COUNT.fetch_add(1, SeqCst);
            }
            unsafe { System.realloc(p, l, n) }
        }
    }

    pub fn start() {
        ON.store(true, SeqCst);
    }
    pub fn stop() {
        ON.store(false, SeqCst);
    }
    /// Allocations plus frees counted so far.
    pub fn count() -> usize {
        COUNT.load(SeqCst)
    }
}
