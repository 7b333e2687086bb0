//! A team of threads that run each layer's work together, every step split across them.
//!
//! One forward pass of a single image is about a hundred short parallel steps (a gemm, a
//! transform, a pool), 50–500 µs each. A rayon scope costs 13 µs on these machines when its
//! worker is awake and up to 100 µs when it has gone to sleep between two steps; this team's
//! workers instead wait on a counter for a while after each step (`SPIN`), spinning and then
//! yielding their core between looks, so that the next step starts within a microsecond or so,
//! and only then sleep on a condition variable. The caller waits for the workers to finish a step
//! the same way, short of sleeping.
//!
//! `run(threads, f)` calls `f(0) .. f(threads − 1)` once each, `f(0)` on the caller's thread,
//! and returns when all have returned. If the team is busy (another caller, or a call from
//! inside a step) the calls run one after another on the caller's thread instead: the result
//! is the same, since every step's parts are independent. `run_parts(threads, parts, f)` runs
//! `parts` pieces of a step on the members as each comes free, which is how the network's steps
//! use the team.

use std::cell::UnsafeCell;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// How long an idle worker waits for the next step before it sleeps.
const SPIN: Duration = Duration::from_micros(200);

/// How many times a waiting thread looks before it starts yielding its core between looks (a
/// microsecond or so of spinning): a machine with more runnable threads than cores then runs the
/// thread being waited for instead of the one waiting.
const SPINS: u32 = 256;

/// One step's work as the workers see it: a pointer to the caller's closure, valid until every
/// worker has reported back.
#[derive(Clone, Copy)]
struct Step(*const (dyn Fn(usize) + Sync));
// SAFETY: the closure is `Sync`, and the caller keeps it alive while workers use it.
unsafe impl Send for Step {}

struct Shared {
    /// Bumped by the caller for every step.
    epoch: AtomicUsize,
    /// The current step (written by the caller before it bumps `epoch`).
    step: UnsafeCell<Option<Step>>,
    /// Workers that have finished the current step.
    done: AtomicUsize,
    /// Workers waiting on `wake`.
    sleepers: AtomicUsize,
    lock: Mutex<()>,
    wake: Condvar,
    /// Whether a step panicked on a worker.
    panicked: AtomicBool,
}

// SAFETY: `step` is written only by the one caller holding `Team::busy`, before it publishes
// the step with a release increment of `epoch`, and read by workers only after an acquire load
// sees that increment; it is not written again until all of them have reported in `done`.
unsafe impl Sync for Shared {}

/// The workers (threads − 1 of them; the caller is the first member).
pub(crate) struct Team {
    shared: Arc<Shared>,
    workers: usize,
    busy: Mutex<()>,
}

impl Team {
    fn new(workers: usize) -> Self {
        let shared = Arc::new(Shared {
            epoch: AtomicUsize::new(0),
            step: UnsafeCell::new(None),
            done: AtomicUsize::new(0),
            sleepers: AtomicUsize::new(0),
            lock: Mutex::new(()),
            wake: Condvar::new(),
            panicked: AtomicBool::new(false),
        });
        for index in 1..=workers {
            let shared = Arc::clone(&shared);
            std::thread::Builder::new()
                .name(format!("topomap-team-{index}"))
                .spawn(move || worker(&shared, index))
                .expect("spawning a worker thread");
        }
        Self {
            shared,
            workers,
            busy: Mutex::new(()),
        }
    }
}

fn worker(shared: &Shared, index: usize) {
    let mut seen = 0;
    loop {
        // Wait for the next step: spin first, then sleep.
        let start = Instant::now();
        let mut spins = 0u32;
        while shared.epoch.load(Ordering::Acquire) == seen {
            spins = spins.saturating_add(1);
            if spins < SPINS {
                std::hint::spin_loop();
            } else if start.elapsed() < SPIN {
                std::thread::yield_now();
            } else {
                let mut guard = shared.lock.lock().unwrap_or_else(|e| e.into_inner());
                shared.sleepers.fetch_add(1, Ordering::SeqCst);
                while shared.epoch.load(Ordering::SeqCst) == seen {
                    guard = shared.wake.wait(guard).unwrap_or_else(|e| e.into_inner());
                }
                shared.sleepers.fetch_sub(1, Ordering::SeqCst);
            }
        }
        seen = shared.epoch.load(Ordering::Acquire);
        // SAFETY: the acquire load above saw the caller publish this step (see `Shared`).
        let step = unsafe { *shared.step.get() }.expect("a published step");
        // SAFETY: the caller keeps the closure alive until this worker bumps `done`.
        let f = unsafe { &*step.0 };
        if std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(index))).is_err() {
            shared.panicked.store(true, Ordering::Relaxed);
        }
        shared.done.fetch_add(1, Ordering::Release);
    }
}

