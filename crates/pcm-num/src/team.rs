//! A fork-join team of threads for short parallel regions that follow each other closely.
//!
//! LSTM training meets its threads about ten times per mini-batch of ≈ 3 ms (once per time
//! step forward and backward, and for Adam). A region on rayon's pool, entered from a thread
//! outside it, costs ≈ 24 µs on the 2-vCPU VM of BENCHMARKS.md (the caller injects the job,
//! wakes a sleeping worker and sleeps on a latch itself): ≈ 8 % of the batch. A [`Team`] keeps
//! its helper threads spinning between regions, and the caller runs part 0 itself, so entering
//! a region is a store and leaving it a load. A waiting member yields its CPU after 20 µs (so
//! more members than cores still make progress), and a helper that sees no region for
//! [`SPIN_BEFORE_PARK`] parks, so an idle team costs nothing (validation, the next epoch).
//!
//! Which thread runs which index is fixed: index q of a region runs on member q mod n (the
//! caller is member 0). Results therefore never depend on scheduling.

use std::any::Any;
use std::panic::{catch_unwind, resume_unwind, AssertUnwindSafe};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::{self, JoinHandle, Thread};
use std::time::{Duration, Instant};

/// How long a helper waits for the next region before it parks.
pub const SPIN_BEFORE_PARK: Duration = Duration::from_micros(300);

/// How long a waiting member only spins; after that it also yields its CPU at every check, so
/// that on an oversubscribed machine the member it waits for gets to run.
const SPIN_BEFORE_YIELD: Duration = Duration::from_micros(20);

/// Busy-waiting with a back-off: `pause` at first, then `pause` and `sched_yield`.
struct Backoff {
    start: Instant,
    spins: u32,
}

impl Backoff {
    fn new() -> Self {
        Self {
            start: Instant::now(),
            spins: 0,
        }
    }

    /// One step of waiting; every 64th step also reads the clock and returns the time waited.
    fn snooze(&mut self) -> Option<Duration> {
        self.spins = self.spins.wrapping_add(1);
        if !self.spins.is_multiple_of(64) {
            std::hint::spin_loop();
            return None;
        }
        let waited = self.start.elapsed();
        if waited >= SPIN_BEFORE_YIELD {
            thread::yield_now();
        } else {
            std::hint::spin_loop();
        }
        Some(waited)
    }
}

/// The region being run: the caller's closure with its lifetime erased (see [`Team::run`]).
#[derive(Clone, Copy)]
struct Job(*const (dyn Fn(usize) + Sync));

// SAFETY: the pointee is `Sync` and outlives every use: `Team::run` publishes it before a region
// and returns only after every helper has finished with it.
unsafe impl Send for Job {}

struct Shared {
    /// Number of regions published so far; a helper runs a region when it sees this change.
    epoch: AtomicU64,
    /// Helpers that have finished the current region.
    done: AtomicUsize,
    /// The current region's closure (`None` between regions).
    job: Mutex<Option<Job>>,
    /// The first panic of a helper in the current region, re-raised on the caller.
    panic: Mutex<Option<Box<dyn Any + Send>>>,
    /// Per helper: it is parked or about to park, and must be unparked for the next region.
    parked: Vec<AtomicBool>,
    /// Set once, when the team is dropped.
    stop: AtomicBool,
}

/// A team of `n` threads: the caller (member 0) and `n − 1` helper threads that live as long as
/// the team. [`Team::run`] runs one region; regions run one after the other.
pub struct Team {
    shared: Arc<Shared>,
    helpers: Vec<(Thread, JoinHandle<()>)>,
}

/// A clone is a new team of as many threads (threads are not shared).
impl Clone for Team {
    fn clone(&self) -> Self {
        Self::new(self.threads())
    }
}

impl std::fmt::Debug for Team {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Team")
            .field("threads", &self.threads())
            .finish()
    }
}

