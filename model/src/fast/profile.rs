//! Where a forward pass spends its time: a clock the pass reads after each stage when asked to
//! ([`FastGoogLeNet::profile`](super::FastGoogLeNet::profile)), and leaves alone otherwise.

use std::time::{Duration, Instant};

/// The wall time of one stage of a forward pass, summed over the images that ran it. Where each
/// of the team's threads ran images of its own (the layers up to inception 3b at a batch of a
/// few images per thread), a stage's time on a thread counts divided by the threads.
#[derive(Debug, Clone, PartialEq)]
pub struct StageTime {
    /// The layer: `conv1`, `pool1`, … `inception5b`, `avgpool`, as torchvision names them.
    pub layer: &'static str,
    /// The part of the layer: `conv`, `pool`, or within an inception block on one thread
    /// `reduce` (its three merged 1×1 convs), `branch2`, `branch3` (the 3×3 convs), `pool4` and
    /// `branch4`; on several, the steps that run them side by side: `reduce+pool4`,
    /// `branch2+3 in` (the 3×3 convs' input transforms or patches), `branch2+3+4` (their
    /// products, and branch4's conv) and `branch2+3 out` (their output transforms).
    pub part: &'static str,
    /// Seconds.
    pub seconds: f64,
}

/// Laps of a forward pass: `lap` closes the stage that ran since the previous one.
#[derive(Debug)]
pub(crate) struct Clock {
    /// Since when the running stage has run; `None` when the clock is off.
    since: Option<Instant>,
    stages: Vec<(&'static str, &'static str, Duration)>,
}

impl Clock {
    /// A clock that records nothing.
    pub(crate) fn off() -> Self {
        Self {
            since: None,
            stages: Vec::new(),
        }
    }

    pub(crate) fn on() -> Self {
        Self {
            since: Some(Instant::now()),
            stages: Vec::new(),
        }
    }

    /// Ends the stage `(layer, part)` now and starts the next one.
    #[inline]
    pub(crate) fn lap(&mut self, layer: &'static str, part: &'static str) {
        if let Some(since) = self.since {
            let now = Instant::now();
            self.stages.push((layer, part, now - since));
            self.since = Some(now);
        }
    }

    /// A clock for stages that run on another thread: on if this one is.
    pub(crate) fn another(&self) -> Self {
        match self.since {
            Some(_) => Self::on(),
            None => Self::off(),
        }
    }

    /// Adds the laps of `other`, one of `threads` clocks whose threads ran side by side, each
    /// divided by `threads`: their share of this clock's wall time, if they kept pace.
    pub(crate) fn absorb(&mut self, other: Clock, threads: usize) {
        let threads = u32::try_from(threads).unwrap_or(u32::MAX).max(1);
        self.stages.extend(
            other
                .stages
                .into_iter()
                .map(|(layer, part, time)| (layer, part, time / threads)),
        );
    }

    /// Restarts the running stage, leaving out the time since the last lap.
    pub(crate) fn restart(&mut self) {
        if self.since.is_some() {
            self.since = Some(Instant::now());
        }
    }

    /// The stages in the order they first ran, each stage's laps summed.
    pub(crate) fn stages(&self) -> Vec<StageTime> {
        let mut out: Vec<StageTime> = Vec::new();
        for &(layer, part, time) in &self.stages {
            let seconds = time.as_secs_f64();
            match out.iter_mut().find(|s| s.layer == layer && s.part == part) {
                Some(s) => s.seconds += seconds,
                None => out.push(StageTime {
                    layer,
                    part,
                    seconds,
                }),
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn laps_of_a_stage_add_up_and_an_off_clock_records_nothing() {
        let mut off = Clock::off();
        off.lap("conv1", "conv");
        assert!(off.stages().is_empty());

        let mut clock = Clock::on();
        let ms = Duration::from_millis(1);
        clock.stages = vec![
            ("conv1", "conv", ms),
            ("pool1", "pool", 2 * ms),
            ("conv1", "conv", 3 * ms),
        ];
        let got = clock.stages();
        assert_eq!(got.len(), 2);
        assert_eq!((got[0].layer, got[0].part), ("conv1", "conv"));
        assert!((got[0].seconds - 0.004).abs() < 1e-12, "{got:?}");
        assert!((got[1].seconds - 0.002).abs() < 1e-12, "{got:?}");
    }

    #[test]
    fn laps_of_threads_side_by_side_count_a_share_each() {
        let ms = Duration::from_millis(1);
        let mut clock = Clock::on();
        clock.stages = vec![("conv1", "conv", ms)];
        // Two threads' clocks: conv1 took 4 ms on one, 2 ms on the other; pool1 6 ms on one.
        let mut first = clock.another();
        first.stages = vec![("conv1", "conv", 4 * ms), ("pool1", "pool", 6 * ms)];
        let mut second = clock.another();
        second.stages = vec![("conv1", "conv", 2 * ms)];
        clock.absorb(first, 2);
        clock.absorb(second, 2);
        // conv1: 1 + 4/2 + 2/2 = 4 ms; pool1: 6/2 = 3 ms.
        let got = clock.stages();
        assert_eq!(got.len(), 2);
        assert!((got[0].seconds - 0.004).abs() < 1e-12, "{got:?}");
        assert!((got[1].seconds - 0.003).abs() < 1e-12, "{got:?}");
        assert!(Clock::off().another().since.is_none());
    }
}