/// Returns once `ready()` holds: spinning [`SPINS`] times, then giving the core away between looks.
/// On a machine with more runnable threads than cores (a robot's other processes, or extractors
/// side by side), the worker being waited for may be the one off its core; spinning on would keep
/// it off for the rest of the caller's time slice, every step.
fn wait_for(ready: impl Fn() -> bool) {
    let mut spins = 0u32;
    while !ready() {
        spins = spins.saturating_add(1);
        if spins < SPINS {
            std::hint::spin_loop();
        } else {
            std::thread::yield_now();
        }
    }
}

/// The team for `threads` threads (the caller and at least `threads - 1` workers; those beyond idle through
/// the step), started on first use: the smallest team of at least that size, else a new one of exactly it, so
/// that extractors of different thread counts each get theirs. Steps ask with their extractor's thread count
/// ([`run_parts`]), which keeps the teams to one per count.
fn team(threads: usize) -> &'static Team {
    static TEAMS: Mutex<Vec<&'static Team>> = Mutex::new(Vec::new());
    let mut teams = TEAMS
        .lock()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    let fitting = teams
        .iter()
        .filter(|t| t.workers + 1 >= threads)
        .min_by_key(|t| t.workers);
    match fitting {
        Some(team) => team,
        None => {
            let team: &'static Team = Box::leak(Box::new(Team::new(threads - 1)));
            teams.push(team);
            team
        }
    }
}

/// Calls `f(i)` for every `i` in `0..threads` and returns when all calls have: on the team's
/// threads when it is free, else one after another on this thread.
pub(crate) fn run(threads: usize, f: impl Fn(usize) + Sync) {
    let serial = |f: &dyn Fn(usize)| (0..threads).for_each(f);
    if threads <= 1 {
        return serial(&f);
    }
    let team = team(threads);
    let Ok(_busy) = team.busy.try_lock() else {
        return serial(&f);
    };
    let shared = &*team.shared;
    // Workers with an index ≥ threads take part in the step but do nothing.
    let f = |i: usize| {
        if i < threads {
            f(i)
        }
    };
    let step: &(dyn Fn(usize) + Sync) = &f;
    // SAFETY: erasing the lifetime is sound because this function does not return (nor unwind,
    // see below) before every worker has finished with the step.
    let step = Step(unsafe {
        std::mem::transmute::<&(dyn Fn(usize) + Sync), *const (dyn Fn(usize) + Sync)>(step)
    });
    shared.done.store(0, Ordering::Relaxed);
    // SAFETY: we hold `busy`, and no worker reads `step` until the epoch moves (see `Shared`).
    unsafe { *shared.step.get() = Some(step) };
    shared.epoch.fetch_add(1, Ordering::SeqCst);
    if shared.sleepers.load(Ordering::SeqCst) > 0 {
        let _guard = shared.lock.lock().unwrap_or_else(|e| e.into_inner());
        shared.wake.notify_all();
    }
    let mine = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| f(0)));
    wait_for(|| shared.done.load(Ordering::Acquire) >= team.workers);
    if mine.is_err() || shared.panicked.swap(false, Ordering::Relaxed) {
        panic!("a step of the fast GoogLeNet path panicked");
    }
}

/// Calls `f(member, part)` for every `part` in `0..parts`, the team's `threads` members taking
/// the next part as each finishes one, and returns when all parts have run. A member slowed by
/// its neighbours on a shared machine then takes fewer parts, where an even split would make
/// every step wait for it. `member < threads` tells a part whose scratch space it may use.
pub(crate) fn run_parts(threads: usize, parts: usize, f: impl Fn(usize, usize) + Sync) {
    let next = AtomicUsize::new(0);
    // The whole team even when there are fewer parts than members (those without a part return at once): a
    // team is chosen by the extractor's thread count, never by a step's size.
    let members = if parts <= 1 { 1 } else { threads };
    run(members, |member| loop {
        let part = next.fetch_add(1, Ordering::Relaxed);
        if part >= parts {
            break;
        }
        f(member, part);
    });
}

