//! The GPU context: one wgpu device on a chosen adapter (the CPU adapter, lavapipe, by default in
//! tests), pipelines built from the `shaders` crate, and blocking helpers that always wait with a
//! timeout, so a hung driver is an error and not a hang.
//!
//! Adapter choice: `WGPU_ADAPTER_NAME` (substring, case-insensitive) wins; otherwise the
//! [`AdapterPreference`]. `WGPU_BACKEND` restricts the backends as in wgpu itself.

pub(crate) mod layout;
mod prefix_sum;

pub use layout::FieldLayout;
pub use prefix_sum::{PrefixSum, params_layout as prefix_sum_params_layout};

use std::sync::OnceLock;
use std::time::Duration;

/// The package that provides the software Vulkan driver (lavapipe) on Debian and Ubuntu.
pub const LAVAPIPE_PACKAGE: &str = "mesa-vulkan-drivers";

/// Default time to wait for one submission before giving up.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(120);

/// Errors of the GPU layer.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    /// No adapter matched the request.
    #[error(
        "no suitable GPU adapter ({wanted}); adapters found: [{found}]. For the software Vulkan \
         driver (lavapipe) install it with `apt-get install {LAVAPIPE_PACKAGE}`"
    )]
    NoAdapter {
        /// What was asked for.
        wanted: String,
        /// The adapters that exist, by name and type.
        found: String,
    },
    /// The adapter refused to create a device.
    #[error("could not create a wgpu device on {adapter}: {cause}")]
    RequestDevice {
        /// Adapter name.
        adapter: String,
        /// The wgpu error (in the message, so not also a `source`).
        cause: wgpu::RequestDeviceError,
    },
    /// Waiting for the device failed or timed out.
    #[error("waiting for the GPU failed after {timeout:?}: {cause}")]
    Poll {
        /// The timeout that was in force.
        timeout: Duration,
        /// The wgpu error (in the message, so not also a `source`).
        cause: wgpu::PollError,
    },
    /// Mapping a buffer for reading failed.
    #[error("mapping a GPU buffer for reading failed: {0}")]
    Map(String),
    /// A problem is too large for the device's limits.
    #[error("{what} needs {needed} bytes in one binding, but the device allows {limit}")]
    TooLarge {
        /// What was being allocated.
        what: String,
        /// Bytes requested.
        needed: u64,
        /// The device limit.
        limit: u64,
    },
    /// A texture would exceed the device's 2D texture size.
    #[error(
        "{what} needs a {width}x{height} texture, but the device allows at most {limit} texels a side"
    )]
    TextureTooLarge {
        /// What was being allocated.
        what: String,
        /// Texels per row.
        width: u64,
        /// Rows.
        height: u64,
        /// The device's `max_texture_dimension_2d`.
        limit: u64,
    },
}

/// Which kind of adapter to prefer when `WGPU_ADAPTER_NAME` is not set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AdapterPreference {
    /// Only a CPU adapter (lavapipe/llvmpipe): deterministic and present on every test machine.
    Cpu,
    /// A discrete GPU, then an integrated one, then anything, the CPU adapter last.
    Fastest,
}

/// Which adapter a program run uses: `auto` (a discrete GPU, then an integrated one, then
/// anything, lavapipe last), `cpu` (lavapipe only), or the first adapter whose name contains
/// the given text (case-insensitive).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum AdapterChoice {
    /// The fastest adapter present.
    #[default]
    Auto,
    /// The CPU adapter only.
    Cpu,
    /// By name.
    Name(String),
}

impl std::str::FromStr for AdapterChoice {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s.trim() {
            "" => Err("--adapter: expected auto, cpu or part of an adapter's name".into()),
            "auto" => Ok(Self::Auto),
            "cpu" => Ok(Self::Cpu),
            name => Ok(Self::Name(name.to_owned())),
        }
    }
}

impl std::fmt::Display for AdapterChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Auto => f.write_str("auto"),
            Self::Cpu => f.write_str("cpu"),
            Self::Name(n) => f.write_str(n),
        }
    }
}

static PROCESS_CHOICE: OnceLock<AdapterChoice> = OnceLock::new();

/// Sets the adapter choice of this process (the program's `--adapter`); the first call wins.
pub fn set_process_choice(choice: AdapterChoice) {
    let _ = PROCESS_CHOICE.set(choice);
}

/// The adapter choice of this process: what [`set_process_choice`] set, else `auto`.
pub fn process_choice() -> AdapterChoice {
    PROCESS_CHOICE.get().cloned().unwrap_or_default()
}

