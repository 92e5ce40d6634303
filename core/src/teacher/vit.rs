//! The DINO ViT (timm / facebookresearch-dino layout) as a frozen, forward-only network on the
//! engine's tensor ops, with the DINO ViT extractor's changes: a configurable patch stride
//! (overlapping patches) and position embeddings resampled to the token grid.

use std::collections::BTreeMap;
use std::path::Path;

use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use super::gelu::gelu;
use super::interp::{bicubic_grid, Ratio};
use crate::error::{Error, Result};
use crate::rng::Rng;
use crate::tensor::{faer_gemm, Activation, Conv2dGeometry, Tensor};

/// Sizes of a ViT.
#[derive(Clone, Debug, PartialEq)]
pub struct VitArch {
    /// Preset name (`dino_vits8`, `dino_vits16`, `tiny`) or `custom`.
    pub name: String,
    /// Patch side `p` (the patch-embedding kernel).
    pub patch: usize,
    /// Token width `D`.
    pub embed_dim: usize,
    /// Number of blocks.
    pub depth: usize,
    /// Attention heads (`D` must divide by it).
    pub heads: usize,
    /// Hidden width of the MLPs.
    pub mlp_hidden: usize,
    /// Side of the position-embedding grid the weights were trained with (224 / p).
    pub pos_grid: usize,
    /// The Hugging Face repository holding timm's weights, if any.
    pub hf_repo: Option<String>,
}

impl VitArch {
    /// A preset by name: `dino_vits8` (ViT-S/8), `dino_vits16` (ViT-S/16), or `tiny`
    /// (embed 32, 2 heads, 2 blocks, patch 8, 4x4 position grid: the test network).
    pub fn preset(name: &str) -> Result<VitArch> {
        let (patch, embed_dim, depth, heads, mlp_hidden, pos_grid, repo) = match name {
            "dino_vits8" | "vit_small_patch8_224.dino" => (
                8,
                384,
                12,
                6,
                1536,
                28,
                Some("timm/vit_small_patch8_224.dino"),
            ),
            "dino_vits16" | "vit_small_patch16_224.dino" => (
                16,
                384,
                12,
                6,
                1536,
                14,
                Some("timm/vit_small_patch16_224.dino"),
            ),
            "tiny" => (8, 32, 2, 2, 128, 4, None),
            _ => {
                return Err(Error::Unsupported(format!(
                    "unknown ViT arch {name:?}: expected dino_vits8, dino_vits16 or tiny"
                )))
            }
        };
        let name = name
            .replace("vit_small_patch8_224.dino", "dino_vits8")
            .replace("vit_small_patch16_224.dino", "dino_vits16");
        Ok(VitArch {
            name,
            patch,
            embed_dim,
            depth,
            heads,
            mlp_hidden,
            pos_grid,
            hf_repo: repo.map(String::from),
        })
    }

    /// Width of one head.
    pub fn head_dim(&self) -> usize {
        self.embed_dim / self.heads
    }

    /// Names and shapes of every tensor the forward pass reads, in timm's naming.
    pub fn expected_tensors(&self) -> Vec<(String, Vec<usize>)> {
        let (d, p, h) = (self.embed_dim, self.patch, self.mlp_hidden);
        let mut v = vec![
            ("cls_token".to_string(), vec![1, 1, d]),
            (
                "pos_embed".to_string(),
                vec![1, 1 + self.pos_grid * self.pos_grid, d],
            ),
            ("patch_embed.proj.weight".to_string(), vec![d, 3, p, p]),
            ("patch_embed.proj.bias".to_string(), vec![d]),
        ];
        for i in 0..self.depth {
            let b = |s: &str| format!("blocks.{i}.{s}");
            v.extend([
                (b("norm1.weight"), vec![d]),
                (b("norm1.bias"), vec![d]),
                (b("attn.qkv.weight"), vec![3 * d, d]),
                (b("attn.qkv.bias"), vec![3 * d]),
                (b("attn.proj.weight"), vec![d, d]),
                (b("attn.proj.bias"), vec![d]),
                (b("norm2.weight"), vec![d]),
                (b("norm2.bias"), vec![d]),
                (b("mlp.fc1.weight"), vec![h, d]),
                (b("mlp.fc1.bias"), vec![h]),
                (b("mlp.fc2.weight"), vec![d, h]),
                (b("mlp.fc2.bias"), vec![d]),
            ]);
        }
        v
    }
}

