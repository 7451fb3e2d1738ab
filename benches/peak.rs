//! The machine's measured peak for the training step's products: the `gemm` crate's f32
//! product (what the crate's layers call) at the shape of a batch-4096 layer,
//! 4096 × 128 × 128, and at a large square one, 1024³, on 1 and 2 threads. Written to
//! `target/suffice/peak.json` as GFLOP/s; `benches/baseline/run.sh` runs it beside the
//! training step and reports the step as a share of it, so a slow phase of the machine
//! moves both. `cargo bench --bench peak`.

use std::time::Instant;

/// GFLOP/s of `dst = a · b` with `a` (m, k), `b` (k, n), all row-major, the best of
/// `rounds` rounds of `reps` products.
fn gflops(m: usize, k: usize, n: usize, threads: usize, reps: usize, rounds: usize) -> f64 {
    let a: Vec<f32> = (0..m * k)
        .map(|i| ((i * 7919) % 1000) as f32 / 1000.0)
        .collect();
    let b: Vec<f32> = (0..k * n)
        .map(|i| ((i * 104_729) % 1000) as f32 / 1000.0)
        .collect();
    let mut dst = vec![0f32; m * n];
    let parallelism = match threads {
        1 => gemm::Parallelism::None,
        t => gemm::Parallelism::Rayon(t),
    };
    let mut product = || {
        // SAFETY: `a` is m × k, `b` k × n and `dst` m × n, row-major, as the strides
        // below say; the three are distinct allocations.
        unsafe {
            gemm::gemm(
                m,
                n,
                k,
                dst.as_mut_ptr(),
                1,
                n as isize,
                false,
                a.as_ptr(),
                1,
                k as isize,
                b.as_ptr(),
                1,
                n as isize,
                0.0,
                1.0,
                false,
                false,
                false,
                parallelism,
            );
        }
    };
    for _ in 0..reps.min(3) {
        product();
    }
    let mut best = 0f64;
    for _ in 0..rounds {
        let t = Instant::now();
        for _ in 0..reps {
            product();
        }
        let s = t.elapsed().as_secs_f64();
        best = best.max(2.0 * (m * k * n * reps) as f64 / s / 1e9);
    }
    std::hint::black_box(&dst);
    best
}

fn main() -> std::process::ExitCode {
    let mut fields = Vec::new();
    println!("gemm f32 peak, GFLOP/s (best of 5 rounds)");
    for threads in [1, 2] {
        let layer = gflops(4096, 128, 128, threads, 200, 5);
        let square = gflops(1024, 1024, 1024, threads, 10, 5);
        println!("  {threads} thread(s): 4096×128×128 {layer:.1}, 1024³ {square:.1}");
        fields.push(format!(
            "\"layer_{threads}\":{layer},\"square_{threads}\":{square}"
        ));
    }
    let json = format!("{{{}}}\n", fields.join(","));
    match suffice::io::write_atomic(
        std::path::Path::new("target/suffice/peak.json"),
        json.as_bytes(),
    ) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            std::process::ExitCode::FAILURE
        }
    }
}
