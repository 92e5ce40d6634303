//! A plugin's field head, as a [`FieldHead`] whose ops are nodes of the host graph.

use std::rc::Rc;

use serde::Deserialize;

use super::{run_op, Instance, LoadedPlugin};
use crate::autograd::{Graph, Param, Var};
use crate::components::{ComponentConfig, FieldHead};
use crate::error::Result;
use crate::plugin::abi::*;
use crate::rng::Rng;
use crate::tensor::Tensor;

#[derive(Deserialize)]
struct HeadInfo {
    name: String,
    output_dim: usize,
    view_dependent: bool,
    detach_weights: bool,
    target_key: String,
    weight: f32,
    /// Plugins built before linear tails existed send none.
    #[serde(default)]
    linear_tail: Option<usize>,
    /// Plugins built before [`FieldHead::tail_is_input`] existed send none.
    #[serde(default)]
    tail_is_input: bool,
    /// Plugins built before [`FieldHead::target_on_host`] existed send none.
    #[serde(default)]
    target_on_host: bool,
}

/// A field head living in a plugin. Its parameters are host [`Param`]s (the optimiser and
/// checkpoints see them); each forward/loss is one node of the host graph.
pub struct PluginHead {
    instance: Rc<Instance>,
    info: HeadInfo,
    params: Vec<Param>,
}

impl PluginHead {
    /// Creates field head `name` of `plugin`.
    pub fn create(
        plugin: &Rc<LoadedPlugin>,
        name: &str,
        config: &ComponentConfig,
        rng: &mut Rng,
    ) -> Result<Self> {
        let (instance, info, params) = plugin.create(KIND_FIELD_HEAD, name, config, rng)?;
        let info = serde_json::from_value(info)
            .map_err(|e| plugin.error(format!("{name}: head info: {e}")))?;
        Ok(PluginHead {
            instance,
            info,
            params,
        })
    }

    /// [`FieldHead::forward`] that reports plugin failures as errors.
    pub fn try_forward(
        &self,
        g: &Graph,
        feature: &Var,
        directions: Option<&Tensor>,
    ) -> Result<Var> {
        run_op(
            &self.instance,
            g,
            OP_HEAD_FORWARD,
            &[feature],
            vec![directions.cloned()],
            &self.params,
        )
    }

    /// [`FieldHead::forward_hidden`] that reports plugin failures as errors.
    pub fn try_forward_hidden(
        &self,
        g: &Graph,
        feature: &Var,
        directions: Option<&Tensor>,
    ) -> Result<Var> {
        run_op(
            &self.instance,
            g,
            OP_HEAD_HIDDEN,
            &[feature],
            vec![directions.cloned()],
            &self.params,
        )
    }

    /// [`FieldHead::project`] that reports plugin failures as errors.
    pub fn try_project(&self, g: &Graph, hidden: &Var, acc: &Tensor) -> Result<Var> {
        run_op(
            &self.instance,
            g,
            OP_HEAD_PROJECT,
            &[hidden],
            vec![Some(acc.clone())],
            &self.params,
        )
    }

    /// [`FieldHead::loss`] that reports plugin failures as errors.
    pub fn try_loss(&self, g: &Graph, rendered: &Var, target: &Tensor) -> Result<Var> {
        run_op(
            &self.instance,
            g,
            OP_HEAD_LOSS,
            &[rendered],
            vec![Some(target.clone())],
            &self.params,
        )
    }
}

impl FieldHead for PluginHead {
    fn name(&self) -> &str {
        &self.info.name
    }
    fn output_dim(&self) -> usize {
        self.info.output_dim
    }
    fn view_dependent(&self) -> bool {
        self.info.view_dependent
    }
    fn detach_weights(&self) -> bool {
        self.info.detach_weights
    }
    fn target_key(&self) -> &str {
        &self.info.target_key
    }
    fn weight(&self) -> f32 {
        self.info.weight
    }
    /// The plugin's failure comes back as an error naming the plugin.
    fn forward(&self, g: &Graph, feature: &Var, directions: Option<&Tensor>) -> Result<Var> {
        self.try_forward(g, feature, directions)
    }
    fn loss(&self, g: &Graph, rendered: &Var, target: &Tensor) -> Result<Var> {
        self.try_loss(g, rendered, target)
    }
    fn params(&self) -> Vec<Param> {
        self.params.clone()
    }
    fn linear_tail(&self) -> Option<usize> {
        self.info.linear_tail
    }
    fn target_on_host(&self) -> bool {
        self.info.target_on_host
    }
    fn tail_is_input(&self) -> bool {
        self.info.tail_is_input
    }
    fn forward_hidden(&self, g: &Graph, feature: &Var, directions: Option<&Tensor>) -> Result<Var> {
        self.try_forward_hidden(g, feature, directions)
    }
    fn project(&self, g: &Graph, hidden: &Var, acc: &Tensor) -> Result<Var> {
        self.try_project(g, hidden, acc)
    }
}
