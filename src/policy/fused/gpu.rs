//! What both layouts of the fused kernel share: its error type, the per-call buffers and the
//! submission that reads the answers back.

/// Threads per workgroup.
pub const WORKGROUP: usize = 64;
/// Largest action dimension the kernel's head layout supports (the two heads share a row of
/// at least `WORKGROUP` values).
pub const MAX_ACTION_DIM: usize = WORKGROUP / 2;
/// Most rows one workgroup handles (4 or 8: rows come in groups of 4).
pub const MAX_ROWS_PER_GROUP: usize = 8;

/// The longest one call may take on the device before it is reported as failed.
pub const CALL_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(60);

/// An absent offset in the kernels' layer tables.
pub(crate) const NONE: u32 = u32::MAX;

/// Why the fused kernel cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FusedError {
    /// No adapter, or the device could not be created.
    #[error("no usable wgpu adapter for the fused kernel: {0}")]
    NoAdapter(String),
    /// The model's shapes are outside what the kernel supports.
    #[error("the fused kernel does not support this model: {0}")]
    Unsupported(String),
    /// A wgpu call failed (validation, device lost, out of memory, a call that did not
    /// finish within [`CALL_TIMEOUT`]).
    #[error("fused kernel: {0}")]
    Device(String),
    /// A call's buffers do not match its declared shape.
    #[error("shape mismatch: {0}")]
    Shape(String),
    /// A setting of the kernel itself is wrong (e.g. an unknown `PACHS_FUSED_KERNEL`).
    #[error("fused kernel: {0}")]
    InvalidOption(String),
}

/// Workgroups for `rows` rows, `per_group` each: `(x, y)` with `x <= 65,535`.
pub(crate) fn grid(rows: usize, per_group: usize) -> (u32, u32) {
    let groups = rows.div_ceil(per_group).max(1) as u32;
    let x = groups.min(65_535);
    (x, groups.div_ceil(x))
}

/// The per-call buffers both layouts use, of the given sizes in floats: observations (in),
/// actions (noise in, actions out), Q values, and the staging copy that is read back.
pub(crate) fn io_buffers(
    device: &wgpu::Device,
    obs: usize,
    actions: usize,
    q: usize,
    staging: usize,
) -> [wgpu::Buffer; 4] {
    use wgpu::BufferUsages as U;
    let buf = |label: &str, floats: usize, usage: wgpu::BufferUsages| {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: Some(label),
            size: (4 * floats as u64).max(16),
            usage,
            mapped_at_creation: false,
        })
    };
    [
        buf("observations", obs, U::STORAGE | U::COPY_DST),
        buf("actions", actions, U::STORAGE | U::COPY_DST | U::COPY_SRC),
        buf("q", q, U::STORAGE | U::COPY_SRC),
        buf("staging", staging, U::MAP_READ | U::COPY_DST),
    ]
}

/// Records the copy of the first `pairs * read_ad` actions and `pairs` Q values into staging,
/// submits `enc` and reads them back: `(actions, q)`.
pub(crate) fn submit_and_read_back(
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    mut enc: wgpu::CommandEncoder,
    [actions, q, staging]: [&wgpu::Buffer; 3],
    pairs: usize,
    read_ad: usize,
) -> Result<(Vec<f32>, Vec<f32>), FusedError> {
    let act_bytes = (4 * pairs * read_ad) as u64;
    if act_bytes > 0 {
        enc.copy_buffer_to_buffer(actions, 0, staging, 0, act_bytes);
    }
    enc.copy_buffer_to_buffer(q, 0, staging, act_bytes, (4 * pairs) as u64);
    queue.submit([enc.finish()]);
    let mut vals = readback(device, staging, act_bytes + (4 * pairs) as u64)?;
    let q = vals.split_off(pairs * read_ad);
    Ok((vals, q))
}

/// Maps the first `bytes` of `staging` (a copy into it has been submitted), waits for it (at
/// most [`CALL_TIMEOUT`]) and returns its floats.
pub(crate) fn readback(
    device: &wgpu::Device,
    staging: &wgpu::Buffer,
    bytes: u64,
) -> Result<Vec<f32>, FusedError> {
    let slice = staging.slice(..bytes);
    let (tx, rx) = std::sync::mpsc::channel();
    slice.map_async(wgpu::MapMode::Read, move |r| {
        let _ = tx.send(r);
    });
    device
        .poll(wgpu::PollType::Wait {
            submission_index: None,
            timeout: Some(CALL_TIMEOUT),
        })
        .map_err(|e| FusedError::Device(format!("poll: {e}")))?;
    rx.recv()
        .map_err(|_| FusedError::Device("the readback was dropped".into()))?
        .map_err(|e| FusedError::Device(format!("readback: {e}")))?;
    let out = {
        let view = slice
            .get_mapped_range()
            .map_err(|e| FusedError::Device(format!("readback: {e}")))?;
        bytemuck::cast_slice::<u8, f32>(&view).to_vec()
    };
    staging.unmap();
    Ok(out)
}
