//! Probe: GEMM rates for the trunk's shapes (development aid).
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;
use std::time::Instant;

fn time<F: FnMut()>(mut f: F, reps: usize) -> f64 {
    f();
    let mut best = f64::MAX;
    for _ in 0..reps {
        let t = Instant::now();
        f();
        best = best.min(t.elapsed().as_secs_f64());
    }
    best
}

fn main() {
    let n = 65536;
    let k = 256;
    let o = 256;
    let x: Vec<f32> = (0..n * k).map(|i| ((i % 97) as f32) * 0.01).collect();
    let dz: Vec<f32> = (0..n * o).map(|i| ((i % 89) as f32) * 0.01).collect();
    let w: Vec<f32> = (0..o * k).map(|i| ((i % 83) as f32) * 0.01).collect();
    let flops = 2.0 * n as f64 * k as f64 * o as f64;
    let rep = 4;
    // forward: y = x w^T, big
    let mut y = vec![0f32; n * o];
    let t = time(|| {
        matmul(MatMut::from_row_major_slice_mut(&mut y, n, o), Accum::Replace, MatRef::from_row_major_slice(&x, n, k), MatRef::from_row_major_slice(&w, o, k).transpose(), 1.0, Par::rayon(0));
    }, rep);
    println!("fwd big par: {:.1} GFLOP/s", flops / t / 1e9);
    for rows in [256usize, 1024, 4096] {
        let t = time(|| {
            y.par_chunks_mut(rows * o).enumerate().for_each(|(b, yb)| {
                let r = yb.len() / o;
                matmul(MatMut::from_row_major_slice_mut(yb, r, o), Accum::Replace, MatRef::from_row_major_slice(&x[b * rows * k..(b * rows + r) * k], r, k), MatRef::from_row_major_slice(&w, o, k).transpose(), 1.0, Par::Seq);
            });
        }, rep);
        println!("fwd blocks {rows}: {:.1} GFLOP/s", flops / t / 1e9);
    }
    let wt: Vec<f32> = (0..k * o).map(|i| w[(i % o) * k + i / o]).collect();
    for rows in [128usize, 256, 512, 1024] {
        let t = time(|| {
            y.par_chunks_mut(rows * o).enumerate().for_each(|(b, yb)| {
                let r = yb.len() / o;
                matmul(MatMut::from_row_major_slice_mut(yb, r, o), Accum::Replace, MatRef::from_row_major_slice(&x[b * rows * k..(b * rows + r) * k], r, k), MatRef::from_row_major_slice(&wt, k, o), 1.0, Par::Seq);
            });
        }, rep);
        println!("fwd blocks {rows} (W^T row-major): {:.1} GFLOP/s", flops / t / 1e9);
    }
    // dW = dz^T x : [o, n] x [n, k]
    let mut dw = vec![0f32; o * k];
    let t = time(|| {
        matmul(MatMut::from_row_major_slice_mut(&mut dw, o, k), Accum::Replace, MatRef::from_row_major_slice(&dz, n, o).transpose(), MatRef::from_row_major_slice(&x, n, k), 1.0, Par::rayon(0));
    }, rep);
    println!("dW big par: {:.1} GFLOP/s", flops / t / 1e9);
    for rows in [256usize, 1024, 4096, 16384] {
        let t = time(|| {
            let parts: Vec<Vec<f32>> = (0..2).into_par_iter().map(|h| {
                let mut acc = vec![0f32; o * k];
                let per = n / 2;
                let mut r0 = h * per;
                while r0 < (h + 1) * per {
                    let r = rows.min((h + 1) * per - r0);
                    matmul(MatMut::from_row_major_slice_mut(&mut acc, o, k), Accum::Add, MatRef::from_row_major_slice(&dz[r0 * o..(r0 + r) * o], r, o).transpose(), MatRef::from_row_major_slice(&x[r0 * k..(r0 + r) * k], r, k), 1.0, Par::Seq);
                    r0 += r;
                }
                acc
            }).collect();
            dw.copy_from_slice(&parts[0]);
        }, rep);
        println!("dW 2 halves, blocks {rows}: {:.1} GFLOP/s", flops / t / 1e9);
    }
    // dW via transposed storage: compute dW^T = x^T dz  -> [k, o]
    let t = time(|| {
        matmul(MatMut::from_row_major_slice_mut(&mut dw, k, o), Accum::Replace, MatRef::from_row_major_slice(&x, n, k).transpose(), MatRef::from_row_major_slice(&dz, n, o), 1.0, Par::rayon(0));
    }, rep);
    println!("dW^T big par: {:.1} GFLOP/s", flops / t / 1e9);
    // dX = dz w : [n, o] x [o, k]
    let mut dx = vec![0f32; n * k];
    let t = time(|| {
        matmul(MatMut::from_row_major_slice_mut(&mut dx, n, k), Accum::Replace, MatRef::from_row_major_slice(&dz, n, o), MatRef::from_row_major_slice(&w, o, k), 1.0, Par::rayon(0));
    }, rep);
    println!("dX big par: {:.1} GFLOP/s", flops / t / 1e9);
    for rows in [256usize, 1024, 4096] {
        let t = time(|| {
            dx.par_chunks_mut(rows * k).enumerate().for_each(|(b, xb)| {
                let r = xb.len() / k;
                matmul(MatMut::from_row_major_slice_mut(xb, r, k), Accum::Replace, MatRef::from_row_major_slice(&dz[b * rows * o..(b * rows + r) * o], r, o), MatRef::from_row_major_slice(&w, o, k), 1.0, Par::Seq);
            });
        }, rep);
        println!("dX blocks {rows}: {:.1} GFLOP/s", flops / t / 1e9);
    }
}