/// Every adapter wgpu sees on the Vulkan backend: (description, driver, device type).
pub fn list_adapters() -> Vec<(String, String, wgpu::DeviceType)> {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
    desc.backends = wgpu::Backends::VULKAN;
    let instance = wgpu::Instance::new(desc.with_env());
    pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
        .iter()
        .map(|a| {
            let i = a.get_info();
            (
                describe(&i),
                format!("{} {}", i.driver, i.driver_info),
                i.device_type,
            )
        })
        .collect()
}

/// A wgpu device and queue with the facts about them that the kernels need.
#[derive(Debug)]
pub struct GpuContext {
    /// The device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    /// Name, backend, driver of the adapter.
    pub info: wgpu::AdapterInfo,
    /// The limits the device was created with (the adapter's own).
    pub limits: wgpu::Limits,
    /// How long one wait may take.
    pub timeout: Duration,
}

fn describe(info: &wgpu::AdapterInfo) -> String {
    format!("{} ({:?}, {:?})", info.name, info.device_type, info.backend)
}

impl GpuContext {
    /// Creates a device on the adapter `choice` names.
    pub fn from_choice(choice: &AdapterChoice) -> Result<Self, GpuError> {
        match choice {
            AdapterChoice::Auto => Self::with_adapter_name(AdapterPreference::Fastest, None),
            AdapterChoice::Cpu => Self::with_adapter_name(AdapterPreference::Cpu, None),
            AdapterChoice::Name(n) => {
                Self::with_adapter_name(AdapterPreference::Fastest, Some(n.clone()))
            }
        }
    }

    /// Creates a device on this process's adapter choice ([`process_choice`]).
    pub fn for_process() -> Result<Self, GpuError> {
        Self::from_choice(&process_choice())
    }

    /// Creates a device on the adapter chosen by `WGPU_ADAPTER_NAME` or `pref`.
    pub fn new(pref: AdapterPreference) -> Result<Self, GpuError> {
        Self::with_adapter_name(pref, std::env::var("WGPU_ADAPTER_NAME").ok())
    }