/// What is read out of the network (the extractor's facets).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Facet {
    /// Attention queries of block `layer` (input: its first layer norm's output).
    Query,
    /// Attention keys of block `layer` (SNeRL's choice, with the last block).
    Key,
    /// Attention values of block `layer`.
    Value,
    /// Output tokens of block `layer` (before the final norm).
    Token,
}

impl Facet {
    pub fn parse(s: &str) -> Result<Facet> {
        match s {
            "query" => Ok(Facet::Query),
            "key" => Ok(Facet::Key),
            "value" => Ok(Facet::Value),
            "token" => Ok(Facet::Token),
            _ => Err(Error::Unsupported(format!(
                "unknown facet {s:?}: expected key, query, value or token"
            ))),
        }
    }
    pub fn name(self) -> &'static str {
        match self {
            Facet::Query => "query",
            Facet::Key => "key",
            Facet::Value => "value",
            Facet::Token => "token",
        }
    }
    /// Which third of the qkv projection holds this facet (None for tokens).
    fn qkv_index(self) -> Option<usize> {
        match self {
            Facet::Query => Some(0),
            Facet::Key => Some(1),
            Facet::Value => Some(2),
            Facet::Token => None,
        }
    }
}

/// How position embeddings are resampled to a token grid that differs from `pos_grid`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PosInterp {
    /// The DINO extractor's (and DINO's own) `interpolate_pos_encoding`: bicubic with scale
    /// factor `(grid + 0.1) / pos_grid` and `recompute_scale_factor=False`; the embeddings are
    /// used as they are when the token count matches and the image is square.
    Extractor,
    /// Bicubic to the grid size (`ratio = pos_grid / grid`), timm's `resample_abs_pos_embed`
    /// with `antialias=False`.
    Size,
}

/// One transformer block's weights.
#[derive(Clone, Debug)]
struct Block {
    norm1: (Tensor, Tensor),
    qkv: (Tensor, Tensor),
    proj: (Tensor, Tensor),
    norm2: (Tensor, Tensor),
    fc1: (Tensor, Tensor),
    fc2: (Tensor, Tensor),
}

/// A ViT with its weights, frozen.
#[derive(Clone, Debug)]
pub struct Vit {
    arch: VitArch,
    cls_token: Tensor,
    pos_embed: Tensor,
    patch: (Tensor, Tensor),
    blocks: Vec<Block>,
}

/// Layer-norm epsilon of timm's and DINO's ViTs.
const LN_EPS: f32 = 1e-6;

impl Vit {
    /// Reads weights in timm's layout from `path`; every tensor the forward pass reads must be
    /// present with its shape for `arch` (other tensors, e.g. `norm.*` or a head, are ignored).
    pub fn load(path: &Path, arch: VitArch) -> Result<Vit> {
        let tensors = super::weights::read_f32_tensors(path)?;
        Vit::from_tensors(&tensors, arch, path)
    }

