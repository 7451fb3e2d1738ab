//! Throughput and latency of the hot paths, printed as a table and written to
//! `target/suffice/bench.json`. Run: `cargo bench --bench throughput`.
//!
//! - one primal–dual training step of the paper's MLP (8 → 128 → 128 → 3, PReLU, MSE
//!   objective, one constraint, Adam), at batch 256 and 4096: samples/s;
//! - the input gradient of the frozen MLP at batch 64: calls/s;
//! - one constrained ball-paddle decision (50 primal–dual iterations, batch 1, residual
//!   model): median latency, through candle autograd and through the host fast path;
//! - one receding-horizon decision of the pendulum example's controller (`lab::pendulum::mpc`, `T = 20`, 30
//!   iterations, host path) through a network of its size: median latency;
//! - one solver step of `min ‖x‖²` over 10 variables with 5 linear inequalities: µs/step;
//!
//! `benches/baseline/run.sh` runs the PyTorch (and Cooper) side in the same go and prints
//! the ratios.

use lab::ball_paddle::{analytic, controller, tasks};
use lab::pendulum::mpc;

use candle_core::{DType, Device, Module, Tensor, Var};

// The binaries' allocator when they are built (feature `cli`, the default); with
// `--no-default-features` the system's, as a library user gets.
#[cfg(feature = "cli")]
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;
use candle_nn::{VarBuilder, VarMap};
use std::collections::HashMap;
use std::time::Instant;
use suffice::control::{ActionSolver, input_gradient};
use suffice::prelude::*;

fn data(rows: usize, seed: u64) -> Result<Dataset> {
    lab::train::uniform_data(rows, [3, 5, 3], seed)
}

/// The best of `ROUNDS` rounds of `steps` steps: this machine's slow spells only ever
/// lower a round, and `compiled.py` and `torch_bench.py` time their steps the same way.
const ROUNDS: usize = 5;

fn train_throughput(batch: usize, steps: u64) -> Result<f64> {
    train_throughput_with(batch, 128, (1, false), steps, ROUNDS)
}

fn train_throughput_width(batch: usize, width: usize, steps: u64) -> Result<f64> {
    train_throughput_with(batch, width, (1, false), steps, 1)
}

/// Training samples/s of the MLP `8 → width → width → 3` with `constraints.0` error-norm
/// constraints (tolerances 0.1, 0.11, …: the same function, distinct multipliers); with
/// `constraints.1` they share one `Arc` of it, so each batch evaluates it once.
fn train_throughput_with(
    batch: usize,
    width: usize,
    constraints: (usize, bool),
    steps: u64,
    rounds: usize,
) -> Result<f64> {
    let (constraints, share) = constraints;
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let cfg = MlpConfig {
        hidden: vec![width, width],
        ..MlpConfig::paper(8, 3)
    };
    let net = Mlp::seeded(&cfg, &vm, "net", 1, &dev)?;
    let shared: suffice::function::SharedFn = std::sync::Arc::new(ErrorNorm);
    let mut builder = ConstrainedProblem::builder().objective(SquaredError, everywhere());
    for i in 0..constraints {
        let name = if i == 0 {
            "error".to_string()
        } else {
            format!("error{i}")
        };
        let h: suffice::function::SharedFn = match share {
            true => shared.clone(),
            false => std::sync::Arc::new(ErrorNorm),
        };
        builder = builder.constraint(name, h, everywhere(), 0.1 + 0.01 * i as f64);
    }
    let problem = builder.build()?;
    let mut learning = ModelLearning::new(
        problem,
        net,
        vm.all_vars(),
        data(16_384, 2)?,
        batch,
        3,
        &dev,
    )?;
    let mut solver = PrimalDualConfig::default().build()?;
    for _ in 0..10 {
        solver.step(&mut learning)?;
    }
    let mut best = 0f64;
    for _ in 0..rounds {
        let t = Instant::now();
        for _ in 0..steps {
            solver.step(&mut learning)?;
        }
        best = best.max(steps as f64 * batch as f64 / t.elapsed().as_secs_f64());
    }
    Ok(best)
}

fn frozen_mlp() -> Result<Mlp> {
    let vm = VarMap::new();
    Mlp::seeded(&MlpConfig::paper(8, 3), &vm, "net", 1, &Device::Cpu)?;
    let data = vm
        .data()
        .lock()
        .map_err(|_| Error::invalid("varmap", "poisoned"))?;
    let t: HashMap<String, Tensor> = data
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().detach()))
        .collect();
    Mlp::new(
        &MlpConfig::paper(8, 3),
        VarBuilder::from_tensors(t, DType::F32, &Device::Cpu).pp("net"),
    )
}

