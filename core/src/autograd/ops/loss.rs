//! Losses and similarities.

use crate::autograd::Var;

impl Var {
    /// Mean cross-entropy of logits [N, C] against class ids [N] (fused log-softmax).
    pub fn cross_entropy(&self, targets: &[usize]) -> Var {
        let (loss, logp) = self.value.cross_entropy(targets);
        let t = targets.to_vec();
        self.graph.record(loss, &[self], move |g, _| {
            vec![Some(logp.cross_entropy_backward(&t, g))]
        })
    }

    /// Mean squared error `mean((self - target)^2)` (a scalar).
    pub fn mse(&self, target: &Var) -> Var {
        let d = self.sub(target);
        d.mul(&d).mean()
    }

    /// Mean absolute error `mean(|self - target|)` (a scalar).
    pub fn l1(&self, target: &Var) -> Var {
        self.sub(target).abs().mean()
    }

    /// Cosine similarity along the last axis: `a.b / sqrt(max(|a|^2 |b|^2, eps^2))`, as
    /// `torch.nn.functional.cosine_similarity` -> the input shape without its last axis.
    pub fn cosine_similarity(&self, other: &Var, eps: f32) -> Var {
        let dot = self.mul(other).sum_axis(-1, false);
        let na = self.mul(self).sum_axis(-1, false);
        let nb = other.mul(other).sum_axis(-1, false);
        dot.div(&na.mul(&nb).clamp(eps * eps, f32::INFINITY).sqrt())
    }
}
