//! Why the `pachs` binary and benches use mimalloc: flex's matmul at the critic's shapes under
//! glibc's default malloc, then again after telling glibc to keep freed memory (the behaviour
//! mimalloc has). `cargo run --release --example matmul_probe`
//!
//! glibc serves blocks above its mmap threshold with fresh pages and trims the heap top back
//! to the OS on free, so every forward's activations (16 MB at 16384 rows x 256) are
//! page-faulted in again; measured on the 2-core development machine, about 2x per matmul.

use burn::tensor::{Device, Tensor, TensorData};

fn ms_per_call(x: &Tensor<2>, w: &Tensor<2>, reps: usize) -> f64 {
    let _ = x.clone().matmul(w.clone()).into_data();
    let t = std::time::Instant::now();
    for _ in 0..reps {
        let _ = x.clone().matmul(w.clone()).into_data();
    }
    t.elapsed().as_secs_f64() * 1e3 / reps as f64
}

fn main() {
    let d = Device::flex();
    let shapes = [(4096, 27, 256), (16384, 27, 256), (16384, 256, 256)];
    let inputs: Vec<_> = shapes
        .iter()
        .map(|&(m, k, n)| {
            (
                Tensor::<2>::from_data(TensorData::new(vec![0.1f32; m * k], [m, k]), &d),
                Tensor::<2>::from_data(TensorData::new(vec![0.01f32; k * n], [k, n]), &d),
            )
        })
        .collect();
    let default: Vec<f64> = inputs.iter().map(|(x, w)| ms_per_call(x, w, 10)).collect();
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    unsafe {
        // Keep every freed block in the process.
        libc::mallopt(libc::M_MMAP_THRESHOLD, 1 << 30);
        libc::mallopt(libc::M_TRIM_THRESHOLD, i32::MAX);
    }
    let kept: Vec<f64> = inputs.iter().map(|(x, w)| ms_per_call(x, w, 10)).collect();
    for (i, (m, k, n)) in shapes.iter().enumerate() {
        println!(
            "{m}x{k} @ {k}x{n}: {:.2} ms with the default malloc, {:.2} ms keeping freed memory ({:.2}x)",
            default[i],
            kept[i],
            default[i] / kept[i]
        );
    }
}
