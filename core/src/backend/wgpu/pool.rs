//! Reuse of freed tensor buffers: a training step frees the previous step's activations and
//! gradients and asks for buffers of the same sizes again, so after the first steps it
//! allocates nothing. Creating a wgpu buffer costs a driver allocation (and wgpu zero-fills it
//! before first use); a pooled one is handed back as it was left.
//!
//! Like PyTorch's CUDA caching allocator, the pool keeps what was freed until asked to let
//! it go (`WgpuDevice::empty_pool`, as `torch.cuda.empty_cache`); it never holds more than
//! the peak of what was live at once. Sizes are rounded up to one of four classes per power of
//! two (at most 25% larger than asked), so that shapes which vary a little between steps
//! (rays kept after a crop, a ragged last batch) still find a buffer.

use std::collections::HashMap;
use std::sync::Mutex;

/// Smallest buffer handed out, in bytes: tiny tensors (scalars, biases) share one class.
const MIN_BYTES: u64 = 256;

/// The size class of a request of `bytes`: the next of `2^k * {4, 5, 6, 7} / 4` at or above it
/// (and at least [`MIN_BYTES`]), a multiple of 4 bytes.
pub(super) fn size_class(bytes: u64) -> u64 {
    if bytes <= MIN_BYTES {
        return MIN_BYTES;
    }
    let octave = 63 - bytes.leading_zeros() as u64; // 2^octave <= bytes < 2^(octave + 1)
    let step = 1u64 << (octave - 2);
    bytes.div_ceil(step) * step
}

/// Counters of the pool, cumulative since the device was opened (as `torch.cuda.memory_stats`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PoolStats {
    /// Buffers created from the driver.
    pub created: u64,
    /// Requests served by a freed buffer.
    pub reused: u64,
    /// Freed buffers held for reuse now, and their bytes.
    pub held: u64,
    pub held_bytes: u64,
}

/// Freed buffers by size class.
#[derive(Default)]
pub(super) struct BufferPool {
    state: Mutex<State>,
}

#[derive(Default)]
struct State {
    free: HashMap<u64, Vec<::wgpu::Buffer>>,
    stats: PoolStats,
}

impl BufferPool {
    fn state(&self) -> std::sync::MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A held buffer of class `class`, if any (counted as reused), else `None` (the caller
    /// creates one and reports it with [`BufferPool::created`]).
    pub(super) fn take(&self, class: u64) -> Option<::wgpu::Buffer> {
        let mut s = self.state();
        let buffer = s.free.get_mut(&class)?.pop()?;
        s.stats.reused += 1;
        s.stats.held -= 1;
        s.stats.held_bytes -= class;
        Some(buffer)
    }

    pub(super) fn created(&self) {
        self.state().stats.created += 1;
    }

    /// Holds `buffer` (of its size class) for reuse. Safe while kernels that read it are
    /// still recorded or queued: commands run in the order recorded, and uploads submit the
    /// recorded work before they write.
    pub(super) fn give(&self, buffer: ::wgpu::Buffer) {
        let class = buffer.size();
        let mut s = self.state();
        s.stats.held += 1;
        s.stats.held_bytes += class;
        s.free.entry(class).or_default().push(buffer);
    }

    pub(super) fn stats(&self) -> PoolStats {
        self.state().stats
    }

    /// Drops every held buffer (the driver frees them once no queued work uses them).
    pub(super) fn clear(&self) {
        let mut s = self.state();
        s.free.clear();
        s.stats.held = 0;
        s.stats.held_bytes = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn size_classes_round_up_by_at_most_a_quarter() {
        assert_eq!(size_class(1), MIN_BYTES);
        assert_eq!(size_class(256), 256);
        assert_eq!(size_class(257), 320);
        assert_eq!(size_class(1024), 1024);
        assert_eq!(size_class(1025), 1280);
        assert_eq!(size_class(1 << 30), 1 << 30);
        for bytes in (MIN_BYTES..100_000).step_by(4) {
            let class = size_class(bytes);
            assert!(class >= bytes && class % 4 == 0, "{bytes} -> {class}");
            assert!(class as f64 <= bytes as f64 * 1.25, "{bytes} -> {class}");
            assert_eq!(size_class(class), class, "classes are fixed points");
        }
    }
}
