// Ops along one axis of a row-major tensor seen as [outer, len, inner]: one thread per line
// (outer * inner lines; line k starts at (k / inner) * len * inner + k % inner, stride inner).
// Each loops over its line in order, as the CPU kernels do (tensor/reduce.rs, tensor/nn.rs).
//   op 0  sum:                   out[k] = sum_l x                      (out: [outer, inner])
//   op 1  log-softmax:           out = (x - max) - log(sum exp(x - max))
//   op 2  log-softmax backward:  out = g - exp(y) * sum_l g            (x holds y)
//   op 3  softmax backward:      out = y * (g - sum_l g * y)           (x holds y)
//   op 4  cumulative sum, op 5 the same from the end, op 6 cumulative product
//   op 7  cumulative product backward: out_i = sum_{j>=i} g_j prod_{k<=j, k!=i} x_k
//   op 8  max, op 9 the index of the first max as f32     (out: [outer, inner])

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
        case 4u, 5u, 6u: {
            var acc = select(0.0, 1.0, p.op == 6u);
            for (var k = 0u; k < p.len; k++) {
                let l = select(k, p.len - 1u - k, p.op == 5u);
                let i = start + l * stride;
                if p.op == 6u {
                    acc *= x[i];
                } else {
                    acc += x[i];
                }
                out[i] = acc;
            }
        }
        case 7u: {
            // The CPU kernel's loop (tensor/scan.rs): products that skip element i, no division.
            var prefix = 1.0;
            for (var l = 0u; l < p.len; l++) {
                var run = prefix;
                var total = g[start + l * stride] * run;
                for (var j = l + 1u; j < p.len; j++) {
                    run *= x[start + j * stride];
                    total += g[start + j * stride] * run;
                }
                out[start + l * stride] = total;
                prefix *= x[start + l * stride];
            }
        }
        case 8u, 9u: {
            var m = x[start];
            var arg = 0u;
            for (var l = 1u; l < p.len; l++) {
                let v = x[start + l * stride];
                if v > m {
                    m = v;
                    arg = l;
                }
            }
            out[k] = select(m, f32(arg), p.op == 9u);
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