fn input_gradient_rate(calls: usize) -> Result<f64> {
    let net = frozen_mlp()?;
    let x = data(64, 4)?.batch(&(0..64).collect::<Vec<_>>(), &Device::Cpu)?;
    let f = |t: &Tensor| -> Result<Tensor> { Ok(net.forward(t)?) };
    for _ in 0..20 {
        input_gradient(f, x.input())?;
    }
    let t = Instant::now();
    for _ in 0..calls {
        input_gradient(f, x.input())?;
    }
    Ok(calls as f64 / t.elapsed().as_secs_f64())
}

/// The same input gradient through the host path (`HostMlp::forward_rows`, `vjp_rows`).
fn host_input_gradient_rate(calls: usize) -> Result<f64> {
    let mut net = suffice::model::HostMlp::from_mlp(&frozen_mlp()?)?;
    let x = data(64, 4)?.batch(&(0..64).collect::<Vec<_>>(), &Device::Cpu)?;
    let x: Vec<f32> = x.input().flatten_all()?.to_vec1()?;
    let ones = vec![1.0f32; 64 * net.output_dim()];
    let mut call = || -> Result<Vec<f32>> {
        net.forward_rows(&x)?;
        net.vjp_rows(&ones)
    };
    for _ in 0..20 {
        call()?;
    }
    let t = Instant::now();
    for _ in 0..calls {
        std::hint::black_box(call()?);
    }
    Ok(calls as f64 / t.elapsed().as_secs_f64())
}

fn decision_latency(decisions: usize) -> Result<(f64, f64)> {
    let model = suffice::model::Residual::new(
        analytic::Analytic {
            alpha: 0.85,
            roll_error: 0.1,
        },
        frozen_mlp()?,
    );
    let mut cfg = controller::control_config(50);
    cfg.tol = 0.0; // always the full 50 iterations
    let solver = ActionSolver::new(cfg)?;
    let tasks = tasks::Task::list(decisions, 7);
    let mut rng = Rng::seed_from(8);
    let mut times = Vec::with_capacity(decisions);
    for task in &tasks {
        let s = [controller::Situation {
            v_in: nalgebra::Vector3::new(
                rng.uniform(-0.5, 0.5),
                rng.uniform(-0.5, 0.5),
                -rng.uniform(3.0, 4.5),
            ),
            at: nalgebra::Vector2::new(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0)),
            task,
        }];
        let t = Instant::now();
        let problem = controller::PaddleProblem::new(&model, &s, &Device::Cpu)?;
        let start = Tensor::new(&[[0.0f32, 0.0, 0.5, 0.0, 0.0]], &Device::Cpu)?;
        let d = solver.solve(&problem, &start, None)?;
        times.push(t.elapsed().as_secs_f64());
        assert_eq!(d.iterations, 50);
    }
    times.sort_by(f64::total_cmp);
    let median = times[times.len() / 2];
    Ok((
        median * 1e3,
        1.0 / (times.iter().sum::<f64>() / times.len() as f64),
    ))
}

fn host_decision_latency(decisions: usize) -> Result<(f64, f64)> {
    let mut host = suffice::model::HostMlp::from_mlp(&frozen_mlp()?)?;
    let base = analytic::Analytic {
        alpha: 0.85,
        roll_error: 0.1,
    };
    let mut cfg = controller::control_config(50);
    cfg.tol = 0.0;
    let solver = ActionSolver::new(cfg)?;
    let tasks = tasks::Task::list(decisions, 7);
    let mut rng = Rng::seed_from(8);
    let mut times = Vec::with_capacity(decisions);
    for task in &tasks {
        let v_in = nalgebra::Vector3::new(
            rng.uniform(-0.5, 0.5),
            rng.uniform(-0.5, 0.5),
            -rng.uniform(3.0, 4.5),
        );
        let at = nalgebra::Vector2::new(rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0));
        let t = Instant::now();
        let mut p = controller::HostPaddle {
            base,
            net: &mut host,
            v_in,
            at,
            task,
        };
        let d = solver.solve_host(&mut p, &[0.0, 0.0, 0.5, 0.0, 0.0], None)?;
        times.push(t.elapsed().as_secs_f64());
        assert_eq!(d.iterations, 50);
    }
    times.sort_by(f64::total_cmp);
    Ok((
        times[times.len() / 2] * 1e3,
        1.0 / (times.iter().sum::<f64>() / times.len() as f64),
    ))
}

