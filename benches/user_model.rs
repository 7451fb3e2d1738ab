//! A user's own model, not the crate's MLP: `x → linear(128) → tanh → layer norm →
//! linear(3)`, plus a linear skip `x → linear(3)`, on 8 inputs (5 state, 3 action).
//! Built two ways from the same seeded variables: from candle-nn's layers, and from
//! `suffice::nn`'s drop-in ones. For each:
//! - one primal–dual training step (batch 256, MSE objective + one error-norm
//!   constraint, Adam 1e-3, dual ascent): samples/s;
//! - one `ActionSolver` decision (50 iterations, batch 1): reach a goal state with the
//!   action in a box and one output bounded: median ms.
//!
//! Printed as JSON on one line. `benches/baseline/user_model.sh` runs it with and without
//! `RAYON_NUM_THREADS`, interleaved, beside the same model in eager PyTorch.
//! candle-nn 0.11's `LayerNorm` has no backward pass, so its build trains nothing before
//! the layer norm (and the norm's own scale and shift): less work per step, and a
//! different model; the numbers say what a user who writes it so gets.

#[cfg(feature = "cli")]
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::VarMap;
use std::time::Instant;
use suffice::control::{ActionProblem, ActionSolver, ActionStep, ControlConfig};
use suffice::prelude::*;

/// The user's network, generic over its layer types.
struct Net<L, N> {
    hidden: L,
    norm: N,
    out: L,
    skip: L,
}

impl<L: Module, N: Module> Module for Net<L, N> {
    fn forward(&self, x: &Tensor) -> candle_core::Result<Tensor> {
        let h = self.norm.forward(&self.hidden.forward(x)?.tanh()?)?;
        self.out.forward(&h)? + self.skip.forward(x)?
    }
}

type Candle = Net<candle_nn::Linear, candle_nn::LayerNorm>;
type Ours = Net<suffice::nn::Linear, suffice::nn::LayerNorm>;

fn candle_net(vm: &VarMap) -> Result<Candle> {
    let vb = suffice::model::seeded_var_builder(vm, 1, DType::F32, &Device::Cpu);
    Ok(Net {
        hidden: candle_nn::linear(8, 128, vb.pp("hidden"))?,
        norm: candle_nn::layer_norm(128, 1e-5, vb.pp("norm"))?,
        out: candle_nn::linear(128, 3, vb.pp("out"))?,
        skip: candle_nn::linear(8, 3, vb.pp("skip"))?,
    })
}

fn our_net(vm: &VarMap) -> Result<Ours> {
    let vb = suffice::model::seeded_var_builder(vm, 1, DType::F32, &Device::Cpu);
    Ok(Net {
        hidden: suffice::nn::linear(8, 128, vb.pp("hidden"))?,
        norm: suffice::nn::layer_norm(128, 1e-5, vb.pp("norm"))?,
        out: suffice::nn::linear(128, 3, vb.pp("out"))?,
        skip: suffice::nn::linear(8, 3, vb.pp("skip"))?,
    })
}

fn data(rows: usize) -> Result<Dataset> {
    lab::train::uniform_data(rows, [5, 3, 3], 3)
}

/// Samples per second of `steps` training steps at batch 256 (after 20 to warm up).
fn train_rate<M: Module>(model: M, vm: &VarMap, steps: u64) -> Result<f64> {
    let problem = ConstrainedProblem::builder()
        .objective(SquaredError, everywhere())
        .constraint("error", ErrorNorm, everywhere(), 0.1)
        .build()?;
    let mut learning = ModelLearning::from_varmap(problem, model, vm, data(16_384)?)?
        .batch_size(256)
        .seed(2)
        .build()?;
    let mut solver = PrimalDualConfig::default().build()?;
    Trainer::new(&mut learning, &mut solver)
        .max_steps(20)
        .run()?;
    let t = Instant::now();
    Trainer::new(&mut learning, &mut solver)
        .max_steps(20 + steps)
        .run()?;
    Ok(steps as f64 * 256.0 / t.elapsed().as_secs_f64())
}

/// Reach `goal` with the model's first two outputs; its third at most 0.5.
struct Reach<'a, M> {
    model: &'a M,
    state: Tensor,
    goal: Tensor,
}

impl<M: Module> ActionProblem for Reach<'_, M> {
    fn num_constraints(&self) -> usize {
        1
    }
    fn evaluate(&self, action: &Tensor) -> Result<(Tensor, Tensor)> {
        let y = self
            .model
            .forward(&Tensor::cat(&[&self.state, action], 1)?)?;
        let cost = y
            .narrow(1, 0, 2)?
            .broadcast_sub(&self.goal)?
            .sqr()?
            .sum(1)?;
        let g = (y.narrow(1, 2, 1)? - 0.5)?;
        Ok((cost, g))
    }
}

/// Median milliseconds of a 50-iteration decision.
fn decision_ms<M: Module>(model: &M, decisions: usize) -> Result<f64> {
    let solver = ActionSolver::new(ControlConfig {
        step: ActionStep::Adam { lr: 0.05 },
        iterations: 50,
        tol: 0.0,
        lower: vec![-1.0; 3],
        upper: vec![1.0; 3],
        ..Default::default()
    })?;
    let mut rng = Rng::seed_from(4);
    let mut times = Vec::with_capacity(decisions);
    for _ in 0..decisions {
        let s: Vec<f32> = (0..5).map(|_| rng.uniform(-1.0, 1.0) as f32).collect();
        let g: Vec<f32> = (0..2).map(|_| rng.uniform(-0.5, 0.5) as f32).collect();
        let problem = Reach {
            model,
            state: Tensor::from_vec(s, (1, 5), &Device::Cpu)?,
            goal: Tensor::from_vec(g, 2, &Device::Cpu)?,
        };
        let start = Tensor::zeros((1, 3), DType::F32, &Device::Cpu)?;
        let t = Instant::now();
        let d = solver.solve(&problem, &start, None)?;
        times.push(t.elapsed().as_secs_f64());
        assert_eq!(d.iterations, 50);
    }
    times.sort_by(f64::total_cmp);
    Ok(times[times.len() / 2] * 1e3)
}

fn main() -> Result<()> {
    let quick = std::env::args().any(|a| a == "--quick");
    let (steps, decisions) = if quick { (20, 10) } else { (300, 100) };
    let threads = std::env::var("RAYON_NUM_THREADS").unwrap_or_else(|_| "default".into());
    // `--only suffice`: the crate's layers alone (what `strace -c` should see of them).
    let only_ours = std::env::args().any(|a| a == "suffice");
    let vm = VarMap::new();
    let candle = match only_ours {
        true => f64::NAN,
        false => train_rate(candle_net(&vm)?, &vm, steps)?,
    };
    let vm = VarMap::new();
    let ours = train_rate(our_net(&vm)?, &vm, steps)?;
    let (vm1, vm2) = (VarMap::new(), VarMap::new());
    let (c, o) = (candle_net(&vm1)?, our_net(&vm2)?);
    let candle_ms = match only_ours {
        true => f64::NAN,
        false => decision_ms(&c, decisions)?,
    };
    let ours_ms = decision_ms(&o, decisions)?;
    println!(
        "{{\"threads\": \"{threads}\", \"candle_nn_train_samples_per_s\": {candle:.0}, \"suffice_nn_train_samples_per_s\": {ours:.0}, \"candle_nn_decision_ms\": {candle_ms:.3}, \"suffice_nn_decision_ms\": {ours_ms:.3}}}"
    );
    Ok(())
}
