//! Shared by the agents' tests: synthetic episodes of frames (bytes that encode (episode,
//! step), stacked as the environment loop stacks them, fed to any [`Agent`]) and the checks
//! against PyTorch fixtures.
#![allow(dead_code)] // each test crate uses its own part

use snerl_core::checkpoint::Checkpoint;
use snerl_core::components::{Agent, Frames, Observation, Transition};
use snerl_core::{Param, Rng, Tensor};

/// Tensor `name` of a fixture.
pub fn get(ck: &Checkpoint, name: &str) -> Tensor {
    ck.get(name)
        .unwrap_or_else(|| panic!("{}: missing tensor {name}", ck.path().display()))
}

/// `|a - b| <= atol + rtol |b|` everywhere, with a message naming the quantity.
pub fn close(what: &str, a: &Tensor, b: &Tensor, atol: f32, rtol: f32) {
    assert_eq!(a.shape(), b.shape(), "{what}: shape");
    for (i, (x, y)) in a.data().iter().zip(b.data()).enumerate() {
        assert!(
            (x - y).abs() <= atol + rtol * y.abs(),
            "{what}[{i}]: snerl {x}, torch {y}"
        );
    }
}

/// Each parameter's gradient against the fixture's `grad.<name>` (to 1e-6 + 1e-4 relative).
pub fn check_grads(params: &[Param], ck: &Checkpoint) {
    for p in params {
        let grad = p
            .grad()
            .unwrap_or_else(|| panic!("{}: no gradient", p.name()));
        close(
            &format!("grad {}", p.name()),
            &grad,
            &get(ck, &format!("grad.{}", p.name())),
            1e-6,
            1e-4,
        );
    }
}

/// Checks that every parameter stayed on `device` through an update, then brings its value
/// and gradient to the host for the checks against the fixtures.
pub fn bring_to_host(params: &[Param], device: &snerl_core::Device) {
    let host = snerl_core::Device::Cpu;
    for p in params {
        assert_eq!(
            &p.value().device(),
            device,
            "{} stayed on its device",
            p.name()
        );
        p.set_value(p.value().to_device(&host));
        p.set_grad(p.grad().map(|g| g.to_device(&host)));
    }
}

/// Each parameter's value against the fixture's `after.<name>` (to 1e-6 + 1e-5 relative).
pub fn check_after(params: &[Param], ck: &Checkpoint) {
    for p in params {
        close(
            &format!("after {}", p.name()),
            &p.value(),
            &get(ck, &format!("after.{}", p.name())),
            1e-6,
            1e-5,
        );
    }
}

/// One frame: `views` images [size, size, 3] whose bytes encode (episode, step), and poses.
pub fn frame_at(episode: u64, t: u64, views: usize, size: usize) -> (Vec<u8>, Vec<f32>) {
    let mut rng = Rng::new(episode * 1000 + t);
    let images: Vec<u8> = (0..views * size * size * 3)
        .map(|_| rng.uniform(0.0, 255.0) as u8)
        .collect();
    let poses: Vec<f32> = (0..views * 16)
        .map(|i| (i as f32 * 0.1 + t as f32).sin())
        .collect();
    (images, poses)
}

/// The last `k` frames (the episode's first repeated at the start).
pub struct Stack(pub Vec<(Vec<u8>, Vec<f32>)>);

impl Stack {
    pub fn reset(f: (Vec<u8>, Vec<f32>), k: usize) -> Stack {
        Stack(vec![f; k])
    }
    pub fn push(&self, f: (Vec<u8>, Vec<f32>)) -> Stack {
        let mut v = self.0[1..].to_vec();
        v.push(f);
        Stack(v)
    }
    pub fn images(&self) -> Vec<u8> {
        self.0.iter().flat_map(|f| f.0.clone()).collect()
    }
    pub fn poses(&self) -> Vec<f32> {
        self.0.iter().flat_map(|f| f.1.clone()).collect()
    }
}

/// Frames of `views` views of `size` x `size`, stacked `k` deep.
#[derive(Clone, Copy)]
pub struct Episodes {
    pub k: usize,
    pub views: usize,
    pub size: usize,
}

impl Episodes {
    /// Runs episodes `first..first + episodes` of `steps` steps (the last terminal), acting,
    /// updating whenever due and observing as the environment loop does; the reward is the
    /// action's first component.
    pub fn run(&self, agent: &mut dyn Agent, first: u64, episodes: u64, steps: u64) {
        let shape = [1, self.k, self.views, self.size, self.size];
        for ep in first..first + episodes {
            let mut stack = Stack::reset(frame_at(ep, 0, self.views, self.size), self.k);
            for t in 1..=steps {
                let (im, po) = (stack.images(), stack.poses());
                let obs = Observation::Frames(Frames {
                    images: &im,
                    poses: &po,
                    shape,
                });
                let action = agent.act(&obs, false).unwrap();
                for _ in 0..agent.updates_due() {
                    agent.update().unwrap();
                }
                let next = stack.push(frame_at(ep, t, self.views, self.size));
                let (nim, npo) = (next.images(), next.poses());
                let next_obs = Observation::Frames(Frames {
                    images: &nim,
                    poses: &npo,
                    shape,
                });
                agent
                    .observe(&Transition {
                        observation: obs,
                        action: action.data(),
                        reward: action.data()[0],
                        next_observation: next_obs,
                        terminal: t == steps,
                    })
                    .unwrap();
                stack = next;
            }
        }
    }
}