    /// Builds a ViT from named tensors (`path` is named in errors).
    pub fn from_tensors(
        tensors: &BTreeMap<String, Tensor>,
        arch: VitArch,
        path: &Path,
    ) -> Result<Vit> {
        for (name, shape) in arch.expected_tensors() {
            let t = tensors.get(&name).ok_or_else(|| {
                Error::invalid(
                    path,
                    &name,
                    format!(
                        "missing tensor (expected shape {shape:?} for arch {})",
                        arch.name
                    ),
                )
            })?;
            if t.shape() != shape.as_slice() {
                return Err(Error::invalid(
                    path,
                    &name,
                    format!(
                        "shape {:?}, expected {shape:?} for arch {}",
                        t.shape(),
                        arch.name
                    ),
                ));
            }
        }
        let get = |n: &str| tensors[n].clone();
        let pair = |i: usize, n: &str| {
            (
                get(&format!("blocks.{i}.{n}.weight")),
                get(&format!("blocks.{i}.{n}.bias")),
            )
        };
        let blocks = (0..arch.depth)
            .map(|i| Block {
                norm1: pair(i, "norm1"),
                qkv: pair(i, "attn.qkv"),
                proj: pair(i, "attn.proj"),
                norm2: pair(i, "norm2"),
                fc1: pair(i, "mlp.fc1"),
                fc2: pair(i, "mlp.fc2"),
            })
            .collect();
        Ok(Vit {
            cls_token: get("cls_token"),
            pos_embed: get("pos_embed"),
            patch: (get("patch_embed.proj.weight"), get("patch_embed.proj.bias")),
            blocks,
            arch,
        })
    }

    /// Random weights of the right sizes (for timing and tests without a weights file):
    /// normal(0, 0.02) matrices and embeddings, zero biases, unit layer-norm scales.
    pub fn random(arch: VitArch, seed: u64) -> Vit {
        let mut rng = Rng::new(seed);
        let tensors: BTreeMap<String, Tensor> = arch
            .expected_tensors()
            .into_iter()
            .map(|(name, shape)| {
                let t = if name.contains("norm") && name.ends_with("weight") {
                    Tensor::ones(&shape)
                } else if name.ends_with("bias") {
                    Tensor::zeros(&shape)
                } else {
                    rng.normal_tensor(&shape, 0.0, 0.02)
                };
                (name, t)
            })
            .collect();
        Vit::from_tensors(&tensors, arch, Path::new("<random>"))
            .expect("shapes agree by construction")
    }

    pub fn arch(&self) -> &VitArch {
        &self.arch
    }

    /// Token grid `(gh, gw)` for an `h x w` image with patch stride `stride`.
    pub fn grid(&self, h: usize, w: usize, stride: usize) -> (usize, usize) {
        let p = self.arch.patch;
        (
            1 + (h.saturating_sub(p)) / stride,
            1 + (w.saturating_sub(p)) / stride,
        )
    }

    /// Position embeddings `[1 + gh*gw, D]` for a `gh x gw` grid of an `h x w` image.
    pub fn pos_embed_for(
        &self,
        (gh, gw): (usize, usize),
        (h, w): (usize, usize),
        interp: PosInterp,
    ) -> Tensor {
        let (m, d) = (self.arch.pos_grid, self.arch.embed_dim);
        let pe = self.pos_embed.reshape(&[1 + m * m, d]);
        let unchanged = match interp {
            PosInterp::Extractor => gh * gw == m * m && h == w,
            PosInterp::Size => gh == m && gw == m,
        };
        if unchanged {
            return pe;
        }
        let (ry, rx) = match interp {
            PosInterp::Extractor => (
                Ratio::Scale((gh as f64 + 0.1) / m as f64),
                Ratio::Scale((gw as f64 + 0.1) / m as f64),
            ),
            PosInterp::Size => (Ratio::Size, Ratio::Size),
        };
        let grid = bicubic_grid(&pe.data()[d..], (m, m, d), (gh, gw), ry, rx);
        let mut out = pe.data()[..d].to_vec();
        out.extend(grid);
        Tensor::from_vec(out, &[1 + gh * gw, d])
    }

