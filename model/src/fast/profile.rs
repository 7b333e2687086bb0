//! Where a forward pass spends its time: a clock the pass reads after each stage when asked to
//! ([`FastGoogLeNet::profile`](super::FastGoogLeNet::profile)), and leaves alone otherwise.

use std::time::{Duration, Instant};

/// The wall time of one stage of a forward pass, summed over the images that ran it.
#[derive(Debug, Clone, PartialEq)]
pub struct StageTime {
    /// The layer: `conv1`, `pool1`, … `inception5b`, `avgpool`, as torchvision names them.
    pub layer: &'static str,
    /// The part of the layer: `conv`, `pool`, or within an inception block `reduce` (its three
    /// merged 1×1 convs), `branch2`, `branch3` (the 3×3 convs), `pool4` and `branch4`.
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
}
