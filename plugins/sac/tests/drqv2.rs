//! DrQ-v2: one update against PyTorch on the same weights, batch, shifts and noise
//! (fixture: tests/fixtures/make_drqv2_fixture.py, which documents every tensor); acting
//! (exploration, the noise schedule, deterministic means); the update schedule; exact
//! resume; the agent through the plugin ABI.

#[path = "../../../core/tests/plugin_support/mod.rs"]
mod plugin_support;
mod support;

use std::path::PathBuf;

use snerl_core::checkpoint::Checkpoint;
use snerl_core::components::{Agent, Frames, Observation};
use snerl_core::nn::Module;
use snerl_core::{Device, Tensor};
use snerl_sac::drqv2::{DrqV2Agent, DrqV2Config, UpdateDraws};
use snerl_sac::NStepBatch;
use support::{bring_to_host, check_after, check_grads, close, get};

fn shifts(t: &Tensor) -> Vec<(usize, usize)> {
    t.data()
        .chunks(2)
        .map(|p| (p[0] as usize, p[1] as usize))
        .collect()
}

#[test]
fn one_update_matches_pytorch() {
    one_update_on(&Device::Cpu);
}

/// The same update on the wgpu backend (lavapipe on a machine without a GPU): the batch and
/// noise uploaded, the shifts gathered there; the same PyTorch values, the same tolerances.
#[cfg(feature = "wgpu")]
#[test]
fn one_update_on_wgpu_matches_pytorch() {
    one_update_on(&Device::by_name("wgpu").unwrap_or_else(|e| panic!("{e}")));
}

fn one_update_on(device: &Device) {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/drqv2_update.safetensors");
    let ck = Checkpoint::load(&path).expect("run tests/fixtures/make_drqv2_fixture.py");
    let config = DrqV2Config::from_json(&ck.metadata()["drqv2_config"], "fixture").unwrap();
    let mut agent = DrqV2Agent::new(config).unwrap();
    for p in agent.all_params() {
        p.set_value(get(&ck, &format!("init.{}", p.name())).to_device(device));
    }
    assert_eq!(&agent.device(), device);
    // The replay's layout: [B * k * V, 3, H, W], the same memory as [B, 3 k V, H, W].
    let frames = |name: &str| {
        let t = get(&ck, name);
        let s = t.shape().to_vec();
        t.reshape(&[s[0] * s[1] / 3, 3, s[2], s[3]])
    };
    let draws = UpdateDraws {
        batch: NStepBatch {
            obs_images: frames("batch.obs"),
            next_images: frames("batch.next_obs"),
            action: get(&ck, "batch.action"),
            reward: get(&ck, "batch.reward"),
            discount: get(&ck, "batch.discount"),
        },
        obs_shifts: shifts(&get(&ck, "shift.obs")),
        next_shifts: shifts(&get(&ck, "shift.next")),
        noise_next: get(&ck, "noise_next"),
        noise: get(&ck, "noise"),
    };
    let std = get(&ck, "std").data()[0];
    let m = agent.update_with(&draws, std);
    for key in ["critic_loss", "actor_loss"] {
        let got = Tensor::from_vec(vec![m[key]], &[1]);
        close(key, &got, &get(&ck, &format!("out.{key}")), 1e-6, 1e-5);
    }
    let target = get(&ck, "out.target_q");
    close(
        "critic_target_q",
        &Tensor::from_vec(vec![m["critic_target_q"]], &[1]),
        &target.mean_all().reshape(&[1]),
        1e-6,
        1e-5,
    );
    bring_to_host(&agent.all_params(), device);
    // Gradients stay on the parameters after the steps: the critic loss's on the encoder and
    // the critic, the actor loss's on the actor (none into the critic: a constant there).
    let trained: Vec<_> = (agent.encoder.params().into_iter())
        .chain(agent.critic.params())
        .chain(agent.actor.params())
        .collect();
    check_grads(&trained, &ck);
    check_after(&agent.all_params(), &ck);
    assert_eq!(agent.updates(), 1);
}

/// A small agent on 16 x 16 frames, one view, stack 2.
fn small_config() -> DrqV2Config {
    DrqV2Config {
        action_dim: 2,
        frame_stack: 2,
        image_size: [16, 16],
        filters: 4,
        feature_dim: 6,
        hidden: vec![8, 8],
        batch_size: 4,
        seed_steps: 6,
        exploration_steps: 4,
        replay_capacity: 40,
        shift_pad: 2,
        ..DrqV2Config::default()
    }
}

const EPISODES: support::Episodes = support::Episodes {
    k: 2,
    views: 1,
    size: 16,
};

