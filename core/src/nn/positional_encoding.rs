//! NeRF's positional encoding (Mildenhall et al. 2020, as in the public NeRF code): the input
//! followed by `sin(2^k x)`, `cos(2^k x)` for k = 0..L-1.

use rayon::prelude::*;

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
        #[cfg(feature = "wgpu")]
        if let Some(b) = x.gpu_buffer() {
            let out = b.positional_encoding(n, d, self.frequencies, self.include_input);
            return Tensor::from_gpu(out, &[n, width]);
        }
        let mut out = vec![0.0f32; n * width];
        if width == 0 {
            return Tensor::from_vec(out, &[n, width]);
        }
        // Rows in parallel: the paper-size trunk encodes 65,536 points (3.9 M sines and
        // cosines) a step.
        const ROWS_PER_TASK: usize = 1024;
        out.par_chunks_mut(ROWS_PER_TASK * width)
            .zip(x.data().par_chunks(ROWS_PER_TASK * d))
            .for_each(|(out, x)| {
                for (o, row) in out.chunks_mut(width).zip(x.chunks(d)) {
                    self.encode_row(row, o);
                }
            });
        Tensor::from_vec(out, &[n, width])
    }

    /// One point `x` [D] into `out` [output_dim(D)].
    fn encode_row(&self, x: &[f32], out: &mut [f32]) {
        let d = x.len();
        let mut parts = out.chunks_mut(d);
        if self.include_input {
            parts
                .next()
                .expect("output holds the input")
                .copy_from_slice(x);
        }
        for k in 0..self.frequencies {
            let f = (1u64 << k) as f32;
            let sin = parts.next().expect("output holds each sine");
            sin.iter_mut().zip(x).for_each(|(o, v)| *o = (v * f).sin());
            let cos = parts.next().expect("output holds each cosine");
            cos.iter_mut().zip(x).for_each(|(o, v)| *o = (v * f).cos());
        }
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

    #[test]
    fn rows_split_across_tasks_are_encoded_exactly_like_one_row() {
        let n = 2500; // more than two parallel tasks, the last one partial
        let x = Tensor::from_vec(
            (0..n * 3).map(|i| (i as f32 * 0.37).sin() * 2.0).collect(),
            &[n, 3],
        );
        let pe = PositionalEncoding::new(10);
        let all = pe.encode(&x);
        for i in [0, 1023, 1024, 2047, 2048, n - 1] {
            let row = pe.encode(&Tensor::from_vec(
                x.data()[i * 3..i * 3 + 3].to_vec(),
                &[1, 3],
            ));
            assert_eq!(&all.data()[i * 63..(i + 1) * 63], row.data(), "row {i}");
        }
        assert_eq!(
            all.data()[5 * 63 + 3 + 2 * 3 * 3 + 1],
            (x.data()[5 * 3 + 1] * 8.0).sin(),
            "sin(2^3 x) of row 5, coordinate 1"
        );
    }
}
