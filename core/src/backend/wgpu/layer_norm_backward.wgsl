// Gradients of layer norm (layer_norm.wgsl) in the CPU kernel's order (tensor/nn.rs). Threads
// 0..rows each compute one row of dx; threads rows..rows + d each one feature's dw and db,
// summing over the rows in order. xhat = (x - mean) * rs, from the forward's stats.

struct Params {
    rows: u32,
    d: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> w: array<f32>;
@group(0) @binding(2) var<storage, read> stats: array<f32>;
@group(0) @binding(3) var<storage, read> g: array<f32>;
@group(0) @binding(4) var<storage, read_write> dx: array<f32>;
@group(0) @binding(5) var<storage, read_write> dw: array<f32>;
@group(0) @binding(6) var<storage, read_write> db: array<f32>;
@group(0) @binding(7) var<uniform> p: Params;

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let k = (wg.y * groups.x + wg.x) * 256u + li;
    if k < p.rows {
        let base = k * p.d;
        let mu = stats[k];
        let rs = stats[p.rows + k];
        var sum_gw = 0.0;
        var sum_gw_xhat = 0.0;
        for (var i = 0u; i < p.d; i++) {
            let xhat = (x[base + i] - mu) * rs;
            let gw = g[base + i] * w[i];
            sum_gw += gw;
            sum_gw_xhat += gw * xhat;
        }
        let n = f32(p.d);
        for (var i = 0u; i < p.d; i++) {
            let xhat = (x[base + i] - mu) * rs;
            dx[base + i] = rs * (g[base + i] * w[i] - (sum_gw + xhat * sum_gw_xhat) / n);
        }
        return;
    }
    let i = k - p.rows;
    if i >= p.d {
        return;
    }
    var sw = 0.0;
    var sb = 0.0;
    for (var r = 0u; r < p.rows; r++) {
        let xhat = (x[r * p.d + i] - stats[r]) * stats[p.rows + r];
        sw += g[r * p.d + i] * xhat;
        sb += g[r * p.d + i];
    }
    dw[i] = sw;
    db[i] = sb;
}
