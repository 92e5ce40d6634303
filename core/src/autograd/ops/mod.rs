//! The differentiable ops: each computes its forward with [`crate::tensor`] and records the
//! backward rule on the variable's graph.

mod elementwise;
mod layout;
mod linalg;
mod loss;
mod nn;
mod reduce;

#[cfg(test)]
mod tests;
