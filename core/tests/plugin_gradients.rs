//! A plugin-wrapped head computes the same values and gradients (input and parameters) as the
//! same head run natively in the host.

mod plugin_support;

use plugin_support::plugin_library;
use serde_json::json;
use snerl_core::components::FieldHead;
use snerl_core::heads::declarative::{DeclarativeHeadSpec, HeadActivation, HeadLossKind};
use snerl_core::registry::Registry;
use snerl_core::{Graph, Rng, Tensor};

/// Runs forward + loss + backward; returns (loss, d loss / d feature, parameter gradients).
fn run(head: &dyn FieldHead, feature: &Tensor, target: &Tensor) -> (f32, Tensor, Vec<Tensor>) {
    head.params().iter().for_each(|p| p.zero_grad());
    let g = Graph::new();
    let x = g.input(feature.clone());
    // A host op on each side of the plugin op, so the node sits inside a host graph.
    let out = head.forward(&g, &x.mul_scalar(2.0), None).unwrap().tanh();
    let loss = head.loss(&g, &out, target).unwrap();
    let grads = g.backward(&loss);
    (
        loss.item(),
        grads.get(&x).unwrap().clone(),
        head.params().iter().map(|p| p.grad().unwrap()).collect(),
    )
}

fn compare(
    lib: &str,
    name: &str,
    config: serde_json::Value,
    native: DeclarativeHeadSpec,
    target: Tensor,
) {
    let mut reg = Registry::new();
    reg.load_plugin(&plugin_library(lib)).unwrap();
    let plugin_head = reg.field_head(name, &config, &mut Rng::new(5)).unwrap();
    let native_head = native.build(&mut Rng::new(99)).unwrap();
    // Same parameter values on both sides.
    for (n, p) in native_head.params().iter().zip(plugin_head.params()) {
        assert_eq!(n.name(), p.name());
        n.set_value(p.value());
    }
    let feature = Rng::new(7).normal_tensor(&[6, native.input_dim], 0.0, 1.0);
    let (lp, gp, pp) = run(plugin_head.as_ref(), &feature, &target);
    let (ln, gn, pn) = run(&native_head, &feature, &target);
    assert!(
        (lp - ln).abs() <= 1e-6 * ln.abs().max(1.0),
        "{name}: loss {lp} vs native {ln}"
    );
    assert!(
        gp.max_abs_diff(&gn) <= 1e-6,
        "{name}: input gradient differs by {}",
        gp.max_abs_diff(&gn)
    );
    for (i, (a, b)) in pp.iter().zip(&pn).enumerate() {
        assert!(
            a.max_abs_diff(b) <= 1e-6,
            "{name}: parameter {i} gradient differs by {}",
            a.max_abs_diff(b)
        );
    }
}

#[test]
fn semantic_plugin_matches_the_native_head() {
    let spec = DeclarativeHeadSpec {
        input_dim: 16,
        hidden: vec![12],
        activation: HeadActivation::None, // the plugin's default, as the reference
        loss: HeadLossKind::CrossEntropy,
        weight: 0.004,
        ..DeclarativeHeadSpec::new("semantic", 4)
    };
    let target = Tensor::from_vec(vec![0.0, 1.0, 2.0, 3.0, 1.0, 0.0], &[6]);
    compare(
        "snerl_semantic_field",
        "semantic",
        json!({"classes": 4, "input_dim": 16, "hidden": 12}),
        spec,
        target,
    );
}

#[test]
fn feature_plugin_matches_the_native_head_for_both_losses() {
    let cases = [
        ("l1", HeadLossKind::L1, "none", HeadActivation::None),
        ("mse", HeadLossKind::Mse, "none", HeadActivation::None),
        ("l1", HeadLossKind::L1, "relu", HeadActivation::Relu),
    ];
    for (loss, kind, act_name, activation) in cases {
        let spec = DeclarativeHeadSpec {
            input_dim: 16,
            hidden: vec![12],
            activation,
            loss: kind,
            ..DeclarativeHeadSpec::new("feature", 5)
        };
        let target = Rng::new(8).normal_tensor(&[6, 5], 0.0, 0.5);
        compare(
            "snerl_feature_field",
            "feature",
            json!({"dim": 5, "input_dim": 16, "hidden": 12, "loss": loss, "hidden_activation": act_name}),
            spec,
            target,
        );
    }
}

