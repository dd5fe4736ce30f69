//! What one load costs on the wgpu adapter, by where the data lives: a storage buffer, a
//! uniform buffer, workgroup memory, a texture, a private array, or nothing (ALU only). Each
//! kernel runs `ITERS` (default 4,096) iterations of one load and one FMA in 64 workgroups of
//! 64 invocations; the figure is the best of 20 calls divided by invocations x iterations.
//!
//! `cargo run --features wgpu --example lavapipe_loads`
//!
//! Why the fused kernel has a tiled layout for software rasterizers (README, "The fused
//! kernel"): Mesa 22.3's llvmpipe reads a storage buffer or workgroup memory one SIMD lane at a
//! time, so a vec4 costs about eight to ten times what it costs from a uniform buffer or a
//! texture; `shaders/propose_tiled.wgsl` keeps its weights and activations in textures. The figures measured on the
//! 2-core development machine are in `docs/lavapipe_loads.txt`.

fn main() {
    let instance =
        wgpu::Instance::new(wgpu::InstanceDescriptor::new_without_display_handle_from_env());
    let adapter = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions {
        // The adapter the fused kernel takes (`policy::fused`).
        power_preference: wgpu::PowerPreference::HighPerformance,
        ..Default::default()
    }))
    .expect("a wgpu adapter");
    let info = adapter.get_info();
    println!("adapter: {} ({})", info.name, info.driver_info);
    let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
        required_limits: adapter.limits(),
        ..Default::default()
    }))
    .expect("a device");
    let env = |k: &str, d: u32| {
        std::env::var(k)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(d)
    };
    let (iters, groups) = (env("ITERS", 4096), 64u32);
    let kernels = [
        (
            "storage buffer, f32, index differs by lane",
            "acc = fma(sb[(i * 64u + tid) & 4095u], acc, 1.0);",
        ),
        (
            "storage buffer, f32, same index",
            "acc = fma(sb[i & 4095u], acc, 1.0);",
        ),
        (
            "storage buffer, vec4, same index",
            "acc4 = fma(s4[i & 1023u], acc4, vec4<f32>(1.0));",
        ),
        (
            "uniform buffer, vec4, same index",
            "acc4 = fma(ub[i & 1023u], acc4, vec4<f32>(1.0));",
        ),
        (
            "uniform buffer, vec4, index differs",
            "acc4 = fma(ub[(i + tid) & 1023u], acc4, vec4<f32>(1.0));",
        ),
        (
            "workgroup memory, vec4, same index",
            "acc4 = fma(sh[i & 1023u], acc4, vec4<f32>(1.0));",
        ),
        (
            "texture, vec4, coordinate differs",
            "acc4 = fma(textureLoad(tx, vec2<u32>(tid & 63u, i & 63u), 0), acc4, vec4<f32>(1.0));",
        ),
        (
            "texture, vec4, same coordinate",
            "acc4 = fma(textureLoad(tx, vec2<u32>(0u, i & 63u), 0), acc4, vec4<f32>(1.0));",
        ),
        (
            "private array, f32, same index",
            "acc = fma(pv[i & 255u], acc, 1.0);",
        ),
        ("ALU only", "acc = fma(acc, acc, 1.0);"),
    ];
    let buffer = |usage| {
        device.create_buffer(&wgpu::BufferDescriptor {
            label: None,
            size: 16384,
            usage,
            mapped_at_creation: false,
        })
    };
    let (sb, ub) = (
        buffer(wgpu::BufferUsages::STORAGE),
        buffer(wgpu::BufferUsages::UNIFORM),
    );
    let out = buffer(wgpu::BufferUsages::STORAGE);
    let tex = device.create_texture(&wgpu::TextureDescriptor {
        label: None,
        size: wgpu::Extent3d {
            width: 64,
            height: 64,
            depth_or_array_layers: 1,
        },
        mip_level_count: 1,
        sample_count: 1,
        dimension: wgpu::TextureDimension::D2,
        format: wgpu::TextureFormat::Rgba32Float,
        usage: wgpu::TextureUsages::TEXTURE_BINDING,
        view_formats: &[],
    });
    let view = tex.create_view(&Default::default());
    println!("ns per invocation and iteration (one load + one FMA), {groups} x 64 invocations, {iters} iterations:");
    for (name, body) in kernels {
        // The private array is filled at run time (not a constant the compiler could fold);
        // workgroup memory and the array are declared into the result only where the kernel
        // reads them.
        let pv_init = if body.contains("pv[") {
            "for (var j = 0u; j < 256u; j++) { pv[j] = f32(j ^ tid); }"
        } else {
            ""
        };
        let tail = match (body.contains("sh["), body.contains("pv[")) {
            (true, _) => " + sh[tid].x",
            (_, true) => " + pv[tid]",
            _ => "",
        };
        let src = format!(
            r#"
@group(0) @binding(0) var<storage, read> sb: array<f32>;
@group(0) @binding(1) var<storage, read> s4: array<vec4<f32>>;
@group(0) @binding(2) var<uniform> ub: array<vec4<f32>, 1024>;
@group(0) @binding(3) var<storage, read_write> o: array<f32>;
@group(0) @binding(4) var tx: texture_2d<f32>;
var<workgroup> sh: array<vec4<f32>, 1024>;
@compute @workgroup_size(64)
fn main(@builtin(local_invocation_index) tid: u32, @builtin(workgroup_id) wid: vec3<u32>) {{
  var acc = f32(tid);
  var acc4 = vec4<f32>(f32(tid));
  var pv: array<f32, 256>;
  {pv_init}
  for (var i = 0u; i < {iters}u; i++) {{ {body} }}
  o[wid.x * 64u + tid] = acc + acc4.x + acc4.y + acc4.z + acc4.w{tail};
}}"#
        );
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: None,
            source: wgpu::ShaderSource::Wgsl(src.into()),
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: None,
            layout: None,
            module: &module,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: None,
        });
        // The automatic layout holds only the bindings the kernel uses.
        let mut entries = vec![wgpu::BindGroupEntry {
            binding: 3,
            resource: out.as_entire_binding(),
        }];
        for (binding, var, buf) in [(0, "sb[", &sb), (1, "s4[", &sb), (2, "ub[", &ub)] {
            if body.contains(var) {
                entries.push(wgpu::BindGroupEntry {
                    binding,
                    resource: buf.as_entire_binding(),
                });
            }
        }
        if body.contains("tx,") {
            entries.push(wgpu::BindGroupEntry {
                binding: 4,
                resource: wgpu::BindingResource::TextureView(&view),
            });
        }
        let bg = device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &pipeline.get_bind_group_layout(0),
            entries: &entries,
        });
        let mut best = f64::MAX;
        for _ in 0..20 {
            let t = std::time::Instant::now();
            let mut enc = device.create_command_encoder(&Default::default());
            {
                let mut pass = enc.begin_compute_pass(&Default::default());
                pass.set_pipeline(&pipeline);
                pass.set_bind_group(0, &bg, &[]);
                pass.dispatch_workgroups(groups, 1, 1);
            }
            queue.submit([enc.finish()]);
            device
                .poll(wgpu::PollType::Wait {
                    submission_index: None,
                    timeout: None,
                })
                .expect("the device answers");
            best = best.min(t.elapsed().as_secs_f64());
        }
        let n = groups as f64 * 64.0 * iters as f64;
        println!("{name:45} {:7.2}", best * 1e9 / n);
    }
}
