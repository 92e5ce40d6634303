//! Softmax, log-softmax and layer normalisation.

use crate::autograd::Var;

impl Var {
    /// Softmax along `axis`.
    pub fn softmax(&self, axis: isize) -> Var {
        let y = self.value.softmax(axis);
        let saved = y.clone();
        self.graph.record(y, &[self], move |g, _| {
            vec![Some(saved.softmax_backward(axis, g))]
        })
    }

    /// Log-softmax along `axis`.
    pub fn log_softmax(&self, axis: isize) -> Var {
        let y = self.value.log_softmax(axis);
        let saved = y.clone();
        self.graph.record(y, &[self], move |g, _| {
            vec![Some(saved.log_softmax_backward(axis, g))]
        })
    }

    /// Layer normalisation over the last axis with affine `weight` and `bias` ([D] each).
    pub fn layer_norm(&self, weight: &Var, bias: &Var, eps: f32) -> Var {
        let x = self.value.clone();
        let w = weight.value.clone();
        let (y, stats) = x.layer_norm(&w, &bias.value, eps);
        self.graph
            .record(y, &[self, weight, bias], move |g, needs| {
                let (dx, dw, db) = x.layer_norm_backward(&w, &stats, g);
                vec![
                    needs[0].then_some(dx),
                    needs[1].then_some(dw),
                    needs[2].then_some(db),
                ]
            })
    }
}
