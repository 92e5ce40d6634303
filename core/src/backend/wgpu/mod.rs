//! A minimal wgpu backend (Vulkan; Mesa's lavapipe on machines without a GPU).
//!
//! - [`WgpuDevice`]: an adapter, its logical device and queue, and a cache of compiled kernels;
//! - [`GpuBuffer`]: an immutable f32 buffer on a device, with the kernels the tensor ops call
//!   (elementwise unary, broadcasting binary, batched matmul with optional transposes, and
//!   [`LineOp`]s along an axis: sum, log-softmax and the softmax backwards), and the layout
//!   kernels: [`StridedCopy`]s, gathers by an index map and segment sums; the [`Unfold`]
//!   (im2col) of convolutions; volume compositing along [`Rays`]; sample placement along
//!   rays (hierarchical sampling, points, directions, intervals).
//!
//! Freed buffers are pooled by size class and reused (see `pool.rs`): after its first steps a
//! training loop allocates nothing on the device.
//!
//! Kernels are WGSL files next to this module, compiled once per device on first use.

mod buffer;
mod composite;
mod conv;
mod device;
mod kernels;
mod layout;
mod pixels;
mod pool;
mod samples;
mod split;

pub use buffer::{GpuBuffer, LineOp};
pub use composite::Rays;
pub use conv::Unfold;
pub use device::WgpuDevice;
pub use layout::StridedCopy;
pub use pool::PoolStats;
