//! Drift detection on normalised prediction residuals: a one-sided CUSUM (Page 1954) on
//! the standardised χ² of each sample.
//!
//! Each sample gives `χ²` with `k` degrees of freedom (its pixel residuals against the
//! detection noise plus the model's own uncertainty, `uncertainty::pixel_chi2`). Under an
//! unchanged robot `z = (χ² − k)/√(2k)` has mean 0 and variance 1. The statistic
//! `S ← max(0, S + min(z, clip) − κ)` alarms when `S > h`. Clipping each increment keeps a
//! single gross outlier (a mis-detection) from raising an alarm on its own, while a real
//! change (a gripped tool: every sample off by tens of pixels) adds `clip − κ` per sample,
//! so the delay is about `h / (clip − κ)` samples. `h` is set from the in-control average
//! run length (the mean number of samples between false alarms) by Siegmund's
//! approximation for unit-variance increments.

/// CUSUM settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CusumConfig {
    /// Allowance κ subtracted from each standardised increment.
    pub allowance: f64,
    /// Largest increment one sample can add.
    pub clip: f64,
    /// Alarm threshold h.
    pub threshold: f64,
}

impl CusumConfig {
    /// Settings whose mean number of samples between false alarms is about
    /// `samples_per_false_alarm`, with κ = 0.5 and increments clipped at 3.
    pub fn for_false_alarm_interval(samples_per_false_alarm: f64) -> Self {
        let allowance = 0.5;
        // Siegmund: ARL₀ ≈ (e^{2κ(h+1.166)} − 2κ(h+1.166) − 1) / (2κ²); solve for h by bisection.
        let arl = |h: f64| {
            let b = 2.0 * allowance * (h + 1.166);
            (b.exp() - b - 1.0) / (2.0 * allowance * allowance)
        };
        let (mut lo, mut hi) = (0.0, 100.0);
        for _ in 0..100 {
            let mid = 0.5 * (lo + hi);
            if arl(mid) < samples_per_false_alarm {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        CusumConfig { allowance, clip: 3.0, threshold: hi }
    }

    /// Samples an abrupt large change needs to raise the alarm.
    pub fn detection_delay(&self) -> usize {
        (self.threshold / (self.clip - self.allowance)).floor() as usize + 1
    }
}

/// An alarm: the statistic crossed the threshold.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Alarm {
    /// Index (in `update` calls since the last reset) of the sample that raised it.
    pub at: u64,
    /// Estimated change point: the first sample of the run that led to the alarm.
    pub change_point: u64,
    pub statistic: f64,
}

/// The running detector.
#[derive(Clone, Debug)]
pub struct Cusum {
    pub config: CusumConfig,
    statistic: f64,
    count: u64,
    run_start: u64,
}

impl Cusum {
    pub fn new(config: CusumConfig) -> Self {
        Cusum { config, statistic: 0.0, count: 0, run_start: 0 }
    }

    /// Current value of the statistic.
    pub fn statistic(&self) -> f64 {
        self.statistic
    }

    /// Feeds one sample's `χ²` with `dof` degrees of freedom; `Some` on alarm (the detector
    /// then restarts, so a persisting change alarms again only after `h` more evidence).
    pub fn update(&mut self, chi2: f64, dof: usize) -> Option<Alarm> {
        let k = dof as f64;
        let z = ((chi2 - k) / (2.0 * k).sqrt()).min(self.config.clip);
        let index = self.count;
        self.count += 1;
        if self.statistic == 0.0 {
            self.run_start = index;
        }
        self.statistic = (self.statistic + z - self.config.allowance).max(0.0);
        if self.statistic > self.config.threshold {
            let alarm = Alarm { at: index, change_point: self.run_start, statistic: self.statistic };
            self.reset();
            return Some(alarm);
        }
        None
    }

    /// Forgets the evidence (after a model change has been handled).
    pub fn reset(&mut self) {
        self.statistic = 0.0;
        self.run_start = self.count;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{ChiSquared, Distribution};

    #[test]
    fn threshold_follows_the_false_alarm_interval() {
        let a = CusumConfig::for_false_alarm_interval(1e4);
        let b = CusumConfig::for_false_alarm_interval(1e6);
        assert!(b.threshold > a.threshold);
        assert!(a.detection_delay() <= 10, "delay {}", a.detection_delay());
    }

    #[test]
    fn no_false_alarm_in_ten_thousand_samples_with_outliers() {
        // χ²₄ samples as from two cameras, 1 % replaced by gross outliers.
        let cfg = CusumConfig::for_false_alarm_interval(1e6);
        for seed in 0..5 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let chi = ChiSquared::new(4.0).unwrap();
            let mut c = Cusum::new(cfg);
            for i in 0..10_000 {
                let x = if i % 100 == 37 { 2500.0 } else { chi.sample(&mut rng) };
                assert!(c.update(x, 4).is_none(), "false alarm at {i}, seed {seed}");
            }
        }
    }

    #[test]
    fn abrupt_change_is_detected_within_the_delay_and_located() {
        let cfg = CusumConfig::for_false_alarm_interval(1e6);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let chi = ChiSquared::new(4.0).unwrap();
        let mut c = Cusum::new(cfg);
        for _ in 0..500 {
            assert!(c.update(chi.sample(&mut rng), 4).is_none());
        }
        // A gripped tool: residuals of ~30 px against 0.5 px noise.
        let mut alarm = None;
        for i in 0..20 {
            if let Some(a) = c.update(3600.0 + chi.sample(&mut rng), 4) {
                alarm = Some((i, a));
                break;
            }
        }
        let (after, a) = alarm.expect("alarm");
        assert!(after < cfg.detection_delay(), "{after} samples");
        assert!((a.change_point as i64 - 500).abs() <= 2, "change point {}", a.change_point);
    }
}
