//! SAC on a 2-D point-mass reaching task: learning (a seeded run reaches the goal where an
//! untrained agent does not) and exact resume (a run interrupted by save/load is bitwise the
//! uninterrupted one).

use snerl_core::components::{Agent, Observation, Transition};
use snerl_core::{Rng, Tensor};
use snerl_sac::testing::FrameStack;
use snerl_sac::{SacAgent, SacConfig};

/// A point in [-1, 1]^2 moved by `0.1 * action`; the goal is random. Frame: [pos, goal - pos].
/// Reward `-|goal - pos|` per step; success: within 0.1 of the goal at the episode's end.
struct PointMass {
    pos: [f32; 2],
    goal: [f32; 2],
    t: usize,
}

const EPISODE: usize = 25;

impl PointMass {
    /// Episode `k` of stream `seed`: a function of (seed, k) alone, so a resumed run can
    /// rebuild it.
    fn reset(seed: u64, k: u64) -> PointMass {
        let mut r = Rng::new(seed).fork(k);
        let mut u = || r.uniform(-0.8, 0.8);
        PointMass {
            pos: [u(), u()],
            goal: [u(), u()],
            t: 0,
        }
    }

    fn frame(&self) -> [f32; 4] {
        [
            self.pos[0],
            self.pos[1],
            self.goal[0] - self.pos[0],
            self.goal[1] - self.pos[1],
        ]
    }

    fn distance(&self) -> f32 {
        ((self.goal[0] - self.pos[0]).powi(2) + (self.goal[1] - self.pos[1]).powi(2)).sqrt()
    }

    /// Returns (reward, episode over).
    fn step(&mut self, a: &[f32]) -> (f32, bool) {
        for (p, a) in self.pos.iter_mut().zip(a) {
            *p = (*p + 0.1 * a.clamp(-1.0, 1.0)).clamp(-1.0, 1.0);
        }
        self.t += 1;
        (-self.distance(), self.t == EPISODE)
    }
}

/// Trains for `episodes` episodes starting at episode `first` (one update per step once due).
fn train(agent: &mut SacAgent, first: u64, episodes: u64) {
    for k in first..first + episodes {
        let mut env = PointMass::reset(7, k);
        let mut fs = FrameStack::new(agent.config.frame_stack, 4);
        let mut obs = fs.reset(&env.frame()).to_vec();
        loop {
            let o = Tensor::from_vec(obs.clone(), &[1, obs.len()]);
            let action = agent.act(&Observation::Vector(&o), false).unwrap();
            for _ in 0..agent.updates_due() {
                agent.update().unwrap();
            }
            let (reward, over) = env.step(action.data());
            let next = fs.push(&env.frame()).to_vec();
            // The time limit is not a terminal state: the critic bootstraps through it.
            let next_t = Tensor::from_slice(&next, &[next.len()]);
            let t = Transition {
                observation: Observation::Vector(&o),
                action: action.data(),
                reward,
                next_observation: Observation::Vector(&next_t),
                terminal: false,
            };
            agent.observe(&t).unwrap();
            obs = next;
            if over {
                break;
            }
        }
    }
}

/// Success rate of the deterministic policy over `n` held-out episodes.
fn success_rate(agent: &mut SacAgent, n: u64) -> f32 {
    let mut wins = 0;
    for k in 0..n {
        let mut env = PointMass::reset(1_000_003, k);
        let mut fs = FrameStack::new(agent.config.frame_stack, 4);
        let mut obs = fs.reset(&env.frame()).to_vec();
        loop {
            let a = agent
                .act(
                    &Observation::Vector(&Tensor::from_vec(obs.clone(), &[1, obs.len()])),
                    true,
                )
                .unwrap();
            let (_, over) = env.step(a.data());
            obs = fs.push(&env.frame()).to_vec();
            if over {
                break;
            }
        }
        wins += (env.distance() < 0.1) as u32;
    }
    wins as f32 / n as f32
}

fn small(seed: u64, hidden: usize, capacity: usize, initial: usize) -> SacConfig {
    SacConfig {
        frame_dim: 4,
        frame_stack: 2,
        action_dim: 2,
        hidden: vec![hidden, hidden],
        replay_capacity: capacity,
        initial_random_steps: initial,
        batch_size: 64,
        seed,
        ..SacConfig::default()
    }
}

#[test]
fn sac_learns_to_reach_the_goal() {
    let mut agent = SacAgent::new(small(0, 64, 100_000, 500)).unwrap();
    let before = success_rate(&mut agent, 20);
    train(&mut agent, 0, 100); // 2,500 steps
    let after = success_rate(&mut agent, 20);
    eprintln!(
        "point mass: success {before:.2} untrained -> {after:.2} after 2500 steps, alpha {:.4}",
        agent.alpha()
    );
    assert!(
        before <= 0.3,
        "the untrained agent already succeeds ({before}): the task is too easy to show learning"
    );
    assert!(
        after >= 0.8,
        "success rate {after} after training, expected >= 0.8"
    );
}

#[test]
fn resume_is_bitwise_the_uninterrupted_run() {
    // Capacity below the run's length, so the ring wraps before and after the save.
    let config = small(3, 16, 100, 50);
    let mut straight = SacAgent::new(config.clone()).unwrap();
    train(&mut straight, 0, 12);

    let mut first = SacAgent::new(config.clone()).unwrap();
    train(&mut first, 0, 6);
    let path = std::env::temp_dir().join(format!(
        "snerl-sac-resume-{}.safetensors",
        std::process::id()
    ));
    first.save(&path).unwrap();
    drop(first);
    // A fresh agent with another initialisation: everything must come from the checkpoint.
    let mut resumed = SacAgent::new(SacConfig { ..config.clone() }).unwrap();
    resumed.load(&path).unwrap();
    train(&mut resumed, 6, 6);

    let (a, ma, _) = straight.state();
    let (b, mb, _) = resumed.state();
    assert_eq!(ma, mb, "counters and metadata");
    assert_eq!(a.len(), b.len());
    for ((na, ta), (nb, tb)) in a.iter().zip(&b) {
        assert_eq!(na, nb);
        assert_eq!(ta.shape(), tb.shape(), "{na}");
        let same = ta
            .data()
            .iter()
            .zip(tb.data())
            .all(|(x, y)| x.to_bits() == y.to_bits());
        assert!(same, "{na} differs after resume");
    }
    assert_eq!(straight.updates(), 300 - 50);

    // Loading under other settings is refused, naming the field.
    let mut other = SacAgent::new(SacConfig { tau: 0.5, ..config }).unwrap();
    let e = other.load(&path).unwrap_err().to_string();
    assert!(e.contains("sac.config") && e.contains("tau"), "{e}");
    std::fs::remove_file(path).unwrap();
}