    /// Creates a device on the adapter whose name contains `name` (case-insensitive) when given,
    /// else on the best adapter for `pref`.
    pub fn with_adapter_name(
        pref: AdapterPreference,
        name: Option<String>,
    ) -> Result<Self, GpuError> {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = wgpu::Backends::VULKAN;
        let instance = wgpu::Instance::new(desc.with_env());
        let adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()));
        let found = adapters
            .iter()
            .map(|a| describe(&a.get_info()))
            .collect::<Vec<_>>()
            .join(", ");

        let by_name = name;
        let chosen = if let Some(name) = &by_name {
            let name = name.to_lowercase();
            adapters
                .into_iter()
                .find(|a| a.get_info().name.to_lowercase().contains(&name))
        } else {
            let rank = |t: wgpu::DeviceType| -> Option<u8> {
                use wgpu::DeviceType::*;
                match (pref, t) {
                    (AdapterPreference::Cpu, Cpu) => Some(0),
                    (AdapterPreference::Cpu, _) => None,
                    (AdapterPreference::Fastest, DiscreteGpu) => Some(0),
                    (AdapterPreference::Fastest, IntegratedGpu) => Some(1),
                    (AdapterPreference::Fastest, VirtualGpu | Other) => Some(2),
                    (AdapterPreference::Fastest, Cpu) => Some(3),
                }
            };
            adapters
                .into_iter()
                .filter_map(|a| rank(a.get_info().device_type).map(|r| (r, a)))
                .min_by_key(|(r, _)| *r)
                .map(|(_, a)| a)
        };
        let wanted = match (&by_name, pref) {
            (Some(n), _) => format!("an adapter named like {n:?}"),
            (None, AdapterPreference::Cpu) => "a CPU adapter".to_owned(),
            (None, AdapterPreference::Fastest) => "any adapter".to_owned(),
        };
        let adapter = chosen.ok_or(GpuError::NoAdapter { wanted, found })?;
        let info = adapter.get_info();
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("mipslam"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            ..Default::default()
        }))
        .map_err(|source| GpuError::RequestDevice {
            adapter: describe(&info),
            cause: source,
        })?;
        Ok(Self {
            device,
            queue,
            info,
            limits,
            timeout: DEFAULT_TIMEOUT,
        })
    }

    /// One CPU-adapter context shared by the whole process (tests share it: creating a lavapipe
    /// device costs tens of milliseconds and each holds its own thread pool).
    pub fn shared_cpu() -> Result<&'static GpuContext, GpuError> {
        static CTX: OnceLock<Result<GpuContext, String>> = OnceLock::new();
        match CTX.get_or_init(|| GpuContext::new(AdapterPreference::Cpu).map_err(|e| e.to_string()))
        {
            Ok(ctx) => Ok(ctx),
            Err(msg) => Err(GpuError::NoAdapter {
                wanted: "a CPU adapter (shared context)".to_owned(),
                found: msg.clone(),
            }),
        }
    }

    /// A short human-readable description of the adapter.
    pub fn describe(&self) -> String {
        describe(&self.info)
    }

    /// Blocks until all submitted work is done, or fails after `self.timeout`.
    pub fn wait(&self) -> Result<(), GpuError> {
        self.device
            .poll(wgpu::PollType::Wait {
                submission_index: None,
                timeout: Some(self.timeout),
            })
            .map(|_| ())
            .map_err(|source| GpuError::Poll {
                timeout: self.timeout,
                cause: source,
            })
    }

    /// Fails when one binding of `bytes` would exceed the device's storage-binding limit.
    pub fn check_binding(&self, what: &str, bytes: u64) -> Result<(), GpuError> {
        let limit = self
            .limits
            .max_storage_buffer_binding_size
            .min(self.limits.max_buffer_size);
        if bytes > limit {
            return Err(GpuError::TooLarge {
                what: what.to_owned(),
                needed: bytes,
                limit,
            });
        }
        Ok(())
    }

    /// Compiles a WGSL shader.
    pub fn shader_module(&self, shader: shaders::Shader) -> wgpu::ShaderModule {
        self.device
            .create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(shader.file),
                source: wgpu::ShaderSource::Wgsl(shader.source.into()),
            })
    }

    /// A bind-group layout of buffers at bindings 0, 1, ... visible to compute shaders.
    pub fn bind_group_layout(
        &self,
        label: &str,
        buffers: &[wgpu::BufferBindingType],
    ) -> wgpu::BindGroupLayout {
        let types: Vec<wgpu::BindingType> = buffers.iter().map(|&ty| buffer_binding(ty)).collect();
        self.bind_group_layout_of(label, &types)
    }

    /// A bind-group layout of `types` at bindings 0, 1, ... visible to compute shaders
    /// ([`buffer_binding`], [`TEXTURE_F32`]).
    pub fn bind_group_layout_of(
        &self,
        label: &str,
        types: &[wgpu::BindingType],
    ) -> wgpu::BindGroupLayout {
        let entries: Vec<wgpu::BindGroupLayoutEntry> = types
            .iter()
            .enumerate()
            .map(|(i, &ty)| wgpu::BindGroupLayoutEntry {
                binding: i as u32,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty,
                count: None,
            })
            .collect();
        self.device
            .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                label: Some(label),
                entries: &entries,
            })
    }

    /// A bind group of whole buffers at bindings 0, 1, ... (the layout's order).
    pub fn bind_buffers(
        &self,
        label: &str,
        layout: &wgpu::BindGroupLayout,
        buffers: &[&wgpu::Buffer],
    ) -> wgpu::BindGroup {
        let resources: Vec<wgpu::BindingResource> =
            buffers.iter().map(|b| b.as_entire_binding()).collect();
        self.bind_resources(label, layout, &resources)
    }

    /// A bind group of `resources` at bindings 0, 1, ... (the layout's order).
    pub fn bind_resources(
        &self,
        label: &str,
        layout: &wgpu::BindGroupLayout,
        resources: &[wgpu::BindingResource<'_>],
    ) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = resources
            .iter()
            .enumerate()
            .map(|(i, r)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: r.clone(),
            })
            .collect();
        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(label),
            layout,
            entries: &entries,
        })
    }

    /// A compute pipeline for `entry` of `module` with explicit bind-group layouts.
    pub fn compute_pipeline_with(
        &self,
        module: &wgpu::ShaderModule,
        entry: &str,
        layouts: &[&wgpu::BindGroupLayout],
    ) -> wgpu::ComputePipeline {
        self.compute_pipeline_specialized(module, entry, layouts, &[])
    }

    /// [`Self::compute_pipeline_with`] with values for the module's `override` constants (the
    /// driver then compiles the branches they rule out away).
    pub fn compute_pipeline_specialized(
        &self,
        module: &wgpu::ShaderModule,
        entry: &str,
        layouts: &[&wgpu::BindGroupLayout],
        constants: &[(&str, f64)],
    ) -> wgpu::ComputePipeline {
        let layouts: Vec<Option<&wgpu::BindGroupLayout>> =
            layouts.iter().map(|l| Some(*l)).collect();
        let layout = self
            .device
            .create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                label: Some(entry),
                bind_group_layouts: &layouts,
                immediate_size: 0,
            });
        self.device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(entry),
                layout: Some(&layout),
                module,
                entry_point: Some(entry),
                compilation_options: wgpu::PipelineCompilationOptions {
                    constants,
                    ..Default::default()
                },
                cache: None,
            })
    }

    /// Copies `size` bytes of `src` (which needs `COPY_SRC`) back to the host.
    pub fn read_buffer(&self, src: &wgpu::Buffer, size: u64) -> Result<Vec<u8>, GpuError> {
        Ok(self.read_buffers(&[(src, size)])?.remove(0))
    }

    /// The first `size` bytes of each buffer, copied into one staging buffer and read back
    /// after one wait (one blocking round trip however many buffers).
    pub fn read_buffers(&self, srcs: &[(&wgpu::Buffer, u64)]) -> Result<Vec<Vec<u8>>, GpuError> {
        // Copies start at multiples of COPY_BUFFER_ALIGNMENT (4 bytes; sizes are too).
        let align = wgpu::COPY_BUFFER_ALIGNMENT;
        let mut offsets = Vec::with_capacity(srcs.len());
        let mut total = 0;
        for &(_, size) in srcs {
            offsets.push(total);
            total += size.div_ceil(align) * align;
        }
        let staging = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: total.max(align),
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut encoder = self
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        for (&(src, size), &offset) in srcs.iter().zip(&offsets) {
            encoder.copy_buffer_to_buffer(src, 0, &staging, offset, size);
        }
        self.queue.submit([encoder.finish()]);
        let (tx, rx) = std::sync::mpsc::channel();
        staging.slice(..).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.wait()?;
        match rx.recv_timeout(self.timeout) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(GpuError::Map(e.to_string())),
            Err(e) => return Err(GpuError::Map(format!("no map callback: {e}"))),
        }
        let bytes = {
            let mapped = staging
                .slice(..)
                .get_mapped_range()
                .map_err(|e| GpuError::Map(e.to_string()))?;
            srcs.iter()
                .zip(&offsets)
                .map(|(&(_, size), &offset)| {
                    mapped[offset as usize..(offset + size) as usize].to_vec()
                })
                .collect()
        };
        staging.unmap();
        Ok(bytes)
    }

    /// Creates a storage buffer initialised with `data`, checking the binding limit first.
    pub fn storage_buffer<T: bytemuck::Pod>(
        &self,
        label: &str,
        data: &[T],
    ) -> Result<wgpu::Buffer, GpuError> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let size = (bytes.len() as u64).max(4).next_multiple_of(4);
        self.check_binding(label, size)?;
        let buffer = self.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        if !bytes.is_empty() {
            self.queue.write_buffer(&buffer, 0, bytes);
        }
        Ok(buffer)
    }
}

