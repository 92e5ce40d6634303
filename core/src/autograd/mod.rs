//! Reverse-mode automatic differentiation.
//!
//! A [`Graph`] is a tape: every op on [`Var`]s of a recording graph appends a node holding its
//! backward rule; [`Graph::backward`] walks the tape once, newest node first. The tape is a
//! value, never a global, so plugins (which link their own copy of this crate) and threads
//! each own theirs. A graph made with [`Graph::no_grad`] records nothing: the inference mode.
//!
//! Parameters ([`Param`]) enter a graph through [`Graph::param`]; backward adds their
//! gradients into the parameter, so gradients accumulate over steps until
//! [`Param::zero_grad`].

mod custom;
pub mod gradcheck;
mod graph;
mod ops;
mod param;

pub use custom::CustomBackward;
pub use graph::{Gradients, Graph, OpTime, Var};
pub use param::{move_params, params_device, Param};
