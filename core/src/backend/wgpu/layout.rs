//! The kernels of the layout ops (see `layout.wgsl`): strided copies (permute, slice,
//! concat, pad, broadcast), gathers by an index map, and the segment sums that are their
//! gradients.

use super::buffer::{u32_of, GpuBuffer};
use super::device::{Binding, WgpuDevice};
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
            // Each part's source and destination windows fit one binding.
            let limit = |b: &GpuBuffer| (!self.fits_binding(b.len())).then(|| self.window_limit());
            let mut parts = Vec::new();
            split_copy(
                c,
                (c.src_offset, c.dst_offset),
                c.shape.to_vec(),
                0,
                (limit(c.src), limit(&out)),
                &mut parts,
            );
            for (src_offset, dst_offset, shape) in parts {
                let n: usize = shape.iter().product();
                let src = self.window_over(c.src, src_offset, extent(&shape, c.src_strides));
                let dst = self.window_over(&out, dst_offset, extent(&shape, c.dst_strides));
                let mut info = Vec::with_capacity(5 + 3 * rank);
                info.extend([
                    u32_of(n, "elements"),
                    0,
                    rank as u32,
                    u32_of(src_offset - src.1, "offset"),
                    u32_of(dst_offset - dst.1, "offset"),
                ]);
                for part in [&shape[..], c.src_strides, c.dst_strides] {
                    info.extend(part.iter().map(|&v| u32_of(v, "axis size or stride")));
                }
                self.layout_dispatch(src.0, dst.0, &info, n);
            }
        }
        out
    }

    /// The most elements a part of a split op may span in a buffer larger than one binding:
    /// one alignment unit less than a binding, room for aligning its window's start down.
    pub(crate) fn window_limit(&self) -> usize {
        self.max_binding_elements() - self.window_alignment().min(self.max_binding_elements() / 2)
    }

    /// The binding covering elements `first..first + span` of `buffer`, and the element its
    /// window starts at: the whole buffer (start 0) when it fits one binding, else a window
    /// from `first` aligned down.
    pub(crate) fn window_over<'a>(
        &self,
        buffer: &'a GpuBuffer,
        first: usize,
        span: usize,
    ) -> (Binding<'a>, usize) {
        if self.fits_binding(buffer.len()) {
            return (Binding::whole(buffer.raw()), 0);
        }
        let start = first - first % self.window_alignment();
        let len = (first + span - start).min(buffer.len() - start);
        (Binding::window(buffer.raw(), start, len), start)
    }

    /// The binding of `x` a gather-like part reading `indices` of it sees, and the element
    /// it starts at: all of `x` when it fits one binding (no scan of the indices), else a
    /// window over them.
    fn source_window<'a>(
        &self,
        x: &'a GpuBuffer,
        indices: &[usize],
        what: &str,
    ) -> (Binding<'a>, usize) {
        if self.fits_binding(x.len()) {
            return (Binding::whole(x.raw()), 0);
        }
        let (lo, span) = bounds(indices);
        assert!(
            lo + span <= x.len(),
            "wgpu {what}: index {} of {}",
            lo + span - 1,
            x.len()
        );
        self.window_over(x, lo, span)
    }

    fn layout_dispatch(&self, x: Binding<'_>, out: Binding<'_>, info: &[u32], n: usize) {
        let info = self.storage_words(info);
        self.dispatch_bound(
            Kernel::Layout,
            &[x, out, Binding::whole(&info)],
            self.elementwise_groups(n),
        );
    }
}

/// The least of `indices` and how many elements there are from it to the greatest
/// (`(0, 0)` when there is none).
fn bounds(indices: &[usize]) -> (usize, usize) {
    match (indices.iter().min(), indices.iter().max()) {
        (Some(&lo), Some(&hi)) => (lo, hi + 1 - lo),
        _ => (0, 0),
    }
}

/// Elements spanned by the indices of `shape` through `strides`: from the first (all zero) to
/// the last (all maximal) index, as strides are non-negative; 0 when `shape` is empty.
fn extent(shape: &[usize], strides: &[usize]) -> usize {
    if shape.contains(&0) {
        return 0;
    }
    1 + shape
        .iter()
        .zip(strides)
        .map(|(&d, &s)| (d - 1) * s)
        .sum::<usize>()
}

