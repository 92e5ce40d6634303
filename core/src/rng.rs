//! The seeded random generator. One seed fixes a run: every consumer gets its generator from
//! a seed or by [`Rng::fork`], never from a global or the OS.

use rand::{Rng as _, SeedableRng};
use rand_distr::{Distribution, StandardNormal};
use rand_pcg::Pcg64Mcg;

use crate::tensor::Tensor;

/// A deterministic pseudo-random generator (PCG-64 MCG): identical streams for identical
/// seeds on the same machine.
#[derive(Clone, Debug)]
pub struct Rng(Pcg64Mcg);

impl Rng {
    /// A generator for `seed`.
    pub fn new(seed: u64) -> Self {
        Rng(Pcg64Mcg::seed_from_u64(seed))
    }

    /// An independent generator derived from this one and `stream` (e.g. one per component),
    /// so adding a consumer does not shift the numbers others draw.
    pub fn fork(&self, stream: u64) -> Rng {
        let mut probe = self.0.clone();
        let base: u64 = probe.random();
        Rng::new(base ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15))
    }

    /// Uniform in `[lo, hi)`.
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        lo + (hi - lo) * self.0.random::<f32>()
    }

    /// Standard normal.
    pub fn normal(&mut self) -> f32 {
        StandardNormal.sample(&mut self.0)
    }

    /// Uniform integer in `0..n`.
    pub fn below(&mut self, n: usize) -> usize {
        assert!(n > 0, "below(0)");
        self.0.random_range(0..n)
    }

    /// A raw 64-bit draw.
    pub fn next_u64(&mut self) -> u64 {
        self.0.random()
    }

    /// A tensor of uniform values in `[lo, hi)`.
    pub fn uniform_tensor(&mut self, shape: &[usize], lo: f32, hi: f32) -> Tensor {
        let n = shape.iter().product();
        Tensor::from_vec((0..n).map(|_| self.uniform(lo, hi)).collect(), shape)
    }

    /// A tensor of normal values with mean `mean` and standard deviation `std`.
    pub fn normal_tensor(&mut self, shape: &[usize], mean: f32, std: f32) -> Tensor {
        let n = shape.iter().product();
        Tensor::from_vec((0..n).map(|_| mean + std * self.normal()).collect(), shape)
    }

    /// Shuffles `items` in place (Fisher-Yates).
    pub fn shuffle<T>(&mut self, items: &mut [T]) {
        for i in (1..items.len()).rev() {
            items.swap(i, self.below(i + 1));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_forks_differ() {
        let (mut a, mut b) = (Rng::new(7), Rng::new(7));
        let xa: Vec<f32> = (0..5).map(|_| a.normal()).collect();
        let xb: Vec<f32> = (0..5).map(|_| b.normal()).collect();
        assert_eq!(xa, xb);
        let (mut f1, mut f2) = (a.fork(1), a.fork(2));
        assert_ne!(f1.next_u64(), f2.next_u64());
        assert_eq!(
            Rng::new(7).fork(1).next_u64(),
            Rng::new(7).fork(1).next_u64()
        );
    }

    #[test]
    fn uniform_stays_in_range() {
        let mut r = Rng::new(1);
        let t = r.uniform_tensor(&[1000], -2.0, 3.0);
        assert!(t.data().iter().all(|&v| (-2.0..3.0).contains(&v)));
        assert!(r.below(3) < 3);
    }
}
