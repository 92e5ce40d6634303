// Ops that move data without arithmetic (and the sums their gradients need), one thread per
// output element. `info` (u32 words) starts with [n, mode] and then holds the mode's data:
//   mode 0  strided copy:  [n, 0, rank, src_off, dst_off, shape[rank], src_strides[rank],
//                          dst_strides[rank]]: for every index of `shape`,
//                          out[dst_off + idx . dst_strides] = x[src_off + idx . src_strides]
//                          (permute, slice, concat, pad, broadcast: one kernel, any rank)
//   mode 1  gather:        [n, 1, at, map[n]]: out[at + i] = x[map[i]] (index_select, gather)
//   mode 2  segment sum:   [n, 2, at, offsets[n + 1], src[..]]: out[at + i] = sum of x[src[e]] for
//                          e in offsets[i]..offsets[i + 1], in that order (index_add and
//                          scatter_add: the host lists each output's sources in the CPU
//                          loop's order, so sums add in the same order and no atomics are
//                          needed)

@group(0) @binding(0) var<storage, read> x: array<f32>;
@group(0) @binding(1) var<storage, read_write> out: array<f32>;
@group(0) @binding(2) var<storage, read> info: array<u32>;

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let i = (wg.y * groups.x + wg.x) * 256u + li;
    if i >= info[0] {
        return;
    }
    switch info[1] {
        case 0u: {
            let rank = info[2];
            var rest = i;
            var src = info[3];
            var dst = info[4];
            for (var k = 0u; k < rank; k++) {
                let ax = rank - 1u - k;
                let size = info[5u + ax];
                let at = rest % size;
                rest = rest / size;
                src += at * info[5u + rank + ax];
                dst += at * info[5u + 2u * rank + ax];
            }
            out[dst] = x[src];
        }
        case 1u: {
            out[info[2] + i] = x[info[3u + i]];
        }
        default: {
            let n = info[0];
            let first = info[3u + i];
            let last = info[4u + i];
            var s = 0.0;
            for (var e = first; e < last; e++) {
                s += x[info[4u + n + e]];
            }
            out[info[2] + i] = s;
        }
    }
}