/// Splits copy `c` restricted to `shape` (`c.shape` with the axes before `axis` cut to one
/// index) at `offsets` into parts `(src_offset, dst_offset, shape)` whose source and
/// destination spans each stay within their limit (`None`: that buffer fits one binding):
/// axis `axis` is cut into as few runs as fit, or into single indices split further along
/// the next axes when one index alone is too large.
fn split_copy(
    c: &StridedCopy<'_>,
    (src_off, dst_off): (usize, usize),
    shape: Vec<usize>,
    axis: usize,
    limits: (Option<usize>, Option<usize>),
    parts: &mut Vec<(usize, usize, Vec<usize>)>,
) {
    let (ss, ds) = (c.src_strides, c.dst_strides);
    let fits = |shape: &[usize]| {
        limits.0.is_none_or(|l| extent(shape, ss) <= l)
            && limits.1.is_none_or(|l| extent(shape, ds) <= l)
    };
    if axis == shape.len() || fits(&shape) {
        parts.push((src_off, dst_off, shape));
        return;
    }
    let d = shape[axis];
    let mut one = shape.clone();
    one[axis] = 1;
    if fits(&one) {
        // The longest run along `axis` that every limited buffer allows.
        let run = |limit: Option<usize>, strides: &[usize]| match limit {
            Some(l) if strides[axis] > 0 => (l - extent(&one, strides)) / strides[axis] + 1,
            _ => d,
        };
        let step = run(limits.0, ss).min(run(limits.1, ds)).clamp(1, d);
        for i in (0..d).step_by(step) {
            let mut part = shape.clone();
            part[axis] = step.min(d - i);
            parts.push((src_off + i * ss[axis], dst_off + i * ds[axis], part));
        }
    } else {
        for i in 0..d {
            let offsets = (src_off + i * ss[axis], dst_off + i * ds[axis]);
            split_copy(c, offsets, one.clone(), axis + 1, limits, parts);
        }
    }
}

impl GpuBuffer {
    /// `out[i] = self[map[i]]`.
    pub fn gather_map(&self, map: &[usize]) -> GpuBuffer {
        let dev = self.device();
        let out = dev.alloc(map.len(), "gather");
        let ranges = dev.source_ranges(self, map.len(), |r| bounds(&map[r]).1, |r| 3 + r.len());
        for (start, len) in ranges {
            let m = &map[start..start + len];
            let (x, x0) = dev.source_window(self, m, "gather");
            let (o, o0) = dev.window_over(&out, start, len);
            let mut info = Vec::with_capacity(3 + len);
            info.extend([u32_of(len, "elements"), 1, u32_of(start - o0, "offset")]);
            info.extend(m.iter().map(|&i| {
                assert!(i < self.len(), "wgpu gather: index {i} of {}", self.len());
                (i - x0) as u32
            }));
            dev.layout_dispatch(x, o, &info, len);
        }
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
        if !dev.fits_binding(self.len()) && !sources.iter().enumerate().all(|(e, &s)| s == e) {
            // One output's sources may lie anywhere in `self`: gathered first, each
            // output's sources are consecutive, and ranges of outputs read narrow windows.
            let all: Vec<usize> = (0..sources.len()).collect();
            return self.gather_map(sources).segment_sum(offsets, &all);
        }
        let out = dev.alloc(n, "segment sum");
        let sources_of = |r: std::ops::Range<usize>| &sources[offsets[r.start]..offsets[r.end]];
        let ranges = dev.source_ranges(
            self,
            n,
            |r| bounds(sources_of(r)).1,
            |r| 4 + r.len() + sources_of(r).len(),
        );
        for (start, len) in ranges {
            let s = sources_of(start..start + len);
            let (x, x0) = dev.source_window(self, s, "segment sum");
            let (o, o0) = dev.window_over(&out, start, len);
            let mut info = Vec::with_capacity(4 + len + s.len());
            info.extend([u32_of(len, "elements"), 2, u32_of(start - o0, "offset")]);
            let first = offsets[start];
            info.extend(
                offsets[start..=start + len]
                    .iter()
                    .map(|&o| u32_of(o - first, "offset")),
            );
            info.extend(s.iter().map(|&i| {
                assert!(
                    i < self.len(),
                    "wgpu segment sum: index {i} of {}",
                    self.len()
                );
                (i - x0) as u32
            }));
            dev.layout_dispatch(x, o, &info, len);
        }
        out
    }
}

impl WgpuDevice {
    /// Output ranges of a gather-like op with `n` outputs reading `x`: the binding ranges of
    /// the output, halved until the sources each range reads (`span(range)`: from the least
    /// to the greatest index) fit one window of `x` and its index words (`words(range)`) one
    /// binding. Spans are only computed when `x` exceeds a binding.
    fn source_ranges(
        &self,
        x: &GpuBuffer,
        n: usize,
        span: impl Fn(std::ops::Range<usize>) -> usize,
        words: impl Fn(std::ops::Range<usize>) -> usize,
    ) -> Vec<(usize, usize)> {
        let limit = self.window_limit();
        let x_fits = self.fits_binding(x.len());
        let mut todo: Vec<(usize, usize)> = self.binding_ranges(n).into_iter().rev().collect();
        let mut done = Vec::new();
        while let Some((start, len)) = todo.pop() {
            let r = start..start + len;
            let fits = self.fits_binding(words(r.clone())) && (x_fits || span(r) <= limit);
            // A single output's sources are consecutive in `x` (see `segment_sum`).
            if fits || len == 1 {
                done.push((start, len));
            } else {
                let half = len / 2;
                todo.push((start + half, len - half));
                todo.push((start, half));
            }
        }
        done
    }
}
