// NeRF's positional encoding of points x [N, D] into out [N, D (inc + 2L)]:
// [x, sin(x), cos(x), sin(2x), cos(2x), ...], one thread per output element.
//
// The builtin sin/cos are only required to be accurate to 2^-11 inside [-pi, pi] (and are
// worse outside, where 2^9 x lands), so they are computed here as Cephes' sinf/cosf do:
// reduction by pi/2 in three parts (Cody-Waite), then minimax polynomials on [-pi/4, pi/4].
// v * 2^k is exact, so the encoding matches the CPU's f32 sin/cos to about one ulp.

struct Params {
    rows: u32,
    dim: u32,
    frequencies: u32,
    include_input: u32,
}

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read_write> out: array<f32>;
@group(0) @binding(2) var<uniform> p: Params;

fn sin_poly(r: f32) -> f32 {
    let z = r * r;
    return r + r * z * (-1.6666654611e-1 + z * (8.3321608736e-3 + z * -1.9515295891e-4));
}

fn cos_poly(r: f32) -> f32 {
    let z = r * r;
    return 1.0 - 0.5 * z + z * z * (4.166664568298827e-2 + z * (-1.388731625493765e-3 + z * 2.443315711809948e-5));
}

// sin(t) when `cosine` is false, else cos(t).
fn trig(t: f32, cosine: bool) -> f32 {
    let q = round(t * 0.63661977236758134);
    let r = ((t - q * 1.5703125) - q * 4.837512969970703125e-4) - q * 7.54978995489188216e-8;
    // cos(t) = sin(t + pi/2): one quadrant on.
    let quadrant = (i32(q) + select(0, 1, cosine)) & 3;
    switch quadrant {
        case 0: { return sin_poly(r); }
        case 1: { return cos_poly(r); }
        case 2: { return -sin_poly(r); }
        default: { return -cos_poly(r); }
    }
}

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let e = (wg.y * groups.x + wg.x) * 256u + li;
    let parts = p.include_input + 2u * p.frequencies;
    let width = p.dim * parts;
    if e >= p.rows * width {
        return;
    }
    let row = e / width;
    let part = (e % width) / p.dim;
    let v = x[row * p.dim + e % p.dim];
    if part < p.include_input {
        out[e] = v;
        return;
    }
    let k = (part - p.include_input) / 2u;
    let cosine = (part - p.include_input) % 2u == 1u;
    out[e] = trig(v * f32(1u << k), cosine);
}
