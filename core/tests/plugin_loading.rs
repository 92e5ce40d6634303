//! Dynamic plugins: SNeRL's three plugins load and behave; an out-of-tree head trains through
//! the host graph; a wrong ABI is refused; panics become errors and the host goes on.

mod plugin_support;

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;

use plugin_support::plugin_library;
use serde_json::json;
use snerl_core::components::{AuxInputs, FieldHead, RayTargets};
use snerl_core::nn::{LinearConfig, Module};
use snerl_core::optim::{Adam, AdamConfig};
use snerl_core::plugin::{self, PluginHead};
use snerl_core::registry::{Kind, Origin, Registry};
use snerl_core::{Graph, Rng, Tensor};

fn registry_with(libs: &[&str]) -> Registry {
    let mut reg = Registry::with_builtins();
    for lib in libs {
        reg.load_plugin(&plugin_library(lib))
            .unwrap_or_else(|e| panic!("{e}"));
    }
    reg
}

#[test]
fn snerl_plugins_load_and_are_listed_with_versions_and_origins() {
    let reg = registry_with(&[
        "snerl_semantic_field",
        "snerl_feature_field",
        "snerl_self_predictive",
    ]);
    for (name, kind, lib) in [
        ("semantic", Kind::FieldHead, "snerl_semantic_field"),
        ("feature", Kind::FieldHead, "snerl_feature_field"),
        ("self-predictive", Kind::AuxLoss, "snerl_self_predictive"),
    ] {
        let e = reg
            .entry(name, kind)
            .unwrap_or_else(|| panic!("{name} not registered"));
        assert_eq!(e.version, snerl_core::VERSION);
        match &e.origin {
            Origin::Plugin { path, .. } => assert_eq!(path, &plugin_library(lib)),
            other => panic!("{name} origin {other}"),
        }
    }
    let mut rng = Rng::new(0);
    let sem = reg.field_head("semantic", &json!({}), &mut rng).unwrap();
    assert_eq!(
        (
            sem.output_dim(),
            sem.weight(),
            sem.target_key(),
            sem.detach_weights(),
            sem.view_dependent(),
            sem.target_on_host()
        ),
        (5, 0.004, "semantic", true, false, true),
        "class ids stay on the host"
    );
    let names: Vec<String> = sem.params().iter().map(|p| p.name().to_string()).collect();
    assert_eq!(
        names,
        [
            "heads.semantic.layers.0.weight",
            "heads.semantic.layers.0.bias",
            "heads.semantic.layers.1.weight",
            "heads.semantic.layers.1.bias"
        ]
    );
    let feat = reg
        .field_head("feature", &json!({"dim": 12, "loss": "mse"}), &mut rng)
        .unwrap();
    assert_eq!(
        (
            feat.output_dim(),
            feat.weight(),
            feat.target_key(),
            feat.target_on_host()
        ),
        (12, 0.04, "features", false)
    );
    let sp = reg
        .aux_loss("self-predictive", &json!({"input_dim": 16}), &mut rng)
        .unwrap();
    assert_eq!((sp.name(), sp.weight()), ("self-predictive", 0.1));
    // A bad setting is reported with the plugin's message.
    let err = reg
        .field_head("feature", &json!({"loss": "huber"}), &mut rng)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("expected \"l1\" or \"mse\""), "{err}");
}

