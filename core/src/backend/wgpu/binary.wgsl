// out[i] = f(a[ia], b[ib]) for one `BinaryOp` (Add, Sub, Mul, Div = 0..3), NumPy broadcasting
// through per-operand strides (0 on a stretched axis). `info` holds, as u32:
//   [n, rank, op, first, out_first, a_first, b_first, 0,
//    out_shape[rank], a_strides[rank], b_strides[rank]]:
// this dispatch computes outputs first..first + n of the op, and `out`, `a` and `b` are
// windows of their tensors that start at elements out_first, a_first and b_first (an op on
// tensors larger than one binding runs in parts; otherwise all are 0).

@group(0) @binding(0) var<storage, read> a: array<f32>;
@group(0) @binding(1) var<storage, read> b: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;
@group(0) @binding(3) var<storage, read> info: array<u32>;

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let i = (wg.y * groups.x + wg.x) * 256u + li;
    let n = info[0];
    if i >= n {
        return;
    }
    let rank = info[1];
    var ia = 0u;
    var ib = 0u;
    var rem = i + info[3];
    for (var k = 0u; k < rank; k++) {
        let ax = rank - 1u - k;
        let dim = info[8u + ax];
        let idx = rem % dim;
        rem = rem / dim;
        ia += idx * info[8u + rank + ax];
        ib += idx * info[8u + 2u * rank + ax];
    }
    let x = a[ia - info[5]];
    let y = b[ib - info[6]];
    var r: f32;
    switch info[2] {
        case 0u: { r = x + y; }
        case 1u: { r = x - y; }
        case 2u: { r = x * y; }
        default: { r = x / y; }
    }
    out[i + info[3] - info[4]] = r;
}
