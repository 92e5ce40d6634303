//! The kernels of the layout ops (see `layout.wgsl`): strided copies (permute, slice,
//! concat, pad, broadcast), gathers by an index map, and the segment sums that are their
//! gradients.

use super::buffer::{u32_of, GpuBuffer};
use super::device::WgpuDevice;
use super::kernels::Kernel;

/// One strided copy: for every index `idx` of `shape`,
/// `dst[dst_offset + idx . dst_strides] = src[src_offset + idx . src_strides]`.
#[derive(Clone, Debug)]
pub struct StridedCopy<'a> {
    /// The source buffer.
    pub src: &'a GpuBuffer,
    /// The index space walked.
    pub shape: &'a [usize],
    pub src_offset: usize,
    /// Element strides of the source per axis of `shape` (0 repeats an element).
    pub src_strides: &'a [usize],
    pub dst_offset: usize,
    /// Element strides of the destination per axis of `shape`.
    pub dst_strides: &'a [usize],
}

impl WgpuDevice {
    /// A new buffer of `len` f32, zero but where `copies` write (in order). Copies write
    /// distinct elements (a layout op places each source element once), so when they copy
    /// `len` elements in all they cover the output and it needs no zeroing.
    pub fn assemble(&self, len: usize, copies: &[StridedCopy<'_>]) -> GpuBuffer {
        let copied: usize = copies
            .iter()
            .map(|c| c.shape.iter().product::<usize>())
            .sum();
        let out = if copied == len {
            self.alloc(len, "layout op")
        } else {
            self.alloc_zeroed(len, "layout op")
        };
        for c in copies {
            assert!(
                c.src.device() == self,
                "wgpu layout op: a source on another device"
            );
            let rank = c.shape.len();
            assert!(
                c.src_strides.len() == rank && c.dst_strides.len() == rank,
                "wgpu strided copy: strides for another rank"
            );
            let n: usize = c.shape.iter().product();
            let mut info = Vec::with_capacity(5 + 3 * rank);
            info.extend([
                u32_of(n, "elements"),
                0,
                rank as u32,
                u32_of(c.src_offset, "offset"),
                u32_of(c.dst_offset, "offset"),
            ]);
            for part in [c.shape, c.src_strides, c.dst_strides] {
                info.extend(part.iter().map(|&v| u32_of(v, "axis size or stride")));
            }
            self.layout_dispatch(c.src, &out, &info, n);
        }
        out
    }

    fn layout_dispatch(&self, x: &GpuBuffer, out: &GpuBuffer, info: &[u32], n: usize) {
        let info = self.storage_words(info);
        self.dispatch(
            Kernel::Layout,
            &[x.raw(), out.raw(), &info],
            self.elementwise_groups(n),
        );
    }
}

impl GpuBuffer {
    /// `out[i] = self[map[i]]`.
    pub fn gather_map(&self, map: &[usize]) -> GpuBuffer {
        let dev = self.device();
        let out = dev.alloc(map.len(), "gather");
        let mut info = Vec::with_capacity(2 + map.len());
        info.extend([u32_of(map.len(), "elements"), 1]);
        info.extend(map.iter().map(|&m| {
            assert!(m < self.len(), "wgpu gather: index {m} of {}", self.len());
            m as u32
        }));
        dev.layout_dispatch(self, &out, &info, map.len());
        out
    }

    /// `out[i] = sum of self[sources[e]] for e in offsets[i]..offsets[i + 1]`, added in that
    /// order (`offsets` has one more entry than the output).
    pub fn segment_sum(&self, offsets: &[usize], sources: &[usize]) -> GpuBuffer {
        let dev = self.device();
        let n = offsets.len() - 1;
        assert_eq!(
            offsets[n],
            sources.len(),
            "wgpu segment sum: offsets end at {} for {} sources",
            offsets[n],
            sources.len()
        );
        let out = dev.alloc(n, "segment sum");
        let mut info = Vec::with_capacity(3 + n + sources.len());
        info.extend([u32_of(n, "elements"), 2]);
        info.extend(offsets.iter().map(|&o| u32_of(o, "offset")));
        info.extend(sources.iter().map(|&s| {
            assert!(
                s < self.len(),
                "wgpu segment sum: index {s} of {}",
                self.len()
            );
            s as u32
        }));
        dev.layout_dispatch(self, &out, &info, n);
        out
    }
}
