//! The op kinds every backend implements (CPU kernels in [`crate::tensor`], WGSL kernels in
//! [`crate::backend`]): [`UnaryOp`] and [`BinaryOp`], elementwise functions with their
//! derivatives, and [`Transpose`], how a product reads an operand. Named ops rather than
//! closures let every backend implement the same set and autodiff know each derivative.

/// A unary elementwise function. Named ops (rather than closures) let every backend implement
/// the same set, and let autodiff know each derivative.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UnaryOp {
    Neg,
    Abs,
    Relu,
    Sigmoid,
    Tanh,
    /// `log(1 + exp(x))`, computed without overflow.
    Softplus,
    Exp,
    Log,
    Sqrt,
    /// `x^p` for a constant exponent `p`.
    Pow(f32),
    /// `min(max(x, lo), hi)`.
    Clamp(f32, f32),
    /// `x + c`.
    AddScalar(f32),
    /// `x * c`.
    MulScalar(f32),
}

impl UnaryOp {
    /// The function at one point.
    #[inline(always)]
    pub fn apply(self, x: f32) -> f32 {
        match self {
            UnaryOp::Neg => -x,
            UnaryOp::Abs => x.abs(),
            UnaryOp::Relu => x.max(0.0),
            UnaryOp::Sigmoid => sigmoid(x),
            UnaryOp::Tanh => x.tanh(),
            UnaryOp::Softplus => softplus(x),
            UnaryOp::Exp => x.exp(),
            UnaryOp::Log => x.ln(),
            UnaryOp::Sqrt => x.sqrt(),
            UnaryOp::Pow(p) => x.powf(p),
            UnaryOp::Clamp(lo, hi) => x.max(lo).min(hi),
            UnaryOp::AddScalar(c) => x + c,
            UnaryOp::MulScalar(c) => x * c,
        }
    }

    /// The derivative at `x`, given the output `y = f(x)` (cheaper for sigmoid, tanh, exp, sqrt).
    #[inline(always)]
    pub fn derivative(self, x: f32, y: f32) -> f32 {
        match self {
            UnaryOp::Neg => -1.0,
            UnaryOp::Abs => {
                if x > 0.0 {
                    1.0
                } else if x < 0.0 {
                    -1.0
                } else {
                    0.0
                }
            }
            UnaryOp::Relu => (x > 0.0) as u8 as f32,
            UnaryOp::Sigmoid => y * (1.0 - y),
            UnaryOp::Tanh => 1.0 - y * y,
            UnaryOp::Softplus => sigmoid(x),
            UnaryOp::Exp => y,
            UnaryOp::Log => 1.0 / x,
            UnaryOp::Sqrt => 0.5 / y,
            UnaryOp::Pow(p) => p * x.powf(p - 1.0),
            // PyTorch's convention: the gradient passes where lo <= x <= hi.
            UnaryOp::Clamp(lo, hi) => (x >= lo && x <= hi) as u8 as f32,
            UnaryOp::AddScalar(_) => 1.0,
            UnaryOp::MulScalar(c) => c,
        }
    }
}

#[inline(always)]
pub(crate) fn sigmoid(x: f32) -> f32 {
    if x >= 0.0 {
        1.0 / (1.0 + (-x).exp())
    } else {
        let e = x.exp();
        e / (1.0 + e)
    }
}

#[inline(always)]
pub(crate) fn softplus(x: f32) -> f32 {
    // PyTorch switches to the identity above 20; log1p(exp(-|x|)) + max(x, 0) is exact everywhere.
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// A binary elementwise function, broadcast NumPy-style.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BinaryOp {
    Add,
    Sub,
    Mul,
    Div,
}

impl BinaryOp {
    #[inline(always)]
    pub fn apply(self, a: f32, b: f32) -> f32 {
        match self {
            BinaryOp::Add => a + b,
            BinaryOp::Sub => a - b,
            BinaryOp::Mul => a * b,
            BinaryOp::Div => a / b,
        }
    }
}

/// Whether an operand of a product is read as stored or transposed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Transpose {
    No,
    Yes,
}

impl Transpose {
    /// The shape `(rows, cols)` of an operand stored as `stored`, read this way.
    pub fn dims(self, stored: (usize, usize)) -> (usize, usize) {
        match self {
            Transpose::No => stored,
            Transpose::Yes => (stored.1, stored.0),
        }
    }
}
