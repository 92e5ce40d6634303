// Sample placement along rays (render/mod.rs has the CPU functions; each thread runs their
// loops in the same order):
//   mode 0  a thread per ray, hierarchical sampling (NeRF's sample_pdf, then merge_sorted):
//           coarse depths a [R, S] (sorted), their compositing weights b [R, S] and uniform
//           draws c [R, N] sorted along each ray -> out0 [R, S + N], the coarse depths and N
//           depths drawn by inverting the piecewise-constant CDF of b[1 .. S-1] over the
//           midpoints of a, in ascending order
//   mode 1  a thread per sample, placement: depths a [R, S], origins b [R, 3], directions
//           c [R, 3] -> points o + t d out0 [R S, 3], unit directions out1 [R S, 3], interval
//           lengths out2 [R, S] (the last one p.far_interval) times the direction's norm

struct Params {
    rays: u32,
    samples: u32,
    draws: u32,
    mode: u32,
    far_interval: f32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<storage, read> a: array<f32>;
@group(0) @binding(1) var<storage, read> b: array<f32>;
@group(0) @binding(2) var<storage, read> c: array<f32>;
@group(0) @binding(3) var<storage, read_write> out0: array<f32>;
@group(0) @binding(4) var<storage, read_write> out1: array<f32>;
@group(0) @binding(5) var<storage, read_write> out2: array<f32>;
@group(0) @binding(6) var<uniform> p: Params;

// Midpoint i of ray r's coarse depths: bin i of the CDF (S - 1 of them).
fn bin(r: u32, i: u32) -> f32 {
    return 0.5 * (a[r * p.samples + i] + a[r * p.samples + i + 1u]);
}

// The weight of bin interval i (0 .. S - 2), padded as the CPU pads it.
fn bin_weight(r: u32, i: u32) -> f32 {
    return b[r * p.samples + 1u + i] + 1e-5;
}

fn hierarchical(r: u32) {
    let s = p.samples;
    let n = p.draws;
    let nb = s - 1u;
    let width = s + n;
    var total = 0.0;
    for (var i = 0u; i + 1u < nb; i++) {
        total += bin_weight(r, i);
    }
    // The draws ascend, so one walk up the CDF finds every draw's interval: `k` counts the
    // CDF's entries <= u (searchsorted right), `c_next` = cdf[k], `c_prev` = cdf[k - 1].
    var k = 0u;
    var c_prev = 0.0;
    var c_next = 0.0;
    // Merged with the coarse depths as they come: `i` coarse depths written so far.
    var i = 0u;
    var o = r * width;
    for (var j = 0u; j < n; j++) {
        let u = c[r * n + j];
        while k < nb && c_next <= u {
            c_prev = c_next;
            k += 1u;
            if k < nb {
                c_next = c_prev + bin_weight(r, k - 1u) / total;
            }
        }
        let below = max(k, 1u) - 1u;
        let above = min(k, nb - 1u);
        let c_below = select(c_prev, c_next, k == 0u);
        let c_above = select(c_below, c_next, k < nb);
        var denom = c_above - c_below;
        if denom < 1e-5 {
            denom = 1.0;
        }
        let t = (u - c_below) / denom;
        let depth = bin(r, below) + t * (bin(r, above) - bin(r, below));
        while i < s && a[r * s + i] <= depth {
            out0[o] = a[r * s + i];
            o += 1u;
            i += 1u;
        }
        out0[o] = depth;
        o += 1u;
    }
    for (; i < s; i++) {
        out0[o] = a[r * s + i];
        o += 1u;
    }
    // Rounding can put a draw at the end of one interval a hair past the next one's start:
    // an insertion pass (linear on a row this close to sorted) makes the row ascend, as the
    // CPU's sort does.
    for (var q = 1u; q < width; q++) {
        let v = out0[r * width + q];
        var at = q;
        while at > 0u && out0[r * width + at - 1u] > v {
            out0[r * width + at] = out0[r * width + at - 1u];
            at -= 1u;
        }
        out0[r * width + at] = v;
    }
}

fn place(e: u32) {
    let r = e / p.samples;
    let i = e % p.samples;
    let d = vec3<f32>(c[r * 3u], c[r * 3u + 1u], c[r * 3u + 2u]);
    let norm = sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
    // The unit direction divides by the norm kept away from zero, as the CPU does.
    let unit = max(norm, 1e-12);
    let t = a[e];
    for (var k = 0u; k < 3u; k++) {
        out0[e * 3u + k] = b[r * 3u + k] + c[r * 3u + k] * t;
        out1[e * 3u + k] = c[r * 3u + k] / unit;
    }
    var len = p.far_interval;
    if i + 1u < p.samples {
        len = a[e + 1u] - t;
    }
    out2[e] = len * norm;
}

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let e = (wg.y * groups.x + wg.x) * 256u + li;
    if p.mode == 0u {
        if e < p.rays {
            hierarchical(e);
        }
    } else if e < p.rays * p.samples {
        place(e);
    }
}
