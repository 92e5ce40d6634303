//! Allocator tuning for training processes.
//!
//! A training step allocates activations and gradients of tens of megabytes each (64 MB per
//! layer for the NeRF trunk). glibc serves blocks above its mmap threshold (at most 32 MB) with
//! fresh mappings and unmaps them on free, so every step page-faults and zero-fills the same
//! gigabyte again. Raising the mmap threshold keeps freed blocks in the heap for reuse, and
//! trimming is turned off: a step that frees more than the trim threshold at its end hands
//! the memory back to the kernel and faults it in again at the next step (DrQ-v2's update at
//! 128 px frees about 1.6 GB: 400,000 page faults and 5.1 s an update with a 1 GiB trim
//! threshold, 3.7 s with none). The process keeps its peak heap, as a training process
//! would reuse it anyway. This is process-wide allocator policy, so the engine never does it
//! on its own: the host (the Python package on import, a benchmark binary) opts in.

/// Asks glibc to keep freed large blocks for reuse (an mmap threshold of 1 GiB, no trimming).
/// Returns whether the setting was applied (false on other C libraries, where this does
/// nothing).
pub fn retain_freed_memory() -> bool {
    imp::retain_freed_memory()
}

#[cfg(all(target_os = "linux", target_env = "gnu"))]
mod imp {
    extern "C" {
        fn mallopt(param: i32, value: i32) -> i32;
    }
    // From glibc's malloc.h.
    const M_TRIM_THRESHOLD: i32 = -1;
    const M_MMAP_THRESHOLD: i32 = -3;

    pub fn retain_freed_memory() -> bool {
        // SAFETY: mallopt only changes allocator parameters; it is safe to call at any time.
        unsafe {
            // -1: "disables trimming completely" (mallopt(3)).
            mallopt(M_MMAP_THRESHOLD, 1 << 30) == 1 && mallopt(M_TRIM_THRESHOLD, -1) == 1
        }
    }
}

#[cfg(not(all(target_os = "linux", target_env = "gnu")))]
mod imp {
    pub fn retain_freed_memory() -> bool {
        false
    }
}

#[cfg(all(test, target_os = "linux", target_env = "gnu"))]
mod tests {
    #[test]
    fn glibc_accepts_the_thresholds() {
        assert!(super::retain_freed_memory());
    }
}