#[test]
fn acting_explores_then_follows_the_noisy_policy_and_updates_every_other_step() {
    let mut config = small_config();
    config.std_schedule.duration = 10;
    let mut agent = DrqV2Agent::new(config).unwrap();
    let (im, po) = (
        support::Stack::reset(support::frame_at(0, 0, 1, 16), 2).images(),
        vec![0.0; 32],
    );
    let obs = Observation::Frames(Frames {
        images: &im,
        poses: &po,
        shape: [1, 2, 1, 16, 16],
    });
    let mean = agent.act(&obs, true).unwrap();
    assert_eq!(agent.updates_due(), 0);
    EPISODES.run(&mut agent, 0, 1, 5);
    // 5 steps: past the 4 exploration steps, not yet the 6 seed steps.
    assert_eq!((agent.updates(), agent.updates_due()), (0, 0));
    let sampled = agent.act(&obs, false).unwrap();
    assert!(sampled.data().iter().all(|a| a.abs() < 1.0));
    assert_ne!(sampled.data(), mean.data());
    assert_eq!(
        agent.act(&obs, true).unwrap().data(),
        mean.data(),
        "deterministic acting draws nothing"
    );
    assert!(
        (agent.stddev() - (1.0 - 0.9 * 0.5)).abs() < 1e-6,
        "{}",
        agent.stddev()
    );
    EPISODES.run(&mut agent, 1, 1, 6);
    // Steps 6..=10: updates at 6, 8 and 10.
    assert_eq!(agent.updates(), 3);
    assert!((agent.stddev() - 0.1).abs() < 1e-6);
}

#[test]
fn training_changes_every_network_and_resumes_exactly() {
    let dir = std::env::temp_dir().join(format!("snerl-drqv2-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ckpt = dir.join("agent.safetensors");
    let mut agent = DrqV2Agent::new(small_config()).unwrap();
    let before: Vec<Vec<f32>> = agent
        .all_params()
        .iter()
        .map(|p| p.value().to_vec())
        .collect();
    EPISODES.run(&mut agent, 0, 2, 8);
    assert!(agent.updates() > 0);
    for (p, b) in agent.all_params().iter().zip(&before) {
        assert_ne!(&p.value().to_vec(), b, "{} did not train", p.name());
    }
    agent.save(&ckpt).unwrap();
    let mut resumed = DrqV2Agent::new(small_config()).unwrap();
    resumed.load(&ckpt).unwrap();
    EPISODES.run(&mut agent, 2, 2, 8);
    EPISODES.run(&mut resumed, 2, 2, 8);
    for (a, b) in agent.state_tensors().iter().zip(resumed.state_tensors()) {
        assert_eq!(a.0, b.0);
        assert_eq!(a.1.data(), b.1.data(), "{} differs after resuming", a.0);
    }
    let mut other = small_config();
    other.n_step = 2;
    let e = DrqV2Agent::new(other)
        .unwrap()
        .load(&ckpt)
        .unwrap_err()
        .to_string();
    assert!(e.contains("drqv2.config"), "{e}");
    std::fs::remove_dir_all(&dir).ok();
}

/// Acting and updates on wgpu follow the CPU agent on the same episodes, and the GPU agent's
/// checkpoint resumes on the CPU with the same state.
#[cfg(feature = "wgpu")]
#[test]
fn training_on_wgpu_follows_the_cpu_and_resumes_on_the_cpu() {
    let dir = std::env::temp_dir().join(format!("snerl-drqv2-wgpu-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ckpt = dir.join("agent.safetensors");
    let mut cpu = DrqV2Agent::new(small_config()).unwrap();
    let mut gpu = DrqV2Agent::new(small_config()).unwrap();
    gpu.to_device(&Device::by_name("wgpu").unwrap_or_else(|e| panic!("{e}")));
    EPISODES.run(&mut cpu, 0, 2, 8);
    EPISODES.run(&mut gpu, 0, 2, 8);
    assert!(gpu.updates() > 0 && gpu.updates() == cpu.updates());
    for (p, q) in cpu.all_params().iter().zip(gpu.all_params()) {
        let (want, got) = (p.value(), q.value().to_device(&Device::Cpu));
        let scale = want.data().iter().fold(1e-3f32, |m, v| m.max(v.abs()));
        assert!(
            got.max_abs_diff(&want) <= 1e-4 * scale,
            "{}: differs by {} (scale {scale})",
            p.name(),
            got.max_abs_diff(&want)
        );
    }
    gpu.save(&ckpt).unwrap();
    let mut resumed = DrqV2Agent::new(small_config()).unwrap();
    resumed.load(&ckpt).unwrap();
    assert_eq!(resumed.device(), Device::Cpu);
    for (a, b) in gpu.state_tensors().iter().zip(resumed.state_tensors()) {
        assert_eq!(a.0, b.0);
        assert_eq!(a.1.to_vec(), b.1.to_vec(), "{} differs after loading", a.0);
    }
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn the_plugin_exports_drqv2_and_refuses_bad_configs_and_observations() {
    let mut reg = snerl_core::registry::Registry::new();
    reg.load_plugin(&plugin_support::plugin_library("snerl_sac"))
        .unwrap();
    let cfg = serde_json::to_value(small_config()).unwrap();
    let mut agent = reg.agent("drqv2", &cfg).unwrap();
    assert_eq!(agent.name(), "drqv2");
    assert_eq!(agent.info()["config"]["n_step"], 3);
    let e = match reg.agent("drqv2", &serde_json::json!({"action_dim": 2, "n_steps": 3})) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("a misspelt key was accepted"),
    };
    assert!(e.contains("n_steps"), "{e}");
    let (im, po) = (vec![0u8; 2 * 8 * 8 * 3], vec![0.0; 32]);
    let wrong = Observation::Frames(Frames {
        images: &im,
        poses: &po,
        shape: [1, 2, 1, 8, 8],
    });
    let e = agent.act(&wrong, true).unwrap_err().to_string();
    assert!(
        e.contains("expected [B, K, V, H, W] = [1, 2, 1, 16, 16]"),
        "{e}"
    );
}
