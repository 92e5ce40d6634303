//! The wgpu device: adapter selection, limits, buffer allocation and kernel dispatch.

use std::collections::HashMap;
use std::fmt;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use ::wgpu::util::DeviceExt;

use super::kernels::Kernel;
use super::pool::{size_class, BufferPool, PoolStats};
use crate::error::{Error, Result};

/// Source of device ids: devices compare equal only to clones of themselves.
static NEXT_ID: AtomicU64 = AtomicU64::new(1);

/// Threads per workgroup of the elementwise kernels (must match `@workgroup_size` in their WGSL).
pub(crate) const ELEMENTWISE_WORKGROUP: u32 = 256;

/// Commands recorded into the open encoder, submitted together.
#[derive(Default)]
struct Pending {
    encoder: Option<::wgpu::CommandEncoder>,
    commands: usize,
}

/// How many commands (kernels, clears, copies) go into one submission: 64, or
/// `SNERL_WGPU_KERNELS_PER_SUBMIT`. One submission per kernel costs a driver round trip
/// each (a pretraining step has thousands of kernels); larger batches hold their bind
/// groups and uniforms until submitted.
fn kernels_per_submit() -> usize {
    std::env::var("SNERL_WGPU_KERNELS_PER_SUBMIT")
        .ok()
        .and_then(|v| v.parse().ok())
        .filter(|&n: &usize| n >= 1)
        .unwrap_or(64)
}

/// Immutable buffers by their words: kernels' uniform parameters, and their small metadata
/// (shapes and strides). A training step dispatches the same kernels on the same shapes
/// every step, so these repeat: a cached buffer spares a driver allocation per dispatch. The
/// buffers are never written after creation, so reusing one needs no ordering with the
/// kernels that read it. Two generations bound the memory: when the current one holds
/// [`WordBuffers::GENERATION`] entries it becomes the previous one, whose entries move back
/// to the current one when used again.
#[derive(Default)]
struct WordBuffers {
    current: HashMap<Vec<u32>, ::wgpu::Buffer>,
    previous: HashMap<Vec<u32>, ::wgpu::Buffer>,
    created: u64,
}

impl WordBuffers {
    const GENERATION: usize = 4096;

    fn get_or_insert(
        &mut self,
        words: &[u32],
        make: impl FnOnce() -> ::wgpu::Buffer,
    ) -> ::wgpu::Buffer {
        if let Some(b) = self.current.get(words) {
            return b.clone();
        }
        let b = match self.previous.remove(words) {
            Some(b) => b,
            None => {
                self.created += 1;
                make()
            }
        };
        if self.current.len() >= Self::GENERATION {
            self.previous = std::mem::take(&mut self.current);
        }
        self.current.insert(words.to_vec(), b.clone());
        b
    }
}

/// Metadata of at most this many words is cached by its words ([`WgpuDevice::storage_words`]):
/// shapes and strides. A gather's index map, which can be megabytes and changes with the
/// data, is uploaded for its dispatch alone (hashing it would cost as much).
const CACHED_METADATA_WORDS: usize = 1024;

/// What a kernel binding sees: a whole buffer, or `len` f32 of it from element `start` (a
/// multiple of [`WgpuDevice::window_alignment`]).
#[derive(Clone, Copy)]
pub(crate) struct Binding<'a> {
    buffer: &'a ::wgpu::Buffer,
    window: Option<(usize, usize)>,
}

/// `mutex`'s guard, whether or not a panic poisoned it (the caches stay consistent: each
/// update is one insert).
fn lock<T>(mutex: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    mutex.lock().unwrap_or_else(|e| e.into_inner())
}

impl<'a> Binding<'a> {
    pub(crate) fn whole(buffer: &'a ::wgpu::Buffer) -> Self {
        Binding {
            buffer,
            window: None,
        }
    }

    /// Elements `start..start + len` (at least one element: bindings cannot be empty).
    pub(crate) fn window(buffer: &'a ::wgpu::Buffer, start: usize, len: usize) -> Self {
        let len = len.max(1);
        assert!(
            ((start + len) * 4) as u64 <= buffer.size(),
            "wgpu binding: elements {start}..{} of a buffer of {} bytes",
            start + len,
            buffer.size()
        );
        Binding {
            buffer,
            window: Some((start, len)),
        }
    }

