// Layer norm over the last axis of x [rows, d], one thread per row, in the CPU kernel's order
// (tensor/nn.rs): mean, then the mean squared deviation, rs = 1 / sqrt(var + eps),
// out = (x - mean) * rs * w + b. stats [2, rows]: the means, then the rs.

struct Params {
    rows: u32,
    d: u32,
    eps: f32,
    _pad: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> w: array<f32>;
@group(0) @binding(2) var<storage, read> b: array<f32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;
@group(0) @binding(4) var<storage, read_write> stats: array<f32>;
@group(0) @binding(5) var<uniform> p: Params;

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let r = (wg.y * groups.x + wg.x) * 256u + li;
    if r >= p.rows {
        return;
    }
    let base = r * p.d;
    let n = f32(p.d);
    var s = 0.0;
    for (var i = 0u; i < p.d; i++) {
        s += x[base + i];
    }
    let mu = s / n;
    var v = 0.0;
    for (var i = 0u; i < p.d; i++) {
        let c = x[base + i] - mu;
        v += c * c;
    }
    let rs = 1.0 / sqrt(v / n + p.eps);
    for (var i = 0u; i < p.d; i++) {
        out[base + i] = (x[base + i] - mu) * rs * w[i] + b[i];
    }
    stats[r] = mu;
    stats[p.rows + r] = rs;
}