    /// Features of normalised images `x` [B, 3, H, W]: `facet` of block `layer` with patch
    /// stride `stride` -> [B, gh, gw, D] (cls token dropped). For key/query/value the channel
    /// order is the extractor's: channel `j * heads + h` holds dimension `j` of head `h`.
    pub fn features(
        &self,
        x: &Tensor,
        stride: usize,
        facet: Facet,
        layer: usize,
        interp: PosInterp,
    ) -> Result<Tensor> {
        self.check_input(x, stride, layer)?;
        let (b, h, w) = (x.shape()[0], x.shape()[2], x.shape()[3]);
        let (gh, gw) = self.grid(h, w, stride);
        let t = 1 + gh * gw;
        let mut tokens = self.embed(x, stride, (gh, gw), interp);
        for blk in &self.blocks[..layer] {
            tokens = self.block(blk, &tokens, b, t);
        }
        let last = &self.blocks[layer];
        let out = match facet.qkv_index() {
            None => self.block(last, &tokens, b, t),
            Some(which) => {
                let (n1, _) = tokens.layer_norm(&last.norm1.0, &last.norm1.1, LN_EPS);
                let qkv = Tensor::linear(
                    &[&n1],
                    &[&last.qkv.0],
                    Some(&last.qkv.1),
                    Activation::Identity,
                );
                self.qkv_facet(&qkv, which, b, t)
            }
        };
        // Drop the cls token: rows 1.. of every image.
        let d = self.arch.embed_dim;
        let data = out.data();
        let mut grid = Vec::with_capacity(b * gh * gw * d);
        for n in 0..b {
            grid.extend_from_slice(&data[(n * t + 1) * d..(n + 1) * t * d]);
        }
        Ok(Tensor::from_vec(grid, &[b, gh, gw, d]))
    }

    fn check_input(&self, x: &Tensor, stride: usize, layer: usize) -> Result<()> {
        let p = self.arch.patch;
        let bad = |m: String| Err(Error::Unsupported(format!("ViT {}: {m}", self.arch.name)));
        if x.rank() != 4 || x.shape()[1] != 3 {
            return bad(format!("images must be [B, 3, H, W], got {:?}", x.shape()));
        }
        if stride == 0 || p % stride != 0 {
            return bad(format!("stride {stride} must divide the patch size {p}"));
        }
        if x.shape()[2] < p || x.shape()[3] < p {
            return bad(format!(
                "image {}x{} smaller than a patch ({p})",
                x.shape()[2],
                x.shape()[3]
            ));
        }
        if layer >= self.arch.depth {
            return bad(format!(
                "layer {layer} out of range: the network has blocks 0..{}",
                self.arch.depth - 1
            ));
        }
        Ok(())
    }

    /// Patch embedding, cls token and position embeddings -> tokens [B*T, D].
    fn embed(
        &self,
        x: &Tensor,
        stride: usize,
        (gh, gw): (usize, usize),
        interp: PosInterp,
    ) -> Tensor {
        let (b, d) = (x.shape()[0], self.arch.embed_dim);
        let patches = x.conv2d(
            &self.patch.0,
            Some(&self.patch.1),
            Conv2dGeometry { stride, padding: 0 },
        );
        let patches = patches.reshape(&[b, d, gh * gw]).permute(&[0, 2, 1]);
        let cls = self.cls_token.broadcast_to(&[b, 1, d]);
        let tokens = Tensor::concat(&[&cls, &patches], 1);
        let pos = self.pos_embed_for((gh, gw), (x.shape()[2], x.shape()[3]), interp);
        tokens.add(&pos).reshape(&[b * (1 + gh * gw), d])
    }

    /// One pre-norm block: `x + attn(norm1 x)`, then `+ mlp(norm2 .)`, on tokens [B*T, D].
    fn block(&self, blk: &Block, x: &Tensor, b: usize, t: usize) -> Tensor {
        let (n1, _) = x.layer_norm(&blk.norm1.0, &blk.norm1.1, LN_EPS);
        let qkv = Tensor::linear(
            &[&n1],
            &[&blk.qkv.0],
            Some(&blk.qkv.1),
            Activation::Identity,
        );
        let att = attention(qkv.data(), b, t, self.arch.heads, self.arch.head_dim());
        let att = Tensor::from_vec(att, &[b * t, self.arch.embed_dim]);
        let x = x.add(&Tensor::linear(
            &[&att],
            &[&blk.proj.0],
            Some(&blk.proj.1),
            Activation::Identity,
        ));
        let (n2, _) = x.layer_norm(&blk.norm2.0, &blk.norm2.1, LN_EPS);
        let hidden = gelu(&Tensor::linear(
            &[&n2],
            &[&blk.fc1.0],
            Some(&blk.fc1.1),
            Activation::Identity,
        ));
        x.add(&Tensor::linear(
            &[&hidden],
            &[&blk.fc2.0],
            Some(&blk.fc2.1),
            Activation::Identity,
        ))
    }

