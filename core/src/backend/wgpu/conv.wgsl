// The unfolding of convolution by im2col + GEMM (NCHW, square stride and zero padding), one
// thread per output element:
//   mode 0  im2col: col [count, cin * kh * kw, ho * wo] of images first..first + count of x
//           [.., cin, h, w]; positions in the padding read 0.
//   mode 1  col2im, its adjoint: x [count, cin, h, w] = the sum of the columns that read
//           each pixel, gathered (no atomics) in (i, j) order, as the CPU's col2im adds them.

struct Params {
    count: u32,
    cin: u32,
    h: u32,
    w: u32,
    kh: u32,
    kw: u32,
    ho: u32,
    wo: u32,
    stride: u32,
    padding: u32,
    first: u32,
    mode: u32,
}

@group(0) @binding(0) var<storage, read> src: array<f32>;
@group(0) @binding(1) var<storage, read_write> out: array<f32>;
@group(0) @binding(2) var<uniform> p: Params;

fn im2col(e: u32) {
    let cols = p.ho * p.wo;
    let rows = p.cin * p.kh * p.kw;
    let q = e % cols;
    let r = (e / cols) % rows;
    let n = e / (cols * rows);
    let oy = q / p.wo;
    let ox = q % p.wo;
    let j = r % p.kw;
    let i = (r / p.kw) % p.kh;
    let c = r / (p.kw * p.kh);
    // Signed: positions left of or above the image are padding.
    let y = i32(oy * p.stride + i) - i32(p.padding);
    let x = i32(ox * p.stride + j) - i32(p.padding);
    var v = 0.0;
    if y >= 0 && y < i32(p.h) && x >= 0 && x < i32(p.w) {
        v = src[(((p.first + n) * p.cin + c) * p.h + u32(y)) * p.w + u32(x)];
    }
    out[e] = v;
}

fn col2im(e: u32) {
    let x = e % p.w;
    let y = (e / p.w) % p.h;
    let c = (e / (p.w * p.h)) % p.cin;
    let n = e / (p.w * p.h * p.cin);
    let cols = p.ho * p.wo;
    let rows = p.cin * p.kh * p.kw;
    var s = 0.0;
    for (var i = 0u; i < p.kh; i++) {
        // Output row oy reads input row y through kernel row i when oy * stride = y + padding - i.
        let ty = i32(y + p.padding) - i32(i);
        if ty < 0 || ty % i32(p.stride) != 0 || ty / i32(p.stride) >= i32(p.ho) {
            continue;
        }
        let oy = u32(ty) / p.stride;
        for (var j = 0u; j < p.kw; j++) {
            let tx = i32(x + p.padding) - i32(j);
            if tx < 0 || tx % i32(p.stride) != 0 || tx / i32(p.stride) >= i32(p.wo) {
                continue;
            }
            let ox = u32(tx) / p.stride;
            let r = (c * p.kh + i) * p.kw + j;
            s += src[(n * rows + r) * cols + oy * p.wo + ox];
        }
    }
    out[e] = s;
}

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let e = (wg.y * groups.x + wg.x) * 256u + li;
    if p.mode == 0u {
        if e < p.count * p.cin * p.kh * p.kw * p.ho * p.wo {
            im2col(e);
        }
    } else if e < p.count * p.cin * p.h * p.w {
        col2im(e);
    }
}