    fn bytes(&self) -> u64 {
        match self.window {
            None => self.buffer.size(),
            Some((_, len)) => len as u64 * 4,
        }
    }

    fn resource(&self) -> ::wgpu::BindingResource<'a> {
        match self.window {
            None => self.buffer.as_entire_binding(),
            Some((start, len)) => ::wgpu::BindingResource::Buffer(::wgpu::BufferBinding {
                buffer: self.buffer,
                offset: start as u64 * 4,
                size: std::num::NonZeroU64::new(len as u64 * 4),
            }),
        }
    }
}

/// Where a pooled buffer came from: a new one is zero, a reused one holds stale data.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Reuse {
    Created,
    Reused,
}

/// A wgpu adapter with its logical device and queue. Cheap to clone (shared); clones compare
/// equal, separately created devices do not (their buffers cannot be mixed).
#[derive(Clone)]
pub struct WgpuDevice {
    inner: Arc<Inner>,
}

struct Inner {
    id: u64,
    info: ::wgpu::AdapterInfo,
    limits: ::wgpu::Limits,
    device: ::wgpu::Device,
    queue: ::wgpu::Queue,
    pipelines: Mutex<HashMap<Kernel, ::wgpu::ComputePipeline>>,
    pool: BufferPool,
    /// Work recorded but not yet submitted (see [`WgpuDevice::flush`]).
    pending: Mutex<Pending>,
    /// Commands recorded into one submission at most (`SNERL_WGPU_KERNELS_PER_SUBMIT`).
    per_submit: usize,
    /// Whether outputs with undefined contents are filled with NaN (see `set_poison_outputs`).
    poison_outputs: AtomicBool,
    /// Uniform buffers by their words (see [`WordBuffers`]).
    uniforms: Mutex<WordBuffers>,
    /// Small metadata storage buffers by their words.
    metadata: Mutex<WordBuffers>,
    /// The byte-to-float table of image uploads, made on first use (see `pixels.rs`).
    byte_table: std::sync::OnceLock<::wgpu::Buffer>,
    /// Buffers read back to the host so far (see [`WgpuDevice::reads`]).
    reads: AtomicU64,
}

impl fmt::Debug for WgpuDevice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("WgpuDevice")
            .field("id", &self.inner.id)
            .field("adapter", &self.inner.info.name)
            .field("backend", &self.inner.info.backend)
            .field("device_type", &self.inner.info.device_type)
            .finish()
    }
}

impl PartialEq for WgpuDevice {
    fn eq(&self, other: &Self) -> bool {
        self.inner.id == other.inner.id
    }
}

impl Eq for WgpuDevice {}

impl WgpuDevice {
    /// Opens the default adapter headless (no surface): the one named by `WGPU_ADAPTER_NAME`
    /// when set, else the high-performance one; `WGPU_BACKEND` restricts the backends tried.
    /// Fails with [`Error::Unsupported`] when no adapter is found.
    pub fn new() -> Result<WgpuDevice> {
        Self::new_with_limits(|_| {})
    }

    /// [`WgpuDevice::new`] with the adapter's limits changed by `edit` first; lowering them
    /// (e.g. the workgroup grid or the binding size) lets tests reach the paths for large
    /// work on small inputs.
    pub fn new_with_limits(edit: impl FnOnce(&mut ::wgpu::Limits)) -> Result<WgpuDevice> {
        let instance = ::wgpu::Instance::new(
            ::wgpu::InstanceDescriptor::new_without_display_handle_from_env(),
        );
        let adapter = pollster::block_on(::wgpu::util::initialize_adapter_from_env_or_default(
            &instance, None,
        ))
        .map_err(|e| {
            Error::Unsupported(format!(
                "no wgpu adapter found ({e}); snerl's wgpu backend needs a Vulkan driver: on a \
                     machine without a GPU install Mesa's software driver lavapipe \
                     (Debian/Ubuntu: `apt-get install mesa-vulkan-drivers`)"
            ))
        })?;
        let mut limits = adapter.limits();
        edit(&mut limits);
        Self::from_adapter(adapter, limits)
    }