impl Team {
    /// A team of `threads` members (at least one; one means every region runs on the caller).
    ///
    /// # Panics
    /// If the operating system cannot start a thread.
    pub fn new(threads: usize) -> Self {
        let n = threads.max(1);
        let shared = Arc::new(Shared {
            epoch: AtomicU64::new(0),
            done: AtomicUsize::new(0),
            job: Mutex::new(None),
            panic: Mutex::new(None),
            parked: (1..n).map(|_| AtomicBool::new(false)).collect(),
            stop: AtomicBool::new(false),
        });
        let helpers = (1..n)
            .map(|member| {
                let s = Arc::clone(&shared);
                let h = thread::Builder::new()
                    .name(format!("pcm-team-{member}"))
                    .spawn(move || helper(&s, member))
                    .expect("pcm_num::Team: could not start a helper thread");
                (h.thread().clone(), h)
            })
            .collect();
        Self { shared, helpers }
    }

    /// Number of members n (the caller included).
    pub fn threads(&self) -> usize {
        self.helpers.len() + 1
    }

    /// Runs `f(q)` for every member q = 0 … n − 1 at once, `f(0)` on the calling thread, and
    /// returns when all have returned. A panic in any `f(q)` is re-raised here, after every
    /// member has finished.
    ///
    /// It takes `&mut self`: one region at a time, from one caller.
    pub fn run(&mut self, f: impl Fn(usize) + Sync) {
        if self.helpers.is_empty() {
            f(0);
            return;
        }
        let s = &*self.shared;
        let local: &(dyn Fn(usize) + Sync) = &f;
        // SAFETY: only the lifetime is erased. The helpers call the closure between the epoch
        // change below and their `done` increment, and this function waits for all of those
        // increments before it returns or unwinds, so the closure outlives every call.
        let job = Job(unsafe {
            std::mem::transmute::<*const (dyn Fn(usize) + Sync + '_), *const (dyn Fn(usize) + Sync)>(
                local,
            )
        });
        s.done.store(0, Ordering::Relaxed);
        *lock(&s.job) = Some(job);
        s.epoch.fetch_add(1, Ordering::SeqCst);
        for (i, (th, _)) in self.helpers.iter().enumerate() {
            if s.parked[i].swap(false, Ordering::SeqCst) {
                th.unpark();
            }
        }
        let mine = catch_unwind(AssertUnwindSafe(|| f(0)));
        let want = self.helpers.len();
        let mut wait = Backoff::new();
        while s.done.load(Ordering::Acquire) < want {
            wait.snooze();
        }
        *lock(&s.job) = None;
        if let Err(p) = mine {
            resume_unwind(p);
        }
        if let Some(p) = lock(&s.panic).take() {
            resume_unwind(p);
        }
    }

    /// Runs `f(i, &mut items[i])` for every item, item i on member i mod n: the items are
    /// handed out once each, so every call has its own `&mut`.
    pub fn for_each_mut<I: Send>(&mut self, items: &mut [I], f: impl Fn(usize, &mut I) + Sync) {
        let n = self.threads();
        let len = items.len();
        let base = SendPtr(items.as_mut_ptr());
        self.run(|q| {
            let base = &base;
            let mut i = q;
            while i < len {
                // SAFETY: i < len, and member q visits only the indices ≡ q (mod n), each once,
                // so no two calls alias; `items` is borrowed mutably for the whole region.
                let item = unsafe { &mut *base.0.add(i) };
                f(i, item);
                i += n;
            }
        });
    }
}

/// A raw pointer that may cross threads (the disjoint hand-out of [`Team::for_each_mut`]).
struct SendPtr<I>(*mut I);

// SAFETY: used only by `Team::for_each_mut`, which gives each element to exactly one member
// (`I: Send`).
unsafe impl<I: Send> Sync for SendPtr<I> {}

impl Drop for Team {
    fn drop(&mut self) {
        let s = &*self.shared;
        s.stop.store(true, Ordering::SeqCst);
        s.epoch.fetch_add(1, Ordering::SeqCst);
        for (th, _) in &self.helpers {
            th.unpark();
        }
        for (_, h) in self.helpers.drain(..) {
            // A helper never panics itself (the regions' panics are caught).
            let _ = h.join();
        }
    }
}

