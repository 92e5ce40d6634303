//! The WGSL kernels of the wgpu backend, embedded at compile time. Each has one entry point
//! `main` whose bindings are `@group(0) @binding(0..)` in the order [`super::WgpuDevice`]'s
//! dispatch receives them.

/// A compute kernel: a key in a device's pipeline cache.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub(crate) enum Kernel {
    /// `out[i] = f(x[i])`, or `g[i] * f'(x[i])` given `y = f(x)`; bindings: x, y, g, out,
    /// params (uniform).
    Unary,
    /// `out[i] = f(a[ia], b[ib])` with broadcast strides; bindings: a, b, out, info (storage).
    Binary,
    /// Tiled batched `op(a) op(b)`; bindings: a, b, out, params (uniform).
    Matmul,
    /// Along one axis, a thread per line: sum, log-softmax and the softmax backwards;
    /// bindings: x, g, out, params (uniform).
    Lines,
    /// Layer norm over the last axis, a thread per row; bindings: x, w, b, out, stats, params.
    LayerNorm,
    /// Its gradients, a thread per row (dx) or feature (dw, db); bindings: x, w, stats, g,
    /// dx, dw, db, params.
    LayerNormBackward,
    /// One Adam(W) update; bindings: w, g, m, v, w', m', v', params (uniform).
    Adam,
    /// Strided copies, gathers by an index map and segment sums; bindings: x, out, info
    /// (storage).
    Layout,
    /// im2col and its adjoint col2im; bindings: src, out, params (uniform).
    Conv,
    /// Volume compositing: weights, a head's composite, the density gradient; bindings: four
    /// inputs, two outputs, params (uniform).
    Composite,
    /// Sample placement along rays: hierarchical sampling (a thread per ray) and points,
    /// directions and intervals (a thread per sample); bindings: three inputs, three outputs,
    /// params (uniform).
    Samples,
    /// NeRF's positional encoding with accurate sines and cosines; bindings: x, out, params.
    PositionalEncoding,
    /// Images from bytes u8 [n, H, W, 3] to f32 [n, 3, H, W]; bindings: bytes, table, out,
    /// params (uniform).
    Pixels,
}

impl Kernel {
    pub(crate) fn name(self) -> &'static str {
        match self {
            Kernel::Unary => "snerl unary",
            Kernel::Binary => "snerl binary",
            Kernel::Matmul => "snerl matmul",
            Kernel::Lines => "snerl lines",
            Kernel::LayerNorm => "snerl layer norm",
            Kernel::LayerNormBackward => "snerl layer norm backward",
            Kernel::Adam => "snerl adam",
            Kernel::Layout => "snerl layout",
            Kernel::Conv => "snerl conv unfold",
            Kernel::Composite => "snerl composite",
            Kernel::Samples => "snerl sample placement",
            Kernel::PositionalEncoding => "snerl positional encoding",
            Kernel::Pixels => "snerl pixels",
        }
    }

    pub(crate) fn source(self) -> &'static str {
        match self {
            Kernel::Unary => include_str!("unary.wgsl"),
            Kernel::Binary => include_str!("binary.wgsl"),
            Kernel::Matmul => include_str!("matmul.wgsl"),
            Kernel::Lines => include_str!("lines.wgsl"),
            Kernel::LayerNorm => include_str!("layer_norm.wgsl"),
            Kernel::LayerNormBackward => include_str!("layer_norm_backward.wgsl"),
            Kernel::Adam => include_str!("adam.wgsl"),
            Kernel::Layout => include_str!("layout.wgsl"),
            Kernel::Conv => include_str!("conv.wgsl"),
            Kernel::Composite => include_str!("composite.wgsl"),
            Kernel::Samples => include_str!("samples.wgsl"),
            Kernel::PositionalEncoding => include_str!("positional_encoding.wgsl"),
            Kernel::Pixels => include_str!("pixels.wgsl"),
        }
    }
}
