//! Learning-rate schedules.

/// `lr(step) = initial * rate^(step / steps)`: e.g. SNeRL's x0.1 over 500k steps.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExponentialDecay {
    /// Learning rate at step 0.
    pub initial: f32,
    /// Factor reached after `steps` steps.
    pub rate: f32,
    /// Steps over which the factor `rate` applies.
    pub steps: u64,
}

impl ExponentialDecay {
    pub fn lr(&self, step: u64) -> f32 {
        self.initial * self.rate.powf(step as f32 / self.steps as f32)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decays_by_rate_over_steps() {
        let s = ExponentialDecay {
            initial: 5e-4,
            rate: 0.1,
            steps: 500_000,
        };
        assert_eq!(s.lr(0), 5e-4);
        assert!((s.lr(500_000) - 5e-5).abs() < 1e-9);
        assert!((s.lr(250_000) - 5e-4 * 0.1f32.sqrt()).abs() < 1e-9);
    }
}