/// One receding-horizon decision of the pendulum example's controller (`T = 20`, 30 Adam
/// iterations, one stage constraint per step and one final, the host path) through a
/// network of its size (3 → 64 → 64 → 2, PReLU, increments): median ms and decisions/s.
/// Each decision starts from a new state with the last plan shifted.
/// Also: how many decisions were solved to the KKT tolerance (1e-6), and the median
/// residual.
fn horizon_decision_latency(decisions: usize) -> Result<(f64, f64, usize, f64)> {
    let vm = VarMap::new();
    let cfg = MlpConfig {
        input: 3,
        hidden: vec![64, 64],
        output: 2,
        activation: Activation::Prelu,
    };
    let net = Mlp::seeded(&cfg, &vm, "net", 1, &Device::Cpu)?;
    let mut problem = mpc::Balance {
        model: mpc::Model::learned(&suffice::model::HostMlp::from_mlp(&net)?),
    };
    let mut policy = mpc::policy()?;
    let mut rng = Rng::seed_from(9);
    let mut times = Vec::with_capacity(decisions);
    let mut residuals = Vec::with_capacity(decisions);
    let mut solved = 0;
    for _ in 0..decisions {
        let s0 = [rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5)];
        let t = Instant::now();
        let d = policy.decide(&mut problem, &s0, None)?;
        times.push(t.elapsed().as_secs_f64());
        assert_eq!(d.iterations, 30);
        solved += d.status.converged() as usize;
        residuals.push(d.status.kkt.max());
    }
    times.sort_by(f64::total_cmp);
    residuals.sort_by(f64::total_cmp);
    Ok((
        times[times.len() / 2] * 1e3,
        1.0 / (times.iter().sum::<f64>() / times.len() as f64),
        solved,
        residuals[residuals.len() / 2],
    ))
}

struct SmallQp {
    x: Var,
    a: Tensor,
    b: Vec<f64>,
    /// All constraints as one tensor ([`Evaluation::stacked`]), or one scalar each.
    stacked: bool,
    /// `a · x` by [`suffice::ops::matmul`] (thread count cached) or, as a hand-written
    /// model would call it, candle's `matmul` (the topology lookup at every call by default).
    cached: bool,
}

impl StochasticProblem for SmallQp {
    fn constraint_names(&self) -> Vec<String> {
        (0..self.b.len()).map(|i| format!("c{i}")).collect()
    }
    fn tolerances(&self) -> Vec<f64> {
        self.b.clone()
    }
    fn params(&self) -> Vec<Var> {
        vec![self.x.clone()]
    }
    fn draw(&mut self) -> Result<()> {
        Ok(())
    }
    fn evaluate(&self) -> Result<Evaluation> {
        let x = self.x.as_tensor();
        let x1 = x.unsqueeze(1)?;
        let ax = if self.cached {
            suffice::ops::matmul(&self.a, &x1)?
        } else {
            self.a.matmul(&x1)?
        }
        .squeeze(1)?;
        if self.stacked {
            return Ok(Evaluation::stacked(x.sqr()?.sum_all()?, ax));
        }
        Ok(Evaluation::new(
            x.sqr()?.sum_all()?,
            (0..self.b.len())
                .map(|i| Ok(ax.get(i)?))
                .collect::<Result<_>>()?,
        ))
    }
}

/// The small problem's data, `(A (5 × 10, row-major), b)`; written to
/// `target/suffice/small_problem.json` so that the Cooper side solves the same instance.
fn small_problem_data() -> (Vec<f32>, Vec<f32>) {
    let mut rng = Rng::seed_from(5);
    let a: Vec<f32> = (0..50).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
    // x = 0 is infeasible for b < 0: the constraints bind.
    let b: Vec<f32> = (0..5).map(|_| -rng.uniform(0.1, 0.5) as f32).collect();
    (a, b)
}

