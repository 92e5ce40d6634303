// Images uploaded as bytes: u8 [n, H, W, 3] (packed four to a u32, little-endian) to f32
// [n, 3, H, W] in [0, 1], one thread per output element. The byte's value is looked up in a
// 256-entry table the host computed (b / 255 in f32), so the floats are bitwise the CPU's:
// WGSL's division need only be accurate to 2.5 ulp.

struct Params {
    n: u32,
    pixels: u32,
    pad0: u32,
    pad1: u32,
}

@group(0) @binding(0) var<storage, read> bytes: array<u32>;
@group(0) @binding(1) var<storage, read> table: array<f32>;
@group(0) @binding(2) var<storage, read_write> out: array<f32>;
@group(0) @binding(3) var<uniform> p: Params;

@compute @workgroup_size(256)
fn main(
    @builtin(workgroup_id) wg: vec3<u32>,
    @builtin(num_workgroups) groups: vec3<u32>,
    @builtin(local_invocation_index) li: u32,
) {
    let i = (wg.y * groups.x + wg.x) * 256u + li;
    if i >= p.n {
        return;
    }
    let per_image = 3u * p.pixels;
    let image = i / per_image;
    let rest = i % per_image;
    let channel = rest / p.pixels;
    let pixel = rest % p.pixels;
    let b = image * per_image + pixel * 3u + channel;
    let byte = (bytes[b / 4u] >> ((b % 4u) * 8u)) & 0xffu;
    out[i] = table[byte];
}