/// A mutex that shrugs off poisoning: its data (a pointer, a panic payload) stays valid.
fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// Helper `member`'s loop: wait for a region (spinning, then parked), run its index, report.
fn helper(s: &Shared, member: usize) {
    let parked = &s.parked[member - 1];
    let mut seen = 0u64;
    loop {
        let mut wait = Backoff::new();
        let epoch = loop {
            let e = s.epoch.load(Ordering::Acquire);
            if e != seen {
                break e;
            }
            if wait.snooze().is_none_or(|w| w < SPIN_BEFORE_PARK) {
                continue;
            }
            // Park; the caller clears `parked` and unparks when it publishes a region. The
            // epoch is checked again after announcing, so a region published in between is
            // not missed; a spurious wake-up just loops.
            parked.store(true, Ordering::SeqCst);
            if s.epoch.load(Ordering::SeqCst) == seen {
                thread::park_timeout(Duration::from_millis(50));
            }
            parked.store(false, Ordering::SeqCst);
            wait = Backoff::new();
        };
        seen = epoch;
        if s.stop.load(Ordering::SeqCst) {
            return;
        }
        let job = *lock(&s.job);
        if let Some(Job(f)) = job {
            // SAFETY: `Team::run` keeps the closure alive until this member's `done` increment.
            let f = unsafe { &*f };
            if let Err(p) = catch_unwind(AssertUnwindSafe(|| f(member))) {
                lock(&s.panic).get_or_insert(p);
            }
        }
        s.done.fetch_add(1, Ordering::Release);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_member_runs_its_index_once_per_region() {
        for n in [1, 2, 3, 5] {
            let mut team = Team::new(n);
            assert_eq!(team.threads(), n);
            for round in 0..200 {
                let hits: Vec<AtomicUsize> = (0..n).map(|_| AtomicUsize::new(0)).collect();
                team.run(|q| {
                    hits[q].fetch_add(round + 1, Ordering::Relaxed);
                });
                for (q, h) in hits.iter().enumerate() {
                    assert_eq!(h.load(Ordering::Relaxed), round + 1, "n {n} member {q}");
                }
            }
        }
    }

    #[test]
    fn for_each_mut_hands_every_item_to_one_member() {
        let mut team = Team::new(3);
        for len in [0, 1, 2, 3, 7, 64] {
            let mut items: Vec<(usize, Option<thread::ThreadId>)> = vec![(0, None); len];
            team.for_each_mut(&mut items, |i, it| {
                it.0 += i + 1;
                it.1 = Some(thread::current().id());
            });
            for (i, it) in items.iter().enumerate() {
                assert_eq!(it.0, i + 1, "len {len} item {i}");
                // Items i and i + 3 run on the same member.
                if i >= 3 {
                    assert_eq!(it.1, items[i - 3].1);
                }
            }
            if len >= 3 {
                assert_ne!(items[0].1, items[1].1);
                assert_eq!(items[0].1, Some(thread::current().id()));
            }
        }
    }

    #[test]
    fn a_parked_team_wakes_up_and_a_panic_reaches_the_caller() {
        let mut team = Team::new(2);
        let count = AtomicUsize::new(0);
        team.run(|_| {
            count.fetch_add(1, Ordering::Relaxed);
        });
        // The idle helper parks (after SPIN_BEFORE_PARK), and the next region wakes it.
        let t = Instant::now();
        while !team.shared.parked[0].load(Ordering::SeqCst) {
            assert!(
                t.elapsed() < Duration::from_secs(10),
                "the idle helper never parked"
            );
            thread::sleep(SPIN_BEFORE_PARK);
        }
        team.run(|_| {
            count.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(count.load(Ordering::Relaxed), 4);
        for bad in [0usize, 1] {
            let r = catch_unwind(AssertUnwindSafe(|| {
                team.run(|q| {
                    if q == bad {
                        panic!("member {q} fails");
                    }
                })
            }));
            let msg = r.expect_err("the panic is re-raised");
            let text = msg.downcast_ref::<String>().cloned().unwrap_or_default();
            assert_eq!(text, format!("member {bad} fails"));
        }
        // The team still works after a panic.
        team.run(|_| {
            count.fetch_add(1, Ordering::Relaxed);
        });
        assert_eq!(count.load(Ordering::Relaxed), 6);
    }
}
