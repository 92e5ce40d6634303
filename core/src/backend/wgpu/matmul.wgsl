// Batched row-major matrix product c[z] = op(a[z]) op(b[z]), where op transposes when asked.
// a is stored as (m x k) or, transposed, (k x m) with row length `a_cols`; b as (k x n) or
// (n x k) with row length `b_cols`. Batch z reads a at z * a_batch and b at z * b_batch (0
// when b is shared) and writes c at z * m * n.
//
// Tiling: a 16 x 16 workgroup computes a 64 x 64 block of c, each thread a 4 x 4 register
// block; the k axis is walked in steps of 16 through workgroup-memory tiles of a (64 x 16)
// and b (16 x 64). Out-of-range tile elements load as 0, so any m, n, k works.

struct Params {
    m: u32,
    n: u32,
    k: u32,
    a_cols: u32,
    b_cols: u32,
    ta: u32,
    tb: u32,
    a_batch: u32,
    b_batch: u32,
    // Offsets of this dispatch's first row tile and batch (a large product takes several
    // dispatches when its grid exceeds the per-dimension workgroup limit).
    tile0: u32,
    z0: u32,
    pad: u32,
}

const BM: u32 = 64u;
const BN: u32 = 64u;
const BK: u32 = 16u;

@group(0) @binding(0) var<storage, read> a: array<f32>;
@group(0) @binding(1) var<storage, read> b: array<f32>;
@group(0) @binding(2) var<storage, read_write> c: array<f32>;
@group(0) @binding(3) var<uniform> p: Params;

// k-major tiles: as_t[q * BM + r] = op(a)[row0 + r, k0 + q], bs_t[q * BN + j] = op(b)[k0 + q, col0 + j].
// Stored as vec4 so the inner loop reads a thread's 4 rows (columns) in one load.
var<workgroup> as_t: array<vec4<f32>, 256>;
var<workgroup> bs_t: array<vec4<f32>, 256>;

fn load_a(base: u32, i: u32, q: u32) -> f32 {
    if i >= p.m || q >= p.k {
        return 0.0;
    }
    if p.ta == 0u {
        return a[base + i * p.a_cols + q];
    }
    return a[base + q * p.a_cols + i];
}

fn load_b(base: u32, q: u32, j: u32) -> f32 {
    if q >= p.k || j >= p.n {
        return 0.0;
    }
    if p.tb == 0u {
        return b[base + q * p.b_cols + j];
    }
    return b[base + j * p.b_cols + q];
}

@compute @workgroup_size(16, 16, 1)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(local_invocation_id) lid: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let z = wg.z + p.z0;
    let a_base = z * p.a_batch;
    let b_base = z * p.b_batch;
    let row0 = (wg.y + p.tile0) * BM;
    let col0 = wg.x * BN;
    let tr = lid.y * 4u;
    let tc = lid.x * 4u;

    // Row i of the thread's 4 x 4 block in c_i (vectors, not an indexed array: drivers keep
    // them in registers).
    var c0 = vec4<f32>(0.0);
    var c1 = vec4<f32>(0.0);
    var c2 = vec4<f32>(0.0);
    var c3 = vec4<f32>(0.0);

    for (var k0 = 0u; k0 < p.k; k0 += BK) {
        for (var t = 0u; t < 4u; t++) {
            let e = li + t * 256u;
            // a: consecutive threads walk k when a is stored (m x k), m when transposed, so
            // global reads are contiguous either way.
            var r: u32;
            var q: u32;
            if p.ta == 0u {
                r = e / BK;
                q = e % BK;
            } else {
                q = e / BM;
                r = e % BM;
            }
            as_t[(q * BM + r) / 4u][r % 4u] = load_a(a_base, row0 + r, k0 + q);
            var qb: u32;
            var j: u32;
            if p.tb == 0u {
                qb = e / BN;
                j = e % BN;
            } else {
                j = e / BK;
                qb = e % BK;
            }
            bs_t[(qb * BN + j) / 4u][j % 4u] = load_b(b_base, k0 + qb, col0 + j);
        }
        workgroupBarrier();
        for (var q = 0u; q < BK; q++) {
            let av = as_t[(q * BM + tr) / 4u];
            let bv = bs_t[(q * BN + tc) / 4u];
            c0 += av.x * bv;
            c1 += av.y * bv;
            c2 += av.z * bv;
            c3 += av.w * bv;
        }
        workgroupBarrier();
    }

    let c_base = z * p.m * p.n;
    store_row(c_base, row0 + tr, col0 + tc, c0);
    store_row(c_base, row0 + tr + 1u, col0 + tc, c1);
    store_row(c_base, row0 + tr + 2u, col0 + tc, c2);
    store_row(c_base, row0 + tr + 3u, col0 + tc, c3);
}

fn store_row(base: u32, row: u32, col: u32, v: vec4<f32>) {
    if row >= p.m {
        return;
    }
    let o = base + row * p.n + col;
    if col < p.n {
        c[o] = v.x;
    }
    if col + 1u < p.n {
        c[o + 1u] = v.y;
    }
    if col + 2u < p.n {
        c[o + 2u] = v.z;
    }
    if col + 3u < p.n {
        c[o + 3u] = v.w;
    }
}