/// A step's work cut into parts that may run in any order, on any member of the team, at once;
/// independent works run as one step with [`run_together`].
pub(crate) trait Parts: Sync {
    /// How many parts.
    fn count(&self) -> usize;
    /// Runs part `part` (below [`Parts::count`]) on member `member` (below the threads).
    fn run(&self, member: usize, part: usize);

    /// Runs this work as a step by itself (on the caller alone if it has one part).
    fn run_alone(&self, threads: usize) {
        match self.count() {
            0 => {}
            1 => self.run(0, 0),
            parts => run_parts(threads, parts, |member, part| self.run(member, part)),
        }
    }
}

/// A work of `.0` parts that `.1(member, part)` runs.
pub(crate) struct Work<F>(pub(crate) usize, pub(crate) F);

impl<F: Fn(usize, usize) + Sync> Parts for Work<F> {
    fn count(&self) -> usize {
        self.0
    }

    fn run(&self, member: usize, part: usize) {
        (self.1)(member, part)
    }
}

/// Runs the parts of every one of `works` as one step, the members taking the next part as each
/// finishes one, in the order of `works` (so a work with big parts goes first, and small ones
/// fill in where the big ones leave a member waiting).
pub(crate) fn run_together(threads: usize, works: &[&dyn Parts]) {
    let counts: Vec<usize> = works.iter().map(|w| w.count()).collect();
    run_parts(threads, counts.iter().sum(), |member, mut part| {
        for (work, &count) in works.iter().zip(&counts) {
            if part < count {
                return work.run(member, part);
            }
            part -= count;
        }
    });
}

/// How many parts to cut a step of `units` independent pieces of work into for `threads`
/// threads: a few per thread, so that the parts balance out between threads running at
/// different speeds, and none smaller than one unit.
pub(crate) fn parts_for(units: usize, threads: usize) -> usize {
    /// Parts per thread.
    const PER_THREAD: usize = 4;
    units.min(threads * PER_THREAD).max(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_part_runs_once_per_step_and_nested_steps_run_serially() {
        let hits: Vec<AtomicUsize> = (0..4).map(|_| AtomicUsize::new(0)).collect();
        for _ in 0..1000 {
            run(2, |i| {
                hits[i].fetch_add(1, Ordering::Relaxed);
                // A step inside a step finds the team busy and runs on this thread.
                run(2, |j| {
                    hits[2 + j].fetch_add(1, Ordering::Relaxed);
                });
            });
        }
        let counts: Vec<usize> = hits.iter().map(|h| h.load(Ordering::Relaxed)).collect();
        assert_eq!(counts, [1000, 1000, 2000, 2000]);
    }

    #[test]
    fn every_part_runs_once_on_a_member_below_the_thread_count() {
        for (threads, parts) in [(1, 5), (2, 1), (2, 9), (3, 64)] {
            let hits: Vec<AtomicUsize> = (0..parts).map(|_| AtomicUsize::new(0)).collect();
            run_parts(threads, parts, |member, part| {
                assert!(member < threads, "member {member} of {threads}");
                hits[part].fetch_add(1, Ordering::Relaxed);
            });
            assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) == 1));
        }
        assert_eq!(parts_for(3, 2), 3);
        assert_eq!(parts_for(100, 2), 8);
        assert_eq!(parts_for(0, 2), 1);
    }

    #[test]
    fn works_side_by_side_run_each_of_their_parts_once() {
        let hits: Vec<AtomicUsize> = (0..10).map(|_| AtomicUsize::new(0)).collect();
        // Parts 0..3 of the first work are hits 0..3, the empty second has none, the third's
        // 0..7 are hits 3..10.
        let first = Work(3, |_: usize, part: usize| {
            hits[part].fetch_add(1, Ordering::Relaxed);
        });
        let none = Work(0, |_: usize, _: usize| panic!("a part of an empty work"));
        let third = Work(7, |member: usize, part: usize| {
            assert!(member < 2);
            hits[3 + part].fetch_add(1, Ordering::Relaxed);
        });
        for threads in [1, 2] {
            run_together(threads, &[&first, &none, &third]);
        }
        assert!(hits.iter().all(|h| h.load(Ordering::Relaxed) == 2));
    }
}
