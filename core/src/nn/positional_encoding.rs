//! NeRF's positional encoding (Mildenhall et al. 2020, as in the public NeRF code): the input
//! followed by `sin(2^k x)`, `cos(2^k x)` for k = 0..L-1.

use crate::tensor::Tensor;

/// Encodes points [N, D] as [N, D * (1 + 2L)]: `[x, sin(x), cos(x), sin(2x), cos(2x), ...]`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct PositionalEncoding {
    /// Number of frequencies L (10 for NeRF positions, 4 for directions).
    pub frequencies: usize,
    /// Whether the raw input leads the encoding.
    pub include_input: bool,
}

impl PositionalEncoding {
    pub fn new(frequencies: usize) -> Self {
        PositionalEncoding {
            frequencies,
            include_input: true,
        }
    }

    /// Output width for inputs of width `d`.
    pub fn output_dim(&self, d: usize) -> usize {
        d * (self.include_input as usize + 2 * self.frequencies)
    }

    /// [N, D] -> [N, output_dim(D)]. Positions are data, not parameters: no gradient is needed.
    pub fn encode(&self, x: &Tensor) -> Tensor {
        assert_eq!(
            x.rank(),
            2,
            "positional encoding of shape {:?}: expected [N, D]",
            x.shape()
        );
        let (n, d) = (x.shape()[0], x.shape()[1]);
        let width = self.output_dim(d);
        let mut out = Vec::with_capacity(n * width);
        for row in x.data().chunks(d) {
            if self.include_input {
                out.extend_from_slice(row);
            }
            for k in 0..self.frequencies {
                let f = (1u64 << k) as f32;
                out.extend(row.iter().map(|v| (v * f).sin()));
                out.extend(row.iter().map(|v| (v * f).cos()));
            }
        }
        Tensor::from_vec(out, &[n, width])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nerf_sizes_and_layout() {
        let pe = PositionalEncoding::new(10);
        assert_eq!(pe.output_dim(3), 63);
        assert_eq!(PositionalEncoding::new(4).output_dim(3), 27);
        let y = PositionalEncoding::new(2).encode(&Tensor::from_vec(vec![0.5, 1.0, 2.0], &[1, 3]));
        let expect = [
            0.5,
            1.0,
            2.0,
            0.5f32.sin(),
            1f32.sin(),
            2f32.sin(),
            0.5f32.cos(),
            1f32.cos(),
            2f32.cos(),
            1f32.sin(),
            2f32.sin(),
            4f32.sin(),
            1f32.cos(),
            2f32.cos(),
            4f32.cos(),
        ];
        y.data()
            .iter()
            .zip(expect)
            .for_each(|(a, b)| assert!((a - b).abs() < 1e-6));
    }
}
