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
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

const BM: u32 = 64u;
const BN: u32 = 64u;
const BK: u32 = 16u;

@group(0) @binding(0) var<storage, read> a: array<f32>;
@group(0) @binding(1) var<storage, read> b: array<f32>;
@group(0) @binding(2) var<storage, read_write> c: array<f32>;
@group(0) @binding(3) var<uniform> p: Params;

// k-major tiles: as_t[q * BM + r] = op(a)[row0 + r, k0 + q], bs_t[q * BN + j] = op(b)[k0 + q, col0 + j].
var<workgroup> as_t: array<f32, 1024>;
var<workgroup> bs_t: array<f32, 1024>;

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
    let z = wg.z;
    let a_base = z * p.a_batch;
    let b_base = z * p.b_batch;
    let row0 = wg.y * BM;
    let col0 = wg.x * BN;
    let tr = lid.y * 4u;
    let tc = lid.x * 4u;

    var acc: array<f32, 16>;
    for (var i = 0u; i < 16u; i++) {
        acc[i] = 0.0;
    }
    var av: array<f32, 4>;
    var bv: array<f32, 4>;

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
            as_t[q * BM + r] = load_a(a_base, row0 + r, k0 + q);
            var qb: u32;
            var j: u32;
            if p.tb == 0u {
                qb = e / BN;
                j = e % BN;
            } else {
                j = e / BK;
                qb = e % BK;
            }
            bs_t[qb * BN + j] = load_b(b_base, k0 + qb, col0 + j);
        }
        workgroupBarrier();
        for (var q = 0u; q < BK; q++) {
            for (var i = 0u; i < 4u; i++) {
                av[i] = as_t[q * BM + tr + i];
                bv[i] = bs_t[q * BN + tc + i];
            }
            for (var i = 0u; i < 4u; i++) {
                for (var j = 0u; j < 4u; j++) {
                    acc[i * 4u + j] += av[i] * bv[j];
                }
            }
        }
        workgroupBarrier();
    }

    let c_base = z * p.m * p.n;
    for (var i = 0u; i < 4u; i++) {
        let row = row0 + tr + i;
        if row < p.m {
            for (var j = 0u; j < 4u; j++) {
                let col = col0 + tc + j;
                if col < p.n {
                    c[c_base + row * p.n + col] = acc[i * 4u + j];
                }
            }
        }
    }
}
