//! The GPU rendering backend: wgpu compute kernels that trace the primary rays and run the
//! estimators on the GPU, with the CPU path (`estimator`) as their reference.
//!
//! This is the only module that uses wgpu. A [`GpuContext`] (instance, adapter, device, queue)
//! is created once per run and handed to every kernel. The WGSL sources live in the top-level
//! `shaders/` folder and are embedded at compile time ([`shaders`]); the structs that cross
//! between host and GPU are in [`layout`], each with its size and field offsets asserted at
//! compile time so that they cannot drift from their WGSL twins.
//!
//! On a machine without a GPU, Mesa's lavapipe (a Vulkan driver on the CPU, `llvmpipe`) is an
//! adapter like any other; `scripts/install-deps` installs it, and CI runs the GPU tests on it.

pub mod estimator;
pub mod kernels;
pub mod layout;
pub mod particle_filter;
pub mod scene;
pub mod shaders;

use crate::error::{Error, Result};

/// The device and queue every kernel runs on, with the adapter they came from.
#[derive(Debug)]
pub struct GpuContext {
    adapter: wgpu::Adapter,
    device: wgpu::Device,
    queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
}

impl GpuContext {
    /// The first adapter wgpu offers (high-performance preference; `WGPU_BACKEND` and
    /// `WGPU_ADAPTER_NAME` choose among several), with a device of the adapter's own limits.
    ///
    /// # Errors
    /// [`Error::Gpu`] when there is no adapter or the device cannot be created.
    pub fn new() -> Result<Self> {
        let instance =
            wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
        let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
            power_preference: wgpu::PowerPreference::HighPerformance,
            ..Default::default()
        }))
        .map_err(|e| Error::gpu(None, format!("no GPU adapter found ({e})")))?;
        Self::with_adapter(adapter)
    }

    /// A context on a given adapter.
    ///
    /// # Errors
    /// [`Error::Gpu`] when the device cannot be created.
    pub fn with_adapter(adapter: wgpu::Adapter) -> Result<Self> {
        let info = adapter.get_info();
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("dynibl"),
            required_features: wgpu::Features::empty(),
            required_limits: limits,
            ..Default::default()
        }))
        .map_err(|e| {
            Error::gpu(
                None,
                format!("cannot open a device on `{}`: {e}", info.name),
            )
        })?;
        Ok(GpuContext {
            adapter,
            device,
            queue,
            info,
        })
    }

    /// The adapter's name and backend, e.g. `llvmpipe (LLVM 15.0.6, 256 bits) (Vulkan)`.
    pub fn description(&self) -> String {
        format!("{} ({:?})", self.info.name, self.info.backend)
    }

    /// What wgpu says about the adapter.
    pub fn info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    /// The adapter.
    pub fn adapter(&self) -> &wgpu::Adapter {
        &self.adapter
    }

    /// The device.
    pub fn device(&self) -> &wgpu::Device {
        &self.device
    }

    /// The queue.
    pub fn queue(&self) -> &wgpu::Queue {
        &self.queue
    }
}
