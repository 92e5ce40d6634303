//! Test support (not part of the API): a vector frame stack for the Rust tests that run
//! episodes. The product stacks frames in the environment loop (`snerl.rl.stacked`, gymnasium's `FrameStackObservation`), the
//! one implementation the agent is fed by.

/// Stacks the last `k` frames of an episode.
#[derive(Clone, Debug)]
pub struct FrameStack {
    k: usize,
    frame_dim: usize,
    /// The stacked observation [k * frame_dim], oldest frame first.
    stacked: Vec<f32>,
}

impl FrameStack {
    pub fn new(k: usize, frame_dim: usize) -> Self {
        assert!(
            k >= 1 && frame_dim >= 1,
            "frame stack of {k} frames of width {frame_dim}"
        );
        FrameStack {
            k,
            frame_dim,
            stacked: vec![0.0; k * frame_dim],
        }
    }

    /// Starts an episode: every slot holds the first frame (as the reference's `FrameStack`
    /// wrapper does on reset). Returns the stacked observation [k * frame_dim].
    pub fn reset(&mut self, frame: &[f32]) -> &[f32] {
        self.check(frame);
        for slot in self.stacked.chunks_mut(self.frame_dim) {
            slot.copy_from_slice(frame);
        }
        &self.stacked
    }

    /// Appends a frame, dropping the oldest. Returns the stacked observation.
    pub fn push(&mut self, frame: &[f32]) -> &[f32] {
        self.check(frame);
        self.stacked.copy_within(self.frame_dim.., 0);
        let start = (self.k - 1) * self.frame_dim;
        self.stacked[start..].copy_from_slice(frame);
        &self.stacked
    }

    /// The current stacked observation [k * frame_dim].
    pub fn observation(&self) -> &[f32] {
        &self.stacked
    }

    fn check(&self, frame: &[f32]) {
        assert_eq!(
            frame.len(),
            self.frame_dim,
            "frame of width {}, expected frame_dim = {}",
            frame.len(),
            self.frame_dim
        );
    }
}
