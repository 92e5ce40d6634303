// Ops along one axis of a row-major tensor seen as [outer, len, inner]: one thread per line
// (outer * inner lines; line k starts at (k / inner) * len * inner + k % inner, stride inner).
// Each loops over its line in order, as the CPU kernels do (tensor/reduce.rs, tensor/nn.rs).
//   op 0  sum:                   out[k] = sum_l x                      (out: [outer, inner])
//   op 1  log-softmax:           out = (x - max) - log(sum exp(x - max))
//   op 2  log-softmax backward:  out = g - exp(y) * sum_l g            (x holds y)
//   op 3  softmax backward:      out = y * (g - sum_l g * y)           (x holds y)

struct Params {
    outer: u32,
    len: u32,
    inner: u32,
    op: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read> g: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;
@group(0) @binding(3) var<uniform> p: Params;

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let k = (wg.y * groups.x + wg.x) * 256u + li;
    if k >= p.outer * p.inner {
        return;
    }
    let start = (k / p.inner) * p.len * p.inner + k % p.inner;
    let stride = p.inner;
    switch p.op {
        case 0u: {
            var s = 0.0;
            for (var l = 0u; l < p.len; l++) {
                s += x[start + l * stride];
            }
            out[k] = s;
        }
        case 1u: {
            var m = -3.4028235e38;
            for (var l = 0u; l < p.len; l++) {
                m = max(m, x[start + l * stride]);
            }
            var s = 0.0;
            for (var l = 0u; l < p.len; l++) {
                s += exp(x[start + l * stride] - m);
            }
            let log_sum = log(s);
            for (var l = 0u; l < p.len; l++) {
                let i = start + l * stride;
                out[i] = (x[i] - m) - log_sum;
            }
        }
        case 2u: {
            var s = 0.0;
            for (var l = 0u; l < p.len; l++) {
                s += g[start + l * stride];
            }
            for (var l = 0u; l < p.len; l++) {
                let i = start + l * stride;
                out[i] = g[i] - exp(x[i]) * s;
            }
        }
        default: {
            var s = 0.0;
            for (var l = 0u; l < p.len; l++) {
                let i = start + l * stride;
                s += g[i] * x[i];
            }
            for (var l = 0u; l < p.len; l++) {
                let i = start + l * stride;
                out[i] = x[i] * (g[i] - s);
            }
        }
    }
}
