//! Compute backends other than the host CPU. Each backend provides a device handle (wrapped by
//! [`crate::device::Device`]) and a buffer type (wrapped by [`crate::tensor::Storage`]); tensor
//! ops dispatch on the storage of their operands, so a backend only implements kernels.
//!
//! See `docs/backends.md` for what each backend supports and how to add a kernel.

pub mod wgpu;