#[test]
fn plugins_are_found_on_snerl_plugin_path() {
    let dir = std::env::temp_dir().join(format!("snerl-plugin-path-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let src = plugin_library("snerl_semantic_field");
    std::fs::copy(&src, dir.join(src.file_name().unwrap())).unwrap();
    std::env::set_var(plugin::PLUGIN_PATH_ENV, &dir);
    let mut reg = Registry::with_builtins();
    let report = reg.load_plugins(&plugin::plugin_path(&[PathBuf::from(
        "/nonexistent/snerl/plugins",
    )]));
    assert!(report.failed.is_empty(), "{:?}", report.failed);
    assert_eq!(report.loaded.len(), 1);
    assert!(reg.names(Kind::FieldHead).contains(&"semantic".to_string()));
    // Loading the same components again is a clash, reported per library.
    let again = reg.load_plugins(&[dir.clone()]);
    assert!(
        again.failed[0].1.to_string().contains("already registered"),
        "{:?}",
        again.failed
    );
}

#[test]
fn a_head_built_outside_the_workspace_trains_through_the_host_graph() {
    let reg = registry_with(&["snerl_depth_head"]);
    let mut rng = Rng::new(3);
    let head = reg
        .field_head("depth", &json!({"input_dim": 8, "hidden": 16}), &mut rng)
        .unwrap();
    assert!(!head.detach_weights());
    // A host layer before the head: its gradient must flow back through the plugin op.
    let host = LinearConfig::new(4, 8).init("host", &mut rng);
    let x = rng.normal_tensor(&[32, 4], 0.0, 1.0);
    let mut targets = RayTargets::new();
    targets.insert(
        "depth".into(),
        x.data()
            .iter()
            .step_by(4)
            .map(|v| v.abs())
            .collect::<Vec<f32>>()
            .pipe(|d| Tensor::from_vec(d, &[32])),
    );
    let mut params = head.params();
    params.extend(host.params());
    let mut adam = Adam::new(params.clone(), AdamConfig::adam(1e-2));
    let mut losses = vec![];
    for _ in 0..40 {
        let g = Graph::new();
        let feature = host.forward(&g, &g.constant(x.clone())).relu();
        let out = head.forward(&g, &feature, None).unwrap();
        let loss = head.loss(&g, &out, &targets["depth"]).unwrap();
        losses.push(loss.item());
        adam.zero_grad();
        g.backward(&loss);
        assert!(
            params.iter().all(|p| p.grad().is_some()),
            "every parameter, host and plugin, gets a gradient"
        );
        adam.step();
    }
    assert!(
        losses[39] < 0.5 * losses[0],
        "loss {:.4} -> {:.4}",
        losses[0],
        losses[39]
    );
}

trait Pipe: Sized {
    fn pipe<T>(self, f: impl FnOnce(Self) -> T) -> T {
        f(self)
    }
}
impl<T> Pipe for T {}

#[test]
fn a_plugin_of_another_abi_version_is_refused() {
    let path = plugin_library("snerl_test_bad_abi");
    let err = Registry::new().load_plugin(&path).unwrap_err().to_string();
    assert!(
        err.contains("plugin ABI version 999")
            && err.contains(&format!(
                "speaks plugin ABI version {}",
                snerl_core::plugin::abi::ABI_VERSION
            )),
        "{err}"
    );
    assert!(err.contains(&path.display().to_string()), "{err}");
}

#[test]
fn a_panicking_plugin_yields_errors_and_the_host_goes_on() {
    let lib = plugin::load(&plugin_library("snerl_test_panicky")).unwrap();
    let mut rng = Rng::new(0);
    let err = PluginHead::create(&lib, "panicky", &json!({"panic_in": "create"}), &mut rng)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("panicked") && err.contains("told to panic in create"),
        "{err}"
    );
    let feature = Tensor::ones(&[3, 2]);

    let head =
        PluginHead::create(&lib, "panicky", &json!({"panic_in": "forward"}), &mut rng).unwrap();
    let g = Graph::new();
    let err = head
        .try_forward(&g, &g.input(feature.clone()), None)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("told to panic in forward"), "{err}");
    // Through the trait, the failure is the same error: nothing panics.
    let err = head
        .forward(&g, &g.input(feature.clone()), None)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("told to panic in forward"), "{err}");

    let head =
        PluginHead::create(&lib, "panicky", &json!({"panic_in": "backward"}), &mut rng).unwrap();
    let g = Graph::new();
    let y = head
        .try_forward(&g, &g.input(feature.clone()), None)
        .unwrap();
    let caught = catch_unwind(AssertUnwindSafe(|| g.backward(&y.sum())));
    let msg = caught
        .err()
        .unwrap()
        .downcast::<String>()
        .map(|s| *s)
        .unwrap_or_default();
    assert!(msg.contains("told to panic in backward"), "{msg}");

    let head = PluginHead::create(&lib, "panicky", &json!({"panic_in": "loss"}), &mut rng).unwrap();
    let g = Graph::new();
    assert!(head
        .try_loss(&g, &g.input(Tensor::ones(&[3, 1])), &Tensor::ones(&[3]))
        .is_err());

    // The host and the plugin still work.
    let head = PluginHead::create(&lib, "panicky", &json!({}), &mut rng).unwrap();
    let g = Graph::new();
    let x = g.input(feature);
    let y = head.try_forward(&g, &x, None).unwrap();
    assert_eq!(y.value().to_vec(), vec![2.0, 2.0, 2.0]);
    let grads = g.backward(&y.sum());
    assert_eq!(grads.get(&x).unwrap().to_vec(), vec![1.0; 6]);
}

#[test]
fn self_predictive_plugin_gives_gradients_to_encodings_and_predictor() {
    let reg = registry_with(&["snerl_self_predictive"]);
    let sp = reg
        .aux_loss(
            "self-predictive",
            &json!({"input_dim": 16}),
            &mut Rng::new(0),
        )
        .unwrap();
    let g = Graph::new();
    let per_view = g.input(Rng::new(1).normal_tensor(&[4, 2, 16], 0.0, 1.0));
    let z = g.input(Tensor::zeros(&[4, 8]));
    let loss = sp
        .loss(
            &g,
            &AuxInputs {
                per_view: &per_view,
                z: &z,
                poses: &Tensor::zeros(&[4, 2, 4, 4]),
                images: &Tensor::zeros(&[4, 2, 3, 2, 2]),
                seed: 7,
            },
        )
        .unwrap();
    assert!((-1.0..=1.0).contains(&loss.item()));
    let grads = g.backward(&loss);
    assert!(grads.get(&per_view).is_some());
    assert!(grads.get(&z).is_none(), "the loss does not read z");
    assert!(sp.params().iter().all(|p| p.grad().is_some()));
}
