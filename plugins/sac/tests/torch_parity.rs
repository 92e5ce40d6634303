//! One SAC update against PyTorch on the same weights, batch and noise
//! (fixture: tests/fixtures/make_sac_fixture.py, which documents every tensor).

mod support;

use std::path::PathBuf;

use snerl_core::checkpoint::Checkpoint;
use snerl_core::{Device, Graph, Tensor};
use snerl_sac::{Batch, SacAgent, SacConfig};
use support::{bring_to_host, check_after, check_grads, close, get};

fn fixture() -> Checkpoint {
    let path =
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/sac_update.safetensors");
    Checkpoint::load(&path).expect("run tests/fixtures/make_sac_fixture.py")
}

/// The wgpu device (lavapipe on a machine without a GPU: these tests never skip).
#[cfg(feature = "wgpu")]
fn gpu() -> Device {
    Device::by_name("wgpu").unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn one_update_matches_pytorch() {
    one_update_on(&Device::Cpu);
}

/// The same update with the agent's parameters, optimiser state and batch on the wgpu backend
/// (lavapipe on a machine without a GPU): the same PyTorch values, within the same tolerances.
#[cfg(feature = "wgpu")]
#[test]
fn one_update_on_wgpu_matches_pytorch() {
    one_update_on(&gpu());
}

fn one_update_on(device: &Device) {
    let ck = fixture();
    let config = SacConfig::from_json(&ck.metadata()["sac_config"], "fixture").unwrap();
    let mut agent = SacAgent::new(config).unwrap();
    for p in agent.all_params() {
        p.set_value(get(&ck, &format!("init.{}", p.name())).to_device(device));
    }
    let on = |name: &str| get(&ck, name).to_device(device);
    let batch = Batch {
        obs: on("batch.obs"),
        action: on("batch.action"),
        reward: on("batch.reward"),
        next_obs: on("batch.next_obs"),
        not_done: on("batch.not_done"),
    };
    let (noise_next, noise) = (on("noise_next"), on("noise"));
    let host = |t: &Tensor| t.to_device(&Device::Cpu);

    let g = Graph::no_grad();
    let mu = agent.policy(&g, &g.constant(batch.obs.clone()), None).mu;
    close("mu", &host(mu.value()), &get(&ck, "out.mu"), 1e-6, 1e-5);
    close(
        "target_q",
        &host(&agent.critic_target_values(&batch, &noise_next)),
        &get(&ck, "out.target_q"),
        1e-5,
        1e-5,
    );
    let log_pi = agent
        .policy(&g, &g.constant(batch.obs.clone()), Some(&noise))
        .log_pi;
    close(
        "log_pi",
        &host(log_pi.value()),
        &get(&ck, "out.log_pi"),
        1e-5,
        1e-5,
    );

    let m = agent.update_with(&batch, &noise_next, &noise).unwrap();
    for key in ["critic_loss", "actor_loss", "alpha_loss"] {
        close(
            key,
            &Tensor::from_vec(vec![m[key]], &[1]),
            &get(&ck, &format!("out.{key}")),
            1e-6,
            1e-5,
        );
    }
    // Gradients stay on the parameters after the steps: critic loss -> critic, actor loss ->
    // actor (nothing into the critics: they are constants there), temperature loss -> log_alpha.
    bring_to_host(&agent.all_params(), device);
    let trained: Vec<_> = agent
        .all_params()
        .into_iter()
        .filter(|p| !p.name().starts_with("critic_target."))
        .collect();
    check_grads(&trained, &ck);
    check_after(&agent.all_params(), &ck);
    assert_eq!(agent.updates(), 1);
}

/// One update on frames through the agent's encoder copies, `reference` and `finetune`,
/// against PyTorch (fixture: tests/fixtures/make_sac_pixel_fixture.py, which documents it).
#[test]
fn one_pixel_update_matches_pytorch_in_both_encoder_modes() {
    pixel_update_on(&Device::Cpu);
}

/// The same on the wgpu backend: the encoders' convolutions, the critics and the actor train
/// there (the batch's images uploaded).
#[cfg(feature = "wgpu")]
#[test]
fn one_pixel_update_on_wgpu_matches_pytorch_in_both_encoder_modes() {
    pixel_update_on(&gpu());
}

fn pixel_update_on(device: &Device) {
    use snerl_core::model::EncoderConfig;
    use snerl_core::Rng;
    use snerl_sac::{EncoderMode, PixelBatch};

    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/sac_pixel_update.safetensors");
    let ck = Checkpoint::load(&path).expect("run tests/fixtures/make_sac_pixel_fixture.py");
    let frames = get(&ck, "frames"); // [B, K + 1, V, H, W, 3], byte values
    let [b, k1, v, h, w] = [0, 1, 2, 3, 4].map(|i| frames.shape()[i]);
    let images = frames
        .reshape(&[b * k1 * v, h, w, 3])
        .permute(&[0, 3, 1, 2])
        .mul_scalar(1.0 / 255.0);
    let on = |name: &str| get(&ck, name).to_device(device);
    let batch = PixelBatch {
        images: images.to_device(device),
        poses: get(&ck, "poses")
            .reshape(&[b * k1 * v, 16])
            .to_device(device),
        action: on("action"),
        reward: on("reward"),
        not_done: on("not_done"),
    };
    let (noise_next, noise) = (on("noise_next"), on("noise"));
    let encoder: EncoderConfig = serde_json::from_str(&ck.metadata()["encoder_config"]).unwrap();
    for (mode, name) in [
        (EncoderMode::Reference, "reference"),
        (EncoderMode::Finetune, "finetune"),
    ] {
        let mut config = SacConfig::from_json(&ck.metadata()["sac_config"], "fixture").unwrap();
        config.encoder_mode = mode;
        let pretrained = encoder.init("encoder", &mut Rng::new(0));
        let mut agent = SacAgent::with_encoder(config, &pretrained).unwrap();
        for p in agent.all_params() {
            p.set_value(get(&ck, &format!("init.{}", p.name())).to_device(device));
        }
        let m = agent
            .update_with_frames(&batch, &noise_next, &noise)
            .unwrap();
        for key in ["critic_loss", "actor_loss", "alpha_loss"] {
            close(
                &format!("{name} {key}"),
                &Tensor::from_vec(vec![m[key]], &[1]),
                &get(&ck, &format!("{name}.out.{key}")),
                1e-5,
                1e-4,
            );
        }
        for p in agent.all_params() {
            assert_eq!(
                &p.value().device(),
                device,
                "{} stayed on its device",
                p.name()
            );
            close(
                &format!("{name} after {}", p.name()),
                &p.value().to_device(&Device::Cpu),
                &get(&ck, &format!("{name}.after.{}", p.name())),
                1e-5,
                1e-4,
            );
        }
    }
}

/// CURL: the finetune update on random crops of larger frames, then the contrastive step
/// (two Adams on z_a W z_p^T), against PyTorch (same fixture, mode `curl`).
#[test]
fn one_curl_update_matches_pytorch() {
    curl_update_on(&Device::Cpu);
}

/// The same on the wgpu backend (crops gathered on the device).
#[cfg(feature = "wgpu")]
#[test]
fn one_curl_update_on_wgpu_matches_pytorch() {
    curl_update_on(&gpu());
}

fn curl_update_on(device: &Device) {
    use snerl_core::model::EncoderConfig;
    use snerl_core::Rng;
    use snerl_sac::crop::Crops;
    use snerl_sac::{EncoderMode, PixelBatch};

    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/sac_pixel_update.safetensors");
    let ck = Checkpoint::load(&path).expect("run tests/fixtures/make_sac_pixel_fixture.py");
    let frames = get(&ck, "curl.frames");
    let [b, k1, v, h, w] = [0, 1, 2, 3, 4].map(|i| frames.shape()[i]);
    let on = |name: &str| get(&ck, name).to_device(device);
    let batch = PixelBatch {
        images: frames
            .reshape(&[b * k1 * v, h, w, 3])
            .permute(&[0, 3, 1, 2])
            .mul_scalar(1.0 / 255.0)
            .to_device(device),
        poses: get(&ck, "poses")
            .reshape(&[b * k1 * v, 16])
            .to_device(device),
        action: on("action"),
        reward: on("reward"),
        not_done: on("not_done"),
    };
    let corners = |key: &str| -> Vec<(usize, usize)> {
        get(&ck, &format!("curl.crops.{key}"))
            .data()
            .chunks(2)
            .map(|c| (c[0] as usize, c[1] as usize))
            .collect()
    };
    let crops = Crops {
        obs: corners("obs"),
        next: corners("next"),
        positive: corners("positive"),
    };
    let encoder: EncoderConfig = serde_json::from_str(&ck.metadata()["encoder_config"]).unwrap();
    let mut config = SacConfig::from_json(&ck.metadata()["sac_config"], "fixture").unwrap();
    config.encoder_mode = EncoderMode::Finetune;
    config.frame_size = Some([h, w]);
    config.curl = true;
    let mut agent =
        SacAgent::with_encoder(config, &encoder.init("encoder", &mut Rng::new(0))).unwrap();
    for p in agent.all_params() {
        let name = if p.name() == "curl.W" {
            "curl.init.curl.W".to_string()
        } else {
            format!("init.{}", p.name())
        };
        p.set_value(get(&ck, &name).to_device(device));
    }
    let (noise_next, noise) = (on("noise_next"), on("noise"));
    let m = agent
        .update_with_crops(&batch, Some(&crops), &noise_next, &noise)
        .unwrap();
    for key in ["critic_loss", "actor_loss", "alpha_loss", "curl_loss"] {
        close(
            &format!("curl {key}"),
            &Tensor::from_vec(vec![m[key]], &[1]),
            &get(&ck, &format!("curl.out.{key}")),
            1e-5,
            1e-4,
        );
    }
    let names: Vec<String> = agent
        .all_params()
        .iter()
        .map(|p| p.name().to_string())
        .collect();
    assert!(names.contains(&"curl.W".to_string()));
    for p in agent.all_params() {
        assert_eq!(
            &p.value().device(),
            device,
            "{} stayed on its device",
            p.name()
        );
        close(
            &format!("curl after {}", p.name()),
            &p.value().to_device(&Device::Cpu),
            &get(&ck, &format!("curl.after.{}", p.name())),
            1e-5,
            1e-4,
        );
    }
}