/// `m` random constraints `a_i · x ≤ a_i · x₀ + s_i` over 10 variables: feasible (at
/// `x₀`), and some violated at `x = 0`, so they bind. Row-major `A (m × 10)` and `b`.
fn many_constraints_data(m: usize) -> (Vec<f32>, Vec<f32>) {
    let mut rng = Rng::seed_from(50 + m as u64);
    let x0: Vec<f32> = (0..10).map(|_| rng.uniform(-0.5, 0.5) as f32).collect();
    let a: Vec<f32> = (0..m * 10).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
    let b = (0..m)
        .map(|i| {
            let ax: f32 = (0..10).map(|j| a[i * 10 + j] * x0[j]).sum();
            ax + rng.uniform(0.05, 0.3) as f32
        })
        .collect();
    (a, b)
}

fn small_problem() -> Result<(SmallQp, PrimalDual)> {
    let (a, b) = small_problem_data();
    qp_with(a, b, false, 0.05)
}

/// The dual step for `m` constraints: 0.05 at 5, shrinking as `1/m` (with all of them
/// pulling on `x` a fixed step diverges; both sides use the same).
fn dual_lr(m: usize) -> f64 {
    0.25 / m as f64
}

fn qp_with(a: Vec<f32>, b: Vec<f32>, stacked: bool, dual_lr: f64) -> Result<(SmallQp, PrimalDual)> {
    let dev = Device::Cpu;
    let m = b.len();
    let qp = SmallQp {
        x: Var::from_tensor(&Tensor::zeros(10, DType::F32, &dev)?)?,
        a: Tensor::from_vec(a, (m, 10), &dev)?,
        b: b.iter().map(|&v| f64::from(v)).collect(),
        stacked,
        cached: true,
    };
    let solver = PrimalDualConfig {
        primal: PrimalConfig::sgd(0.05),
        dual: DualConfig::GradientAscent { lr: dual_lr },
        ..Default::default()
    }
    .build()?;
    Ok((qp, solver))
}

fn small_step_micros(steps: usize, cached: bool) -> Result<f64> {
    let (mut qp, solver) = small_problem()?;
    qp.cached = cached;
    step_micros(qp, solver, steps)
}

fn step_micros(mut qp: SmallQp, mut solver: PrimalDual, steps: usize) -> Result<f64> {
    for _ in 0..50 {
        solver.step(&mut qp)?;
    }
    let t = Instant::now();
    for _ in 0..steps {
        solver.step(&mut qp)?;
    }
    Ok(t.elapsed().as_secs_f64() / steps as f64 * 1e6)
}

/// `x` after 2 050 steps from `x = 0, λ = 0`: Cooper's side reports the same, for
/// comparing accuracy at equal steps.
fn small_problem_x() -> Result<Vec<f32>> {
    let (mut qp, mut solver) = small_problem()?;
    for _ in 0..2050 {
        solver.step(&mut qp)?;
    }
    Ok(qp.x.as_tensor().to_vec1()?)
}

/// Per constraint count: µs per step with the constraints stacked and one tensor each,
/// and `x` after 2 050 stacked steps; each instance written for the Cooper side.
fn constraint_rows(k: usize) -> Result<String> {
    let mut fields = Vec::new();
    for m in [5usize, 50, 500] {
        let (a, b) = many_constraints_data(m);
        let lr = dual_lr(m);
        let (qp, solver) = qp_with(a.clone(), b.clone(), true, lr)?;
        let stacked = step_micros(qp, solver, 4000 / k)?;
        let (qp, solver) = qp_with(a.clone(), b.clone(), false, lr)?;
        let list = step_micros(qp, solver, (4000 / k).min(40_000 / m))?;
        let (mut qp, mut solver) = qp_with(a.clone(), b.clone(), true, lr)?;
        for _ in 0..2050 {
            solver.step(&mut qp)?;
        }
        let x: Vec<f32> = qp.x.as_tensor().to_vec1()?;
        suffice::io::write_atomic(
            std::path::Path::new(&format!("target/suffice/constraints_{m}.json")),
            format!(
                "{{\"a\":{},\"b\":{},\"dual_lr\":{lr}}}\n",
                json_list(&a),
                json_list(&b)
            )
            .as_bytes(),
        )?;
        println!(
            "small problem, {m:>3} constraints {stacked:>8.1} µs/step stacked, {list:>8.1} one tensor each"
        );
        fields.push(format!(
            "\"m{m}_step_us\":{stacked},\"m{m}_list_step_us\":{list},\"m{m}_x\":{}",
            json_list(&x)
        ));
    }
    Ok(fields.join(","))
}

