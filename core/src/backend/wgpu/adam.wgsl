// One Adam(W) update, elementwise, in the CPU kernel's order (optim/adam.rs):
//   w *= decay; g += l2 * w; m = b1 m + (1 - b1) g; v = b2 v + (1 - b2) g^2;
//   w -= step_size * m / (sqrt(v) / bc2_sqrt + eps)

struct Params {
    n: u32,
    beta1: f32,
    beta2: f32,
    eps: f32,
    step_size: f32,
    bc2_sqrt: f32,
    decay: f32,
    l2: f32,
}

@group(0) @binding(0) var<storage, read> w: array<f32>;
@group(0) @binding(1) var<storage, read> g: array<f32>;
@group(0) @binding(2) var<storage, read> m: array<f32>;
@group(0) @binding(3) var<storage, read> v: array<f32>;
@group(0) @binding(4) var<storage, read_write> w_out: array<f32>;
@group(0) @binding(5) var<storage, read_write> m_out: array<f32>;
@group(0) @binding(6) var<storage, read_write> v_out: array<f32>;
@group(0) @binding(7) var<uniform> p: Params;

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let i = (wg.y * groups.x + wg.x) * 256u + li;
    if i >= p.n {
        return;
    }
    let wi = w[i] * p.decay;
    let gi = g[i] + p.l2 * wi;
    let mi = p.beta1 * m[i] + (1.0 - p.beta1) * gi;
    let vi = p.beta2 * v[i] + (1.0 - p.beta2) * gi * gi;
    w_out[i] = wi - p.step_size * mi / (sqrt(vi) / p.bc2_sqrt + p.eps);
    m_out[i] = mi;
    v_out[i] = vi;
}