#[test]
fn frozen_parameters_get_no_gradient_through_the_plugin() {
    let mut reg = Registry::new();
    reg.load_plugin(&plugin_library("snerl_semantic_field"))
        .unwrap();
    let head = reg
        .field_head(
            "semantic",
            &json!({"classes": 3, "input_dim": 8, "hidden": 4}),
            &mut Rng::new(0),
        )
        .unwrap();
    let params = head.params();
    params[0].set_requires_grad(false);
    let g = Graph::new();
    let out = head
        .forward(&g, &g.input(Tensor::ones(&[2, 8])), None)
        .unwrap();
    g.backward(
        &head
            .loss(&g, &out, &Tensor::from_vec(vec![0.0, 2.0], &[2]))
            .unwrap(),
    );
    assert!(params[0].grad().is_none());
    assert!(params[1..].iter().all(|p| p.grad().is_some()));
    // Inference records nothing in the plugin either.
    let g = Graph::no_grad();
    let y = head
        .forward(&g, &g.constant(Tensor::ones(&[2, 8])), None)
        .unwrap();
    assert!(!y.is_tracked());
}

#[test]
fn an_affine_plugin_head_says_so_and_projects_like_the_native_head() {
    // The semantic plugin's default head is affine: the renderer composites the trunk
    // feature and calls `project` across the ABI (every layer per ray, biases times the
    // summed weights). Values, input and parameter gradients equal the native head's.
    let mut reg = Registry::new();
    reg.load_plugin(&plugin_library("snerl_semantic_field"))
        .unwrap();
    let config = json!({"classes": 4, "input_dim": 16, "hidden": 12});
    let plugin_head = reg
        .field_head("semantic", &config, &mut Rng::new(5))
        .unwrap();
    let native = DeclarativeHeadSpec {
        input_dim: 16,
        hidden: vec![12],
        activation: HeadActivation::None,
        loss: HeadLossKind::CrossEntropy,
        ..DeclarativeHeadSpec::new("semantic", 4)
    }
    .build(&mut Rng::new(99))
    .unwrap();
    for (n, p) in native.params().iter().zip(plugin_head.params()) {
        n.set_value(p.value());
    }
    assert_eq!(
        (plugin_head.linear_tail(), plugin_head.tail_is_input()),
        (Some(16), true)
    );
    let composited = Rng::new(3).normal_tensor(&[5, 16], 0.0, 1.0);
    let acc = Rng::new(4).uniform_tensor(&[5, 1], 0.2, 1.0);
    let run = |head: &dyn FieldHead| {
        head.params().iter().for_each(|p| p.zero_grad());
        let g = Graph::new();
        let h = g.input(composited.clone());
        let y = head.project(&g, &h, &acc).unwrap();
        let grads = g.backward(&y.mul(&y).sum());
        let params: Vec<Tensor> = head.params().iter().map(|p| p.grad().unwrap()).collect();
        (y.value().clone(), grads.get(&h).unwrap().clone(), params)
    };
    let ((yp, gp, pp), (yn, gn, pn)) = (run(plugin_head.as_ref()), run(&native));
    assert!(
        yp.max_abs_diff(&yn) <= 1e-6,
        "values differ by {}",
        yp.max_abs_diff(&yn)
    );
    assert!(
        gp.max_abs_diff(&gn) <= 1e-5,
        "input gradient differs by {}",
        gp.max_abs_diff(&gn)
    );
    for (a, b) in pp.iter().zip(&pn) {
        assert!(
            a.max_abs_diff(b) <= 1e-5,
            "parameter gradient differs by {}",
            a.max_abs_diff(b)
        );
    }
}