fn json_list(v: &[f32]) -> String {
    let items: Vec<String> = v.iter().map(|x| format!("{x:e}")).collect();
    format!("[{}]", items.join(","))
}

/// Forward and backward of PReLU on a (4096, 128) activation: fused against candle's
/// elementwise form, side by side (µs per call).
fn prelu_side_by_side(calls: usize) -> Result<(f64, f64)> {
    let dev = Device::Cpu;
    let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (4096, 128), &dev)?)?;
    let a = Var::from_tensor(&Tensor::full(0.25f32, 128, &dev)?)?;
    let elementwise = |x: &Tensor, a: &Tensor| -> candle_core::Result<Tensor> {
        let r = x.relu()?;
        r.clone() + (x - r)?.broadcast_mul(a)?
    };
    let time = |fused: bool| -> Result<f64> {
        let t = Instant::now();
        for _ in 0..calls {
            let y = if fused {
                suffice::ops::prelu(x.as_tensor(), a.as_tensor())?
            } else {
                elementwise(x.as_tensor(), a.as_tensor())?
            };
            y.sum_all()?.backward()?;
        }
        Ok(t.elapsed().as_secs_f64() / calls as f64 * 1e6)
    };
    time(true)?;
    time(false)?;
    Ok((time(true)?, time(false)?))
}

/// Training samples/s over batch sizes and hidden widths, then the step's time with 1, 10
/// and 100 constraints (`-- --scaling`); also written to `target/suffice/scaling.json`
/// (keys `w{width}_b{batch}`, `k{constraints}_step_us`) for `baseline/scaling.sh`.
fn scaling() -> Result<()> {
    let widths = [64usize, 128, 256];
    let mut json = Vec::new();
    print!("{:>8}", "batch");
    for w in widths {
        print!(" {:>14}", format!("width {w}"));
    }
    println!("   (training samples/s)");
    for batch in [64usize, 256, 1024, 4096, 16_384] {
        print!("{batch:>8}");
        for w in widths {
            let steps = (200_000 / (batch * w / 64).max(1)).clamp(20, 400) as u64;
            let rate = train_throughput_width(batch, w, steps)?;
            json.push(format!("\"w{w}_b{batch}\":{rate:.1}"));
            print!(" {rate:>14.0}");
        }
        println!();
    }
    for k in [1usize, 10, 100] {
        let micros = |share| -> Result<f64> {
            Ok(256.0 / train_throughput_with(256, 128, (k, share), 400, 1)? * 1e6)
        };
        let (own, shared) = (micros(false)?, micros(true)?);
        json.push(format!("\"k{k}_step_us\":{own:.2}"));
        json.push(format!("\"k{k}_shared_step_us\":{shared:.2}"));
        println!(
            "{k:>4} constraints, batch 256, width 128: {own:.1} µs per step, \
             {shared:.1} with one shared function"
        );
    }
    suffice::io::write_atomic(
        std::path::Path::new("target/suffice/scaling.json"),
        format!("{{{}}}\n", json.join(",")).as_bytes(),
    )?;
    Ok(())
}

