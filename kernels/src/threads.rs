//! A small persistent worker pool: `threads - 1` workers spawned once, the caller is
//! the last worker. A parallel call publishes a borrowed task function, every thread
//! claims task indices from one atomic counter, and the caller returns when all have
//! finished. Nothing is allocated per call (rayon's injector queue and `scope` both
//! allocate on the hot path: 159 allocations per 10 000 `install` calls and one per
//! `spawn`, measured on this machine, see docs/ARCHITECTURE.md).
//!
//! Workers spin briefly after a job (the layers of one forward pass follow each other
//! within microseconds) and then park, so an idle runtime does not steal the core the
//! 1 kHz arm controller needs.

use std::cell::UnsafeCell;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering::*};
use std::sync::Arc;
use std::thread::{JoinHandle, Thread};
use std::time::{Duration, Instant};

type TaskFn<'a> = &'a (dyn Fn(usize) + Sync);

fn noop(_: usize) {}
static NOOP: fn(usize) = noop;

struct Job {
    // Lifetime erased: the caller of `run` keeps the closure alive until every worker
    // has reported done.
    f: *const (dyn Fn(usize) + Sync + 'static),
    n: usize,
}

struct Shared {
    job: UnsafeCell<Job>,
    epoch: AtomicU64,
    next: AtomicUsize,
    done: AtomicUsize,
    panicked: AtomicBool,
    shutdown: AtomicBool,
    sleeping: Vec<AtomicBool>,
    spin: Duration,
}

// SAFETY: `job` is written only by the caller of `run` while no worker reads it (all
// workers have finished the previous epoch), and published with a Release store of
// `epoch` that workers Acquire.
unsafe impl Sync for Shared {}
unsafe impl Send for Shared {}

pub struct ThreadPool {
    shared: Arc<Shared>,
    threads: Vec<Thread>,
    handles: Vec<JoinHandle<()>>,
    // `run` takes &self but must not be entered twice at once.
    busy: AtomicBool,
}

impl ThreadPool {
    /// A pool of `threads` threads in all (the caller counts as one). `threads` is
    /// clamped to at least 1.
    pub fn new(threads: usize) -> Self {
        Self::with_spin(threads, Duration::from_micros(200))
    }

    pub fn with_spin(threads: usize, spin: Duration) -> Self {
        let workers = threads.max(1) - 1;
        let shared = Arc::new(Shared {
            job: UnsafeCell::new(Job { f: &NOOP, n: 0 }),
            epoch: AtomicU64::new(0),
            next: AtomicUsize::new(0),
            done: AtomicUsize::new(0),
            panicked: AtomicBool::new(false),
            shutdown: AtomicBool::new(false),
            sleeping: (0..workers).map(|_| AtomicBool::new(false)).collect(),
            spin,
        });
        let mut handles = Vec::with_capacity(workers);
        for i in 0..workers {
            let s = shared.clone();
            let h = std::thread::Builder::new()
                .name(format!("imagemanip-worker-{i}"))
                .spawn(move || worker(s, i))
                .expect("failed to spawn kernel worker thread");
            handles.push(h);
        }
        let threads = handles.iter().map(|h| h.thread().clone()).collect();
        Self { shared, threads, handles, busy: AtomicBool::new(false) }
    }

    /// Threads in all, the caller included.
    pub fn threads(&self) -> usize {
        self.handles.len() + 1
    }

