// Volume compositing along rays of S samples (render/composite.rs has the formulas and the
// CPU kernel; each thread runs the CPU loop of its ray in the same order):
//   mode 0  a thread per ray:   w, t [R, S] from raw density a and interval lengths b:
//           alpha_i = 1 - exp(-relu(a_i) b_i), t_i = prod_{j<i} (1 - alpha_j + 1e-10),
//           w_i = t_i alpha_i                                          (out0 = w, out1 = t)
//   mode 1  a thread per (ray, channel) of one head: out0[r, k] = sum_i w_i x_ik
//           + bg (1 - sum_i w_i)                                       (a = w, b = x)
//   mode 2  a thread per ray:   the density gradient out0 [R, S] given G_i (a), t (b),
//           the interval lengths (c) and the raw density (d), accumulated back to front

struct Params {
    rays: u32,
    samples: u32,
    channels: u32,
    mode: u32,
    background: f32,
    eps: f32,
    pad0: u32,
    pad1: u32,
}

@group(0) @binding(0) var<storage, read> a: array<f32>;
@group(0) @binding(1) var<storage, read> b: array<f32>;
@group(0) @binding(2) var<storage, read> c: array<f32>;
@group(0) @binding(3) var<storage, read> d: array<f32>;
@group(0) @binding(4) var<storage, read_write> out0: array<f32>;
@group(0) @binding(5) var<storage, read_write> out1: array<f32>;
@group(0) @binding(6) var<uniform> p: Params;

fn weights(r: u32) {
    var trans = 1.0;
    for (var i = 0u; i < p.samples; i++) {
        let e = r * p.samples + i;
        let alpha = 1.0 - exp(-max(a[e], 0.0) * b[e]);
        out1[e] = trans;
        out0[e] = trans * alpha;
        trans *= 1.0 - alpha + p.eps;
    }
}

fn head(e: u32) {
    let r = e / p.channels;
    let k = e % p.channels;
    var o = 0.0;
    var acc = 0.0;
    for (var i = 0u; i < p.samples; i++) {
        let wi = a[r * p.samples + i];
        o += wi * b[(r * p.samples + i) * p.channels + k];
        acc += wi;
    }
    if p.background != 0.0 {
        o += p.background * (1.0 - acc);
    }
    out0[e] = o;
}

fn density_grad(r: u32) {
    var suffix = 0.0;
    for (var q = 0u; q < p.samples; q++) {
        let k = r * p.samples + (p.samples - 1u - q);
        let sg = d[k];
        let dk = c[k];
        let alpha = 1.0 - exp(-max(sg, 0.0) * dk);
        let dalpha = b[k] * (a[k] - suffix);
        out0[k] = select(0.0, dalpha * dk * exp(-sg * dk), sg > 0.0);
        suffix = a[k] * alpha + (1.0 - alpha + p.eps) * suffix;
    }
}

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let e = (wg.y * groups.x + wg.x) * 256u + li;
    switch p.mode {
        case 0u: {
            if e < p.rays {
                weights(e);
            }
        }
        case 1u: {
            if e < p.rays * p.channels {
                head(e);
            }
        }
        default: {
            if e < p.rays {
                density_grad(e);
            }
        }
    }
}