fn main() -> Result<()> {
    if std::env::args().any(|a| a == "--scaling") {
        return scaling();
    }
    if std::env::args().any(|a| a == "--prelu") {
        let (fused, elementwise) = prelu_side_by_side(200)?;
        println!(
            "PReLU forward + backward, (4096, 128): fused {fused:.0} µs, elementwise {elementwise:.0} µs ({:.2}x)",
            elementwise / fused
        );
        return Ok(());
    }
    // `-- --profile train256|train4096|k100|k100shared|grad|hostgrad|hostdecision|horizon`:
    // one workload alone, long enough for `perf`.
    if let Some(i) = std::env::args().position(|a| a == "--profile") {
        let what = std::env::args().nth(i + 1).unwrap_or_default();
        let rate = match what.as_str() {
            "train256" => train_throughput_with(256, 128, (1, false), 4000, 1)?,
            "train4096" => train_throughput_with(4096, 128, (1, false), 400, 1)?,
            "k100" => train_throughput_with(256, 128, (100, false), 400, 1)?,
            "k100shared" => train_throughput_with(256, 128, (100, true), 400, 1)?,
            "grad" => input_gradient_rate(30_000)?,
            "hostgrad" => host_input_gradient_rate(100_000)?,
            "hostdecision" => host_decision_latency(5000)?.1,
            "horizon" => horizon_decision_latency(3000)?.1,
            _ => {
                return Err(Error::invalid(
                    "--profile",
                    "train256, train4096, k100, k100shared, grad, hostgrad, hostdecision or horizon",
                ));
            }
        };
        println!("{what}: {rate:.0} per second");
        return Ok(());
    }
    // `-- --train`: the two training rows alone, into `target/suffice/bench_train.json`,
    // for `run.sh`'s rounds interleaved with the compiled anchors.
    if std::env::args().any(|a| a == "--train") {
        let (b256, b4096) = (train_throughput(256, 400)?, train_throughput(4096, 40)?);
        println!("train step, batch 256 {b256:.0} samples/s, batch 4096 {b4096:.0}");
        return suffice::io::write_atomic(
            std::path::Path::new("target/suffice/bench_train.json"),
            format!(
                "{{\"train_256_samples_per_s\":{b256:.1},\"train_4096_samples_per_s\":{b4096:.1}}}\n"
            )
            .as_bytes(),
        );
    }
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "default".into());
    let quick = std::env::args().any(|a| a == "--quick");
    let k = if quick { 10 } else { 1 };
    let b256 = train_throughput(256, 400 / k)?;
    let b4096 = train_throughput(4096, 40 / k)?;
    let grad = input_gradient_rate(3000 / k as usize)?;
    let host_grad = host_input_gradient_rate(10_000 / k as usize)?;
    let (median_ms, decisions) = decision_latency(300 / k as usize)?;
    let (host_ms, host_decisions) = host_decision_latency(1000 / k as usize)?;
    let horizon_n = 500 / k as usize;
    let (horizon_ms, horizon_decisions, horizon_solved, horizon_kkt) =
        horizon_decision_latency(horizon_n)?;
    let small = small_step_micros(5000 / k as usize, true)?;
    let small_candle = small_step_micros(5000 / k as usize, false)?;
    let small_x = small_problem_x()?;
    let (a, b) = small_problem_data();
    suffice::io::write_atomic(
        std::path::Path::new("target/suffice/small_problem.json"),
        format!("{{\"a\":{},\"b\":{}}}\n", json_list(&a), json_list(&b)).as_bytes(),
    )?;
    println!("suffice, candle CPU, RAYON_NUM_THREADS={threads}");
    println!("train step, batch 256        {b256:>12.0} samples/s");
    println!("train step, batch 4096       {b4096:>12.0} samples/s");
    println!("input gradient, batch 64     {grad:>12.0} calls/s");
    println!("input gradient, host path    {host_grad:>12.0} calls/s");
    println!(
        "decision, 50 iterations      {median_ms:>12.3} ms median ({decisions:.0} decisions/s)"
    );
    println!(
        "decision, host fast path     {host_ms:>12.3} ms median ({host_decisions:.0} decisions/s)"
    );
    println!(
        "horizon T = 20, 30 it., host {horizon_ms:>12.3} ms median ({horizon_decisions:.0} decisions/s)"
    );
    // Algorithm 2's status at this budget, on an untrained network of the pendulum's size
    // (so not the trained pendulum's problems).
    println!(
        "  of which solved to KKT 1e-6 {horizon_solved:>8} / {horizon_n} (median residual {horizon_kkt:.2e})"
    );
    println!("small problem step           {small:>12.1} µs/step");
    println!("the same, candle's matmul    {small_candle:>12.1} µs/step");
    let rows = constraint_rows(k as usize)?;
    let json = format!(
        "{{{rows},\"threads\":\"{threads}\",\"train_256_samples_per_s\":{b256},\"train_4096_samples_per_s\":{b4096},\"input_gradient_calls_per_s\":{grad},\"host_input_gradient_calls_per_s\":{host_grad},\"decision_median_ms\":{median_ms},\"decisions_per_s\":{decisions},\"host_decision_median_ms\":{host_ms},\"host_decisions_per_s\":{host_decisions},\"horizon_decision_median_ms\":{horizon_ms},\"horizon_decisions_per_s\":{horizon_decisions},\"horizon_solved\":{horizon_solved},\"horizon_decisions\":{horizon_n},\"horizon_median_kkt\":{horizon_kkt},\"small_step_us\":{small},\"small_step_candle_matmul_us\":{small_candle},\"small_x\":{}}}\n",
        json_list(&small_x)
    );
    suffice::io::write_atomic(
        std::path::Path::new("target/suffice/bench.json"),
        json.as_bytes(),
    )?;
    Ok(())
}