    /// Run `f(i)` for every `i` in `0..n`, spread over the pool; returns when all are done.
    pub fn run(&self, n: usize, f: TaskFn<'_>) {
        if n == 0 {
            return;
        }
        if self.handles.is_empty() || n == 1 || self.busy.swap(true, Acquire) {
            // Single thread, a single task, or a nested call from inside a task.
            (0..n).for_each(f);
            return;
        }
        let s = &*self.shared;
        // SAFETY: all workers finished the previous epoch (we waited for them), so
        // nobody reads `job` now. The 'static is a lie we make true by waiting below.
        unsafe {
            let f: *const (dyn Fn(usize) + Sync + '_) = f;
            *s.job.get() = Job {
                f: std::mem::transmute::<*const (dyn Fn(usize) + Sync + '_), *const (dyn Fn(usize) + Sync + 'static)>(
                    f,
                ),
                n,
            };
        }
        s.next.store(0, Relaxed);
        s.done.store(0, Relaxed);
        s.epoch.fetch_add(1, SeqCst);
        for (i, t) in self.threads.iter().enumerate() {
            if s.sleeping[i].load(SeqCst) {
                t.unpark();
            }
        }
        let r = catch_unwind(AssertUnwindSafe(|| claim(s, f, n)));
        let workers = self.handles.len();
        let mut spins = 0u32;
        while s.done.load(Acquire) < workers {
            spins += 1;
            if spins < 1 << 16 {
                std::hint::spin_loop();
            } else {
                std::thread::yield_now();
            }
        }
        self.busy.store(false, Release);
        if let Err(e) = r {
            std::panic::resume_unwind(e);
        }
        if s.panicked.swap(false, AcqRel) {
            panic!("a kernel task panicked on a worker thread");
        }
    }
}

fn claim(s: &Shared, f: TaskFn<'_>, n: usize) {
    loop {
        let i = s.next.fetch_add(1, Relaxed);
        if i >= n {
            return;
        }
        f(i);
    }
}

fn worker(s: Arc<Shared>, me: usize) {
    let mut seen = 0u64;
    loop {
        // Wait for a new epoch: spin, then park.
        let start = Instant::now();
        let mut k = 0u32;
        loop {
            let e = s.epoch.load(Acquire);
            if e != seen {
                seen = e;
                break;
            }
            if s.shutdown.load(Acquire) {
                return;
            }
            k = k.wrapping_add(1);
            if k.is_multiple_of(64) && start.elapsed() > s.spin {
                s.sleeping[me].store(true, SeqCst);
                if s.epoch.load(SeqCst) == seen && !s.shutdown.load(SeqCst) {
                    std::thread::park();
                }
                s.sleeping[me].store(false, SeqCst);
            } else {
                std::hint::spin_loop();
            }
        }
        // SAFETY: published before the epoch we acquired; valid until we report done.
        let (f, n) = unsafe {
            let j = &*s.job.get();
            (&*j.f, j.n)
        };
        if catch_unwind(AssertUnwindSafe(|| claim(&s, f, n))).is_err() {
            s.panicked.store(true, Release);
        }
        s.done.fetch_add(1, Release);
    }
}

impl Drop for ThreadPool {
    fn drop(&mut self) {
        self.shared.shutdown.store(true, SeqCst);
        for t in &self.threads {
            t.unpark();
        }
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}

impl std::fmt::Debug for ThreadPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "ThreadPool({} threads)", self.threads())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_task_runs_exactly_once() {
        for threads in 1..=3 {
            let pool = ThreadPool::new(threads);
            for n in [0, 1, 2, 7, 1000] {
                let hits: Vec<AtomicUsize> = (0..n).map(|_| AtomicUsize::new(0)).collect();
                pool.run(n, &|i| {
                    hits[i].fetch_add(1, Relaxed);
                });
                assert!(hits.iter().all(|h| h.load(Relaxed) == 1), "threads {threads} n {n}");
            }
        }
    }

    #[test]
    fn parked_workers_wake_up() {
        let pool = ThreadPool::with_spin(2, Duration::from_micros(1));
        for _ in 0..20 {
            std::thread::sleep(Duration::from_millis(2));
            let sum = AtomicUsize::new(0);
            pool.run(64, &|i| {
                sum.fetch_add(i, Relaxed);
            });
            assert_eq!(sum.load(Relaxed), 64 * 63 / 2);
        }
    }

    #[test]
    fn a_panicking_task_is_reported_and_the_pool_survives() {
        let pool = ThreadPool::new(2);
        let r = catch_unwind(AssertUnwindSafe(|| pool.run(100, &|i| assert!(i != 57))));
        assert!(r.is_err());
        let count = AtomicUsize::new(0);
        pool.run(10, &|_| {
            count.fetch_add(1, Relaxed);
        });
        assert_eq!(count.load(Relaxed), 10);
    }
}