/// The layout entry type of a whole buffer binding of `ty`.
pub fn buffer_binding(ty: wgpu::BufferBindingType) -> wgpu::BindingType {
    wgpu::BindingType::Buffer {
        ty,
        has_dynamic_offset: false,
        min_binding_size: None,
    }
}

/// The layout entry type of a 2D `texture_2d<f32>` read with `textureLoad` (unfilterable, so
/// `Rgba32Float` binds).
pub const TEXTURE_F32: wgpu::BindingType = wgpu::BindingType::Texture {
    sample_type: wgpu::TextureSampleType::Float { filterable: false },
    view_dimension: wgpu::TextureViewDimension::D2,
    multisampled: false,
};

/// Splits a count of workgroups into a 2D grid that respects the per-dimension limit; kernels
/// recover the linear index as `wg.y * groups_x + wg.x` and ignore indices past the count.
pub fn dispatch_grid(groups: u32, max_per_dim: u32) -> (u32, u32) {
    if groups <= max_per_dim {
        (groups.max(1), 1)
    } else {
        (max_per_dim, groups.div_ceil(max_per_dim))
    }
}

/// Reinterprets little-endian bytes read back from the GPU as `u32`s.
pub fn as_u32(bytes: &[u8]) -> &[u32] {
    bytemuck::cast_slice(bytes)
}