    /// One third of qkv [B*T, 3D] in the extractor's descriptor order: [B*T, D] with channel
    /// `j * heads + h` = dimension `j` of head `h` (its `permute(0, 2, 3, 1).flatten(-2)`).
    fn qkv_facet(&self, qkv: &Tensor, which: usize, b: usize, t: usize) -> Tensor {
        let (d, heads, hd) = (self.arch.embed_dim, self.arch.heads, self.arch.head_dim());
        let q = qkv.data();
        let mut out = vec![0.0f32; b * t * d];
        out.par_chunks_mut(d).enumerate().for_each(|(row, o)| {
            let src = &q[row * 3 * d + which * d..row * 3 * d + (which + 1) * d];
            for h in 0..heads {
                for j in 0..hd {
                    o[j * heads + h] = src[h * hd + j];
                }
            }
        });
        Tensor::from_vec(out, &[b * t, d])
    }
}

/// Multi-head self-attention `softmax(q k^T / sqrt(hd)) v` read straight out of qkv
/// [B*T, 3D] (timm's column order: (q|k|v, head, j)) -> [B*T, D] with heads concatenated.
/// One task per (image, head), each with sequential GEMMs and its own T x T score matrix.
fn attention(qkv: &[f32], b: usize, t: usize, heads: usize, hd: usize) -> Vec<f32> {
    let d = heads * hd;
    let scale = 1.0 / (hd as f32).sqrt();
    let per_head: Vec<Vec<f32>> = (0..b * heads)
        .into_par_iter()
        .map(|task| {
            let (n, h) = (task / heads, task % heads);
            let view = |which: usize| {
                let start = n * t * 3 * d + which * d + h * hd;
                MatRef::from_row_major_slice_with_stride(&qkv[start..], t, hd, 3 * d)
            };
            let mut scores = vec![0.0f32; t * t];
            let s = MatMut::from_row_major_slice_mut(&mut scores, t, t);
            faer_gemm(
                s,
                Accum::Replace,
                view(0),
                view(1).transpose(),
                scale,
                Par::Seq,
            );
            softmax_rows(&mut scores, t);
            let mut o = vec![0.0f32; t * hd];
            let om = MatMut::from_row_major_slice_mut(&mut o, t, hd);
            faer_gemm(
                om,
                Accum::Replace,
                MatRef::from_row_major_slice(&scores, t, t),
                view(2),
                1.0f32,
                Par::Seq,
            );
            o
        })
        .collect();
    let mut out = vec![0.0f32; b * t * d];
    for (task, o) in per_head.iter().enumerate() {
        let (n, h) = (task / heads, task % heads);
        for (r, row) in o.chunks_exact(hd).enumerate() {
            let at = (n * t + r) * d + h * hd;
            out[at..at + hd].copy_from_slice(row);
        }
    }
    out
}