    /// Opens a logical device on `adapter` with `limits` (at most the adapter's own,
    /// `adapter.limits()`; [`WgpuDevice::new`] asks for all of them, so buffers may be as large
    /// as the hardware allows, not just as WebGPU's defaults).
    pub fn from_adapter(adapter: ::wgpu::Adapter, limits: ::wgpu::Limits) -> Result<WgpuDevice> {
        let info = adapter.get_info();
        let desc = ::wgpu::DeviceDescriptor {
            label: Some("snerl"),
            required_limits: limits,
            ..Default::default()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&desc)).map_err(|e| {
            Error::Unsupported(format!(
                "wgpu adapter {}: cannot open a device: {e}",
                info.name
            ))
        })?;
        let limits = device.limits();
        Ok(WgpuDevice {
            inner: Arc::new(Inner {
                id: NEXT_ID.fetch_add(1, Ordering::Relaxed),
                info,
                limits,
                device,
                queue,
                pipelines: Mutex::new(HashMap::new()),
                pool: BufferPool::default(),
                pending: Mutex::new(Pending::default()),
                per_submit: kernels_per_submit(),
                poison_outputs: AtomicBool::new(false),
                byte_table: std::sync::OnceLock::new(),
                uniforms: Mutex::new(WordBuffers::default()),
                metadata: Mutex::new(WordBuffers::default()),
                reads: AtomicU64::new(0),
            }),
        })
    }

    /// The adapter's name (e.g. `llvmpipe (LLVM 19.1.7, 256 bits)` for lavapipe).
    pub fn adapter_name(&self) -> String {
        self.inner.info.name.clone()
    }

    /// Everything wgpu reports about the adapter (backend, device type, driver).
    pub fn adapter_info(&self) -> &::wgpu::AdapterInfo {
        &self.inner.info
    }

    /// Whether the adapter is a software rasteriser (lavapipe, WARP, SwiftShader): correct, slow.
    pub fn is_software(&self) -> bool {
        self.inner.info.device_type == ::wgpu::DeviceType::Cpu
    }

    /// The device's limits.
    pub fn limits(&self) -> &::wgpu::Limits {
        &self.inner.limits
    }

    /// The most f32 elements one tensor may hold on this device: the buffer-size limit.
    pub fn max_buffer_elements(&self) -> usize {
        (self.inner.limits.max_buffer_size / 4) as usize
    }

    /// The most f32 elements one kernel binding may see: the storage-binding limit (128 MiB on
    /// lavapipe, 2-4 GiB on GPUs), also bounded by the buffer-size limit. Ops on larger tensors
    /// run in parts that each bind at most this much (see `split.rs`).
    pub fn max_binding_elements(&self) -> usize {
        let l = &self.inner.limits;
        (l.max_storage_buffer_binding_size.min(l.max_buffer_size) / 4) as usize
    }

    /// Whether `len` f32 fit in one binding.
    pub(crate) fn fits_binding(&self, len: usize) -> bool {
        len <= self.max_binding_elements()
    }

    /// The alignment, in f32, of the first element of a binding that starts inside a buffer.
    pub(crate) fn window_alignment(&self) -> usize {
        (self.inner.limits.min_storage_buffer_offset_alignment as usize / 4).max(1)
    }

    /// Consecutive ranges `(start, len)` covering `0..n`, each starting at a multiple of the
    /// window alignment and one alignment unit shorter than a binding, so that a window
    /// aligned down to cover a range of that length also fits one binding.
    pub(crate) fn binding_ranges(&self, n: usize) -> Vec<(usize, usize)> {
        if self.fits_binding(n) {
            return vec![(0, n)];
        }
        let align = self.window_alignment();
        let step = (self.max_binding_elements() / align)
            .saturating_sub(1)
            .max(1)
            * align;
        (0..n).step_by(step).map(|s| (s, step.min(n - s))).collect()
    }

    /// The underlying wgpu device and queue, for code that adds its own kernels. Recorded
    /// work is submitted first ([`WgpuDevice::flush`]), so whatever is submitted or written
    /// through the queue runs after it.
    pub fn raw(&self) -> (&::wgpu::Device, &::wgpu::Queue) {
        self.flush();
        (&self.inner.device, &self.inner.queue)
    }

    /// Records a command into the open encoder, submitting the batch once it holds
    /// `per_submit` commands. Commands run in the order recorded.
    fn record(&self, label: &str, command: impl FnOnce(&mut ::wgpu::CommandEncoder)) {
        let mut p = self.inner.pending.lock().unwrap_or_else(|e| e.into_inner());
        let encoder = p.encoder.get_or_insert_with(|| {
            self.inner
                .device
                .create_command_encoder(&::wgpu::CommandEncoderDescriptor { label: Some(label) })
        });
        command(encoder);
        p.commands += 1;
        if p.commands >= self.inner.per_submit {
            self.submit(&mut p);
        }
    }

    fn submit(&self, p: &mut Pending) {
        if let Some(encoder) = p.encoder.take() {
            self.inner.queue.submit([encoder.finish()]);
        }
        p.commands = 0;
    }

    /// Submits the recorded work (ops record their kernels and return; reads, waits and
    /// uploads submit first, so they see every op before them).
    pub fn flush(&self) {
        let mut p = self.inner.pending.lock().unwrap_or_else(|e| e.into_inner());
        self.submit(&mut p);
    }

    pub(super) const STORAGE_USAGE: ::wgpu::BufferUsages = ::wgpu::BufferUsages::STORAGE
        .union(::wgpu::BufferUsages::COPY_SRC)
        .union(::wgpu::BufferUsages::COPY_DST);

    /// Fails with a message naming the limit when `len` f32 do not fit one buffer.
    pub(crate) fn check_len(&self, len: usize, what: &str) -> Result<()> {
        let max = self.max_buffer_elements();
        if len > max {
            return Err(Error::Unsupported(format!(
                "wgpu {what}: {len} f32 ({} bytes) exceed the largest buffer of adapter {} \
                 ({} bytes = {max} f32); split the tensor or use the cpu device",
                len as u64 * 4,
                self.inner.info.name,
                max as u64 * 4,
            )));
        }
        Ok(())
    }

    /// A storage buffer for `len` f32 (at least one element: wgpu bindings cannot be empty),
    /// from the pool when one of its size class is free, else newly created (and zero). Its
    /// contents are whatever the last user left. The caller has checked `len`.
    pub(super) fn pooled_buffer(&self, len: usize) -> (::wgpu::Buffer, Reuse) {
        let bytes = (len.max(1) * 4) as u64;
        // Near a limit a class could exceed it: such buffers are exact. A buffer that fits one
        // binding stays within it, so that kernels may bind it whole.
        let limit = if self.fits_binding(len) {
            self.max_binding_elements()
        } else {
            self.max_buffer_elements()
        };
        let class = Some(size_class(bytes))
            .filter(|&c| c <= limit as u64 * 4)
            .unwrap_or(bytes);
        if let Some(buffer) = self.inner.pool.take(class) {
            return (buffer, Reuse::Reused);
        }
        self.inner.pool.created();
        let buffer = self.inner.device.create_buffer(&::wgpu::BufferDescriptor {
            label: Some("snerl tensor"),
            size: class,
            usage: Self::STORAGE_USAGE,
            mapped_at_creation: false,
        });
        (buffer, Reuse::Created)
    }

    /// The device's copy of `values` kept for its lifetime, made by `make` on first use
    /// (the byte-to-float table of image uploads).
    pub(super) fn byte_table(&self, make: impl FnOnce() -> Vec<f32>) -> &::wgpu::Buffer {
        self.inner.byte_table.get_or_init(|| {
            self.inner
                .device
                .create_buffer_init(&::wgpu::util::BufferInitDescriptor {
                    label: Some("snerl byte table"),
                    contents: bytemuck::cast_slice(&make()),
                    usage: ::wgpu::BufferUsages::STORAGE,
                })
        })
    }

    /// The pool of freed buffers.
    pub(super) fn pool(&self) -> &BufferPool {
        &self.inner.pool
    }

    /// The pool's counters: how many buffers were created and how many requests reused one.
    pub fn pool_stats(&self) -> PoolStats {
        self.inner.pool.stats()
    }

    /// Lets the driver free every buffer the pool holds (tensors still alive keep theirs).
    pub fn empty_pool(&self) {
        self.inner.pool.clear()
    }

    /// Makes every output buffer whose contents are undefined until its kernel writes it start
    /// as NaN instead of stale or zero data, so that a kernel which leaves an element unwritten
    /// fails the tests instead of passing by luck. For tests: it uploads a buffer per output.
    pub fn set_poison_outputs(&self, on: bool) {
        self.inner.poison_outputs.store(on, Ordering::Relaxed);
    }

    /// Fills `buffer` with NaN when [`WgpuDevice::set_poison_outputs`] is on.
    pub(super) fn poison_if_asked(&self, buffer: &::wgpu::Buffer) {
        if self.inner.poison_outputs.load(Ordering::Relaxed) {
            let nan = vec![f32::NAN; (buffer.size() / 4) as usize];
            self.raw()
                .1
                .write_buffer(buffer, 0, bytemuck::cast_slice(&nan));
        }
    }

    /// Zeroes `buffer` (recorded: later work sees zeros).
    pub(super) fn clear(&self, buffer: &::wgpu::Buffer) {
        self.record("snerl clear", |encoder| {
            encoder.clear_buffer(buffer, 0, None)
        });
    }

    /// A small uniform buffer holding `params` (a kernel's sizes and constants): the one made
    /// for the same words before, if it is still cached, else a new one.
    pub(crate) fn uniform(&self, params: &[u32]) -> ::wgpu::Buffer {
        lock(&self.inner.uniforms).get_or_insert(params, || {
            self.buffer_of_words(params, "snerl params", ::wgpu::BufferUsages::UNIFORM)
        })
    }

    /// How many uniform buffers kernels' parameters have needed so far (the rest came from
    /// the cache).
    pub fn uniforms_created(&self) -> u64 {
        lock(&self.inner.uniforms).created
    }

    /// How many metadata buffers of cached size kernels have needed so far (the rest came
    /// from the cache).
    pub fn metadata_created(&self) -> u64 {
        lock(&self.inner.metadata).created
    }

    /// A read-only storage binding holding `words` (variable-length kernel metadata): cached
    /// by its words up to [`CACHED_METADATA_WORDS`], else made for one dispatch.
    pub(crate) fn storage_words(&self, words: &[u32]) -> ::wgpu::Buffer {
        let words = if words.is_empty() { &[0][..] } else { words };
        let make = || self.buffer_of_words(words, "snerl metadata", ::wgpu::BufferUsages::STORAGE);
        if words.len() > CACHED_METADATA_WORDS {
            return make();
        }
        lock(&self.inner.metadata).get_or_insert(words, make)
    }

    fn buffer_of_words(
        &self,
        words: &[u32],
        label: &str,
        usage: ::wgpu::BufferUsages,
    ) -> ::wgpu::Buffer {
        self.inner
            .device
            .create_buffer_init(&::wgpu::util::BufferInitDescriptor {
                label: Some(label),
                contents: bytemuck::cast_slice(words),
                usage,
            })
    }

    /// The compiled pipeline of `kernel`, compiled on first use.
    fn pipeline(&self, kernel: Kernel) -> ::wgpu::ComputePipeline {
        let mut cache = self
            .inner
            .pipelines
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        cache
            .entry(kernel)
            .or_insert_with(|| {
                let module =
                    self.inner
                        .device
                        .create_shader_module(::wgpu::ShaderModuleDescriptor {
                            label: Some(kernel.name()),
                            source: ::wgpu::ShaderSource::Wgsl(kernel.source().into()),
                        });
                self.inner
                    .device
                    .create_compute_pipeline(&::wgpu::ComputePipelineDescriptor {
                        label: Some(kernel.name()),
                        layout: None,
                        module: &module,
                        entry_point: Some("main"),
                        compilation_options: Default::default(),
                        cache: None,
                    })
            })
            .clone()
    }

    /// Records one dispatch of `kernel` over `workgroups`, binding `buffers` whole to
    /// `@group(0) @binding(0..)` in order. Does not wait: later work runs after it.
    pub(crate) fn dispatch(
        &self,
        kernel: Kernel,
        buffers: &[&::wgpu::Buffer],
        workgroups: [u32; 3],
    ) {
        let bindings: Vec<Binding<'_>> = buffers.iter().map(|&b| Binding::whole(b)).collect();
        self.dispatch_bound(kernel, &bindings, workgroups)
    }

    /// [`WgpuDevice::dispatch`] with each binding a whole buffer or a window of one.
    pub(crate) fn dispatch_bound(
        &self,
        kernel: Kernel,
        bindings: &[Binding<'_>],
        workgroups: [u32; 3],
    ) {
        let max = self.inner.limits.max_compute_workgroups_per_dimension;
        assert!(
            workgroups.iter().all(|&g| g <= max),
            "wgpu {}: {workgroups:?} workgroups exceed the adapter's limit of {max} per dimension",
            kernel.name()
        );
        if workgroups.contains(&0) {
            return;
        }
        let max = self.max_binding_elements() as u64 * 4;
        for b in bindings {
            // The ops split their work before it gets here; this names a missed case.
            assert!(
                b.bytes() <= max,
                "wgpu {}: a binding of {} bytes exceeds adapter {}'s limit of {max} bytes",
                kernel.name(),
                b.bytes(),
                self.inner.info.name
            );
        }
        let pipeline = self.pipeline(kernel);
        let entries: Vec<::wgpu::BindGroupEntry<'_>> = bindings
            .iter()
            .enumerate()
            .map(|(i, b)| ::wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.resource(),
            })
            .collect();
        // Not cached: a step's buffers come from the pool in a different order every step,
        // so a cache keyed by them would rarely hit (see docs/backends.md).
        let bind_group = self
            .inner
            .device
            .create_bind_group(&::wgpu::BindGroupDescriptor {
                label: Some(kernel.name()),
                layout: &pipeline.get_bind_group_layout(0),
                entries: &entries,
            });
        self.record(kernel.name(), |encoder| {
            let mut pass = encoder.begin_compute_pass(&::wgpu::ComputePassDescriptor {
                label: Some(kernel.name()),
                timestamp_writes: None,
            });
            pass.set_pipeline(&pipeline);
            pass.set_bind_group(0, &bind_group, &[]);
            pass.dispatch_workgroups(workgroups[0], workgroups[1], workgroups[2]);
        });
    }

    /// Workgroup counts covering `n` elements with one thread each, folded into two dimensions
    /// when one would exceed the per-dimension limit. Kernels recover the element index as
    /// `(wg.y * num_workgroups.x + wg.x) * 256 + local_index`.
    pub(crate) fn elementwise_groups(&self, n: usize) -> [u32; 3] {
        let groups = n.div_ceil(ELEMENTWISE_WORKGROUP as usize);
        let max = self.inner.limits.max_compute_workgroups_per_dimension as usize;
        if groups <= max {
            [groups as u32, 1, 1]
        } else {
            let y = groups.div_ceil(max);
            [groups.div_ceil(y) as u32, y as u32, 1]
        }
    }

    /// Waits until all work submitted so far has finished (timing needs it: ops return
    /// before their kernels run).
    pub fn wait(&self) {
        self.flush();
        self.inner
            .device
            .poll(::wgpu::PollType::wait_indefinitely())
            .unwrap_or_else(|e| panic!("wgpu wait on {}: {e}", self.inner.info.name));
    }

    /// How many buffers have been read back to the host so far: each one waits for the
    /// device, so a training step should read only the scalars it logs.
    pub fn reads(&self) -> u64 {
        self.inner.reads.load(Ordering::Relaxed)
    }

    /// Copies `len` f32 of `buffer` back to the host, waiting for all submitted work.
    pub(crate) fn read(&self, buffer: &::wgpu::Buffer, len: usize) -> Vec<f32> {
        if len == 0 {
            return Vec::new();
        }
        self.inner.reads.fetch_add(1, Ordering::Relaxed);
        let bytes = (len * 4) as u64;
        let staging = self.inner.device.create_buffer(&::wgpu::BufferDescriptor {
            label: Some("snerl readback"),
            size: bytes,
            usage: ::wgpu::BufferUsages::MAP_READ | ::wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        self.record("snerl readback", |encoder| {
            encoder.copy_buffer_to_buffer(buffer, 0, &staging, 0, bytes)
        });
        self.flush();
        let (tx, rx) = std::sync::mpsc::channel();
        staging
            .slice(..)
            .map_async(::wgpu::MapMode::Read, move |r| {
                let _ = tx.send(r);
            });
        self.inner
            .device
            .poll(::wgpu::PollType::wait_indefinitely())
            .unwrap_or_else(|e| panic!("wgpu readback on {}: {e}", self.inner.info.name));
        rx.recv()
            .expect("wgpu readback: map callback dropped")
            .unwrap_or_else(|e| panic!("wgpu readback on {}: {e}", self.inner.info.name));
        let view = staging
            .get_mapped_range(..)
            .unwrap_or_else(|e| panic!("wgpu readback: {e}"));
        // The mapping need not be 4-byte aligned for bytemuck's cast: copy element-wise.
        let out = bytemuck::pod_collect_to_vec::<u8, f32>(&view);
        drop(view);
        staging.unmap();
        out
    }
}
