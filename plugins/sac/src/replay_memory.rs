//! How much memory a pixel replay may take: a capacity that does not fit is an error before
//! training starts, naming the capacity that does.

use snerl_core::{Error, Result};

use crate::conv_cache::CachePrecision;
use crate::pixel_replay::{self, FrameShape};

/// What sets a pixel replay's size.
#[derive(Clone, Copy, Debug)]
pub struct ReplaySize {
    /// Transitions it holds.
    pub capacity: usize,
    pub frame_stack: usize,
    /// Transitions every episode has at least ([`pixel_replay::slots_needed`]).
    pub min_episode_steps: usize,
    /// Its frames' shape.
    pub shape: FrameShape,
    /// Width of a frame's cached convolution features (0: none cached).
    pub features: usize,
    /// The budget in GB; `None`: the memory available now less 4 GB.
    pub memory_gb: Option<f64>,
}

/// Bytes of memory the system has available now (`MemAvailable`), where the platform says.
fn available_memory() -> Option<u64> {
    let info = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = info.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

/// Refuses a pixel replay whose full size exceeds its memory budget (`replay_memory_gb`, or
/// the memory available less 4 GB), naming the capacity that fits; a platform that does not
/// report its available memory is not checked without `replay_memory_gb`. `source` names the
/// config in the error, whose field is `replay_capacity`.
pub fn check_replay_memory(
    size: &ReplaySize,
    precision: CachePrecision,
    source: &str,
) -> Result<()> {
    const RESERVE: u64 = 4_000_000_000;
    let budget = match size.memory_gb {
        Some(gb) => (gb * 1e9) as u64,
        None => match available_memory() {
            Some(bytes) => bytes.saturating_sub(RESERVE),
            None => return Ok(()),
        },
    };
    let (k, l, capacity) = (size.frame_stack, size.min_episode_steps, size.capacity);
    let per_frame = |p: CachePrecision| pixel_replay::frame_bytes(size.shape, size.features, p);
    let needed = |capacity: usize, p: CachePrecision| -> u64 {
        (pixel_replay::slots_needed(capacity, k, l) * per_frame(p)) as u64
    };
    if needed(capacity, precision) <= budget {
        return Ok(());
    }
    // The largest capacity that fits (needed grows with the capacity).
    let fits = |p: CachePrecision| -> usize {
        let (mut lo, mut hi) = (0usize, capacity);
        while lo < hi {
            let mid = (lo + hi).div_ceil(2);
            if needed(mid, p) <= budget {
                lo = mid
            } else {
                hi = mid - 1
            }
        }
        lo
    };
    let gb = |b: u64| b as f64 / 1e9;
    let mut msg = format!(
        "{} transitions need {:.2} GB ({} frame slots x {:.3} MB: images, poses{}) but {:.2} GB is available for the replay buffer (replay_memory_gb, else the available memory less 4 GB): a replay_capacity of at most {} fits",
        capacity,
        gb(needed(capacity, precision)),
        pixel_replay::slots_needed(capacity, k, l),
        per_frame(precision) as f64 / 1e6,
        match precision {
            CachePrecision::None => String::new(),
            p => format!(", {p:?} convolution features").to_lowercase(),
        },
        gb(budget),
        fits(precision),
    );
    if precision == CachePrecision::F32 {
        msg += &format!(" ({} with conv_cache f16)", fits(CachePrecision::F16));
    }
    if l == 1 {
        msg += "; set min_episode_steps to the episode length to need fewer frame slots";
    }
    Err(Error::invalid(source, "replay_capacity", msg))
}