/// Stable softmax of each row (length `len`) in place. The exponentials and the sum are
/// separate loops, and the sum keeps 16 partial sums, so both vectorise.
fn softmax_rows(x: &mut [f32], len: usize) {
    for row in x.chunks_exact_mut(len) {
        let m = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        row.iter_mut()
            .for_each(|v| *v = super::fastexp::exp(*v - m));
        let mut lanes = [0.0f32; 16];
        let mut chunks = row.chunks_exact(16);
        for c in &mut chunks {
            lanes.iter_mut().zip(c).for_each(|(l, v)| *l += v);
        }
        let sum = lanes.iter().sum::<f32>() + chunks.remainder().iter().sum::<f32>();
        let inv = 1.0 / sum;
        row.iter_mut().for_each(|v| *v *= inv);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Plain attention through the generic tensor ops, for comparison.
    fn attention_reference(qkv: &Tensor, b: usize, t: usize, heads: usize, hd: usize) -> Tensor {
        let d = heads * hd;
        let p = qkv.reshape(&[b, t, 3, heads, hd]).permute(&[2, 0, 3, 1, 4]);
        let part = |i: usize| p.slice(0, i, i + 1).reshape(&[b, heads, t, hd]);
        let (q, k, v) = (part(0), part(1), part(2));
        let s = q
            .matmul(&k.transpose(-1, -2))
            .mul_scalar(1.0 / (hd as f32).sqrt())
            .softmax(-1);
        s.matmul(&v).permute(&[0, 2, 1, 3]).reshape(&[b * t, d])
    }

    #[test]
    fn fused_attention_matches_tensor_ops() {
        let (b, t, heads, hd) = (2, 9, 3, 4);
        let qkv = Rng::new(1).normal_tensor(&[b * t, 3 * heads * hd], 0.0, 1.0);
        let ours = Tensor::from_vec(attention(qkv.data(), b, t, heads, hd), &[b * t, heads * hd]);
        let reference = attention_reference(&qkv, b, t, heads, hd);
        assert!(ours.max_abs_diff(&reference) < 1e-5);
    }

    #[test]
    fn grid_and_shapes_of_every_facet() {
        let vit = Vit::random(VitArch::preset("tiny").unwrap(), 0);
        assert_eq!(vit.grid(32, 32, 4), (7, 7));
        assert_eq!(vit.grid(128, 128, 4), (31, 31));
        let x = Rng::new(2).normal_tensor(&[2, 3, 32, 40], 0.0, 1.0);
        for facet in [Facet::Key, Facet::Query, Facet::Value, Facet::Token] {
            let f = vit.features(&x, 4, facet, 1, PosInterp::Extractor).unwrap();
            assert_eq!(f.shape(), &[2, 7, 9, 32]);
            assert!(f.data().iter().all(|v| v.is_finite()));
        }
        let e = vit
            .features(&x, 3, Facet::Key, 1, PosInterp::Extractor)
            .unwrap_err()
            .to_string();
        assert!(e.contains("stride 3 must divide the patch size 8"), "{e}");
        let e = vit
            .features(&x, 4, Facet::Key, 2, PosInterp::Extractor)
            .unwrap_err()
            .to_string();
        assert!(e.contains("layer 2 out of range"), "{e}");
    }

    #[test]
    fn images_are_processed_independently() {
        let vit = Vit::random(VitArch::preset("tiny").unwrap(), 3);
        let x = Rng::new(4).normal_tensor(&[2, 3, 16, 16], 0.0, 1.0);
        let both = vit
            .features(&x, 8, Facet::Key, 1, PosInterp::Extractor)
            .unwrap();
        let second = vit
            .features(&x.slice(0, 1, 2), 8, Facet::Key, 1, PosInterp::Extractor)
            .unwrap();
        assert!(both.slice(0, 1, 2).max_abs_diff(&second) < 1e-5);
    }

    #[test]
    fn wrong_weights_are_named() {
        let arch = VitArch::preset("tiny").unwrap();
        let vit = Vit::random(arch.clone(), 0);
        let mut tensors = BTreeMap::new();
        tensors.insert("cls_token".to_string(), vit.cls_token.clone());
        let e = Vit::from_tensors(&tensors, arch.clone(), Path::new("w.safetensors"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("w.safetensors: pos_embed: missing tensor (expected shape [1, 17, 32]"),
            "{e}"
        );
        tensors.insert("pos_embed".to_string(), Tensor::zeros(&[1, 10, 32]));
        let e = Vit::from_tensors(&tensors, arch, Path::new("w.safetensors"))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("pos_embed: shape [1, 10, 32], expected [1, 17, 32]"),
            "{e}"
        );
    }
}
