//! The paper's Section V: collect data with the faulty analytic controller, train the four
//! models, evaluate every controller on the same tasks (Table 1), and sweep the roll error
//! (Fig. 5).

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use lab::ball_paddle::analytic::Analytic;
use lab::ball_paddle::controller::{ACTION_DIM, control_config};
use lab::ball_paddle::episodes::{Controller, Runner};
use lab::ball_paddle::model::PaddleModel;
use lab::ball_paddle::sim::Physics;
use lab::ball_paddle::tasks::Task;
use lab::train::Recipe;
use std::collections::HashMap;
use suffice::control::ActionSolver;
use suffice::model::BoxModel;
use suffice::prelude::*;

/// The example's own table of a spec (`[experiment]`).
#[derive(Clone, Debug, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct ExperimentTable {
    minutes: f64,
    collect_batch: usize,
    hits: usize,
    roll_error: f64,
    eval_tasks: usize,
    sweep_tasks: usize,
    sweep_errors: Vec<f64>,
    control_iterations: usize,
    seeds: usize,
}

/// Everything the pipeline does, and how much of it.
#[derive(Clone, Debug)]
pub struct Settings {
    /// Master seed.
    pub seed: u64,
    /// Simulated minutes of data collection (the paper: 42).
    pub minutes: f64,
    /// Episodes run side by side while collecting.
    pub collect_batch: usize,
    /// Hits per episode.
    pub hits: usize,
    /// Roll error of the faulty analytic model, rad.
    pub roll_error: f64,
    /// Solver steps per trained model.
    pub train_steps: u64,
    /// Mini-batch size.
    pub batch: usize,
    /// Hidden widths of the networks.
    pub hidden: Vec<usize>,
    /// Eq. 5 read over whole rows (`constraints/ball_paddle.toml`).
    pub problem: ConstrainedProblem,
    /// Eq. 5 read per component (`constraints/ball_paddle_components.toml`).
    pub components: ConstrainedProblem,
    /// Independent training seeds per model.
    pub seeds: usize,
    /// The solver settings.
    pub solver: PrimalDualConfig,
    /// Tasks per controller in Table 1 (the paper: 500).
    pub eval_tasks: usize,
    /// Tasks per point of the Fig. 5 sweep (the paper: 50).
    pub sweep_tasks: usize,
    /// Roll errors of the sweep.
    pub sweep_errors: Vec<f64>,
    /// Primal–dual iterations per control decision.
    pub control_iterations: usize,
    /// Print training progress to stderr.
    pub progress: bool,
    /// Evaluate with the second-order controller (SQP) instead of Algorithm 2; data
    /// collection always runs Algorithm 2, so the trained models are the same either way.
    pub sqp: bool,
}

/// The spec the example reads.
pub fn spec_path() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("constraints/ball_paddle.toml")
}

/// The spec of the per-component reading, next to it.
pub fn components_spec_path() -> std::path::PathBuf {
    spec_path().with_file_name("ball_paddle_components.toml")
}

impl Settings {
    /// The experiment as `constraints/ball_paddle.toml` says.
    pub fn full() -> Result<Self> {
        Self::from_spec(&spec_path(), &components_spec_path())
    }

    /// The experiment a spec file describes, with the per-component problem from a second.
    pub fn from_spec(path: &std::path::Path, components: &std::path::Path) -> Result<Self> {
        let registry = suffice::spec::Registry::default();
        let per_component = suffice::spec::Experiment::load(components, &registry)?;
        let exp = suffice::spec::Experiment::load(path, &registry)?;
        let spec = exp.spec();
        let bad = |m: String| Error::invalid(format!("{}: experiment", path.display()), m);
        let table = spec
            .experiment
            .clone()
            .ok_or_else(|| bad("the spec has no [experiment] table".into()))?;
        let x: ExperimentTable = toml::Value::Table(table)
            .try_into()
            .map_err(|e: toml::de::Error| bad(e.to_string()))?;
        if !(x.minutes.is_finite() && x.minutes > 0.0) {
            return Err(bad(format!(
                "minutes must be finite and > 0, got {}",
                x.minutes
            )));
        }
        for (name, v) in [
            ("collect_batch", x.collect_batch),
            ("hits", x.hits),
            ("eval_tasks", x.eval_tasks),
            ("control_iterations", x.control_iterations),
            ("seeds", x.seeds),
        ] {
            if v == 0 {
                return Err(bad(format!("{name} must be at least 1")));
            }
        }
        if !x.roll_error.is_finite() || x.sweep_errors.iter().any(|e| !e.is_finite()) {
            return Err(bad("roll errors must be finite".into()));
        }
        Ok(Settings {
            seed: spec.solver.seed,
            minutes: x.minutes,
            collect_batch: x.collect_batch,
            hits: x.hits,
            roll_error: x.roll_error,
            train_steps: spec.solver.steps.unwrap_or(10_000),
            batch: spec.solver.batch_size,
            hidden: spec.model.hidden.clone(),
            problem: exp.problem().clone(),
            components: per_component.problem().clone(),
            seeds: x.seeds,
            solver: exp.solver().clone(),
            eval_tasks: x.eval_tasks,
            sweep_tasks: x.sweep_tasks,
            sweep_errors: x.sweep_errors,
            control_iterations: x.control_iterations,
            progress: false,
            sqp: false,
        })
    }

    /// The same pipeline, small: for tests.
    pub fn quick() -> Result<Self> {
        Ok(Settings {
            minutes: 2.0,
            collect_batch: 16,
            hits: 6,
            train_steps: 150,
            hidden: vec![32, 32],
            eval_tasks: 12,
            sweep_tasks: 6,
            sweep_errors: vec![0.0, 0.2],
            control_iterations: 60,
            seeds: 2,
            ..Self::full()?
        })
    }

    /// The controller's solver (Algorithm 2).
    pub fn solver(&self) -> Result<ActionSolver> {
        ActionSolver::new(control_config(self.control_iterations))
    }

    /// The controller the evaluations run: SQP, or `solver` (Algorithm 2).
    pub fn controller<'a>(&self, solver: &'a ActionSolver) -> Controller<'a> {
        if self.sqp {
            Controller::Sqp
        } else {
            Controller::Algorithm2(solver)
        }
    }
}

const STATE: [&str; 3] = ["vin_x", "vin_y", "vin_z"];
const ACTION: [&str; ACTION_DIM] = ["vp_x", "vp_y", "vp_z", "roll", "pitch"];
const TARGET: [&str; 3] = ["vout_x", "vout_y", "vout_z"];
const SPIN: [&str; 3] = ["spin_x", "spin_y", "spin_z"];

/// What data collection produced.
pub struct Collected {
    /// The `(s, a, f(s, a))` samples.
    pub data: Dataset,
    /// The ball's spin before each impact (rad/s), row by row with `data`.
    pub spin: Table,
    /// Per sample, as CSV: its episode and that episode's task.
    pub tasks_csv: String,
    /// Episodes run.
    pub episodes: usize,
    /// Episodes that failed.
    pub failures: usize,
}

/// Runs the controller on the faulty analytic model, with a little exploration noise,
/// until `minutes` of flight have been simulated.
pub fn collect(
    physics: &Physics,
    s: &Settings,
    mut progress: impl FnMut(f64),
) -> Result<Collected> {
    let model = PaddleModel::analytic(Analytic {
        alpha: physics.restitution,
        roll_error: s.roll_error,
    });
    let solver = s.solver()?;
    let (mut seconds, mut round) = (0.0, 0u64);
    let (mut rows_s, mut rows_a, mut rows_f) = (Vec::new(), Vec::new(), Vec::new());
    let mut spins = Vec::new();
    let (mut episodes, mut failures) = (0, 0);
    let mut tasks_csv = String::from("sample,episode,goal_x,goal_y,v_min,v_max,obstacles\n");
    while seconds < s.minutes * 60.0 {
        let tasks = Task::list(s.collect_batch, s.seed ^ (0x0C01_1EC7 + round));
        let runner = Runner {
            physics,
            controller: Controller::Algorithm2(&solver),
            hits: s.hits,
            noise: Some(([0.15, 0.15, 0.2, 0.04, 0.04], s.seed + round)),
            trajectories: false,
        };
        for (e, task) in runner.run(&model, &tasks)?.iter().zip(&tasks) {
            episodes += 1;
            failures += e.failed as usize;
            for x in &e.samples {
                if seconds >= s.minutes * 60.0 {
                    break;
                }
                tasks_csv.push_str(&format!(
                    "{},{},{},{},{},{},{}\n",
                    rows_s.len(),
                    episodes - 1,
                    task.goal.x,
                    task.goal.y,
                    task.v_min,
                    task.v_max,
                    task.obstacles.len()
                ));
                rows_s.push(x.v_in.map(|v| v as f32).as_slice().to_vec());
                rows_a.push(x.action.map(|v| v as f32).to_vec());
                rows_f.push(x.v_out.map(|v| v as f32).as_slice().to_vec());
                spins.push(x.spin_in.map(|v| v as f32).as_slice().to_vec());
            }
            seconds += e.seconds;
        }
        progress((seconds / (s.minutes * 60.0)).min(1.0));
        round += 1;
    }
    let table = |names: &[&str], rows: &[Vec<f32>]| {
        Table::new(names.iter().map(|n| n.to_string()).collect(), rows.concat())
    };
    let data = Dataset::new(
        table(&STATE, &rows_s)?,
        table(&ACTION, &rows_a)?,
        table(&TARGET, &rows_f)?,
    )?;
    Ok(Collected {
        data,
        spin: table(&SPIN, &spins)?,
        tasks_csv,
        episodes,
        failures,
    })
}

/// Which network.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// The network predicts `f(s, a)`.
    Full,
    /// The network predicts `f − f̂` over the analytic model.
    Residual,
}

impl Kind {
    /// A name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Full => "full",
            Kind::Residual => "residual",
        }
    }

    /// A name for files.
    pub fn file(self) -> &'static str {
        self.name()
    }
}

/// A trained model.
pub struct Trained {
    /// Its name in tables and files.
    pub name: String,
    /// Full or residual.
    pub kind: Kind,
    /// The analytic base (used by residual models).
    pub base: Analytic,
    /// Its weights.
    pub varmap: VarMap,
    /// The network's shape.
    pub config: MlpConfig,
    /// The training report.
    pub report: Report,
    /// The training curve.
    pub history: History,
}

/// Which learning problem.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reading {
    /// Eq. 1: `min E‖φ − f‖`.
    Unconstrained,
    /// Eq. 5 over whole rows: `K = {‖f‖ ≥ δ}`.
    Rows,
    /// Eq. 5 per component: `K_j = {|f_j| ≥ δ}`.
    Components,
}

impl Reading {
    /// All three, in table order.
    pub const ALL: [Reading; 3] = [Reading::Unconstrained, Reading::Rows, Reading::Components];

    /// A name for tables and files.
    pub fn name(self) -> &'static str {
        match self {
            Reading::Unconstrained => "unconstrained",
            Reading::Rows => "Eq. 5 rows",
            Reading::Components => "Eq. 5 components",
        }
    }

    /// A name for files.
    pub fn file(self) -> &'static str {
        match self {
            Reading::Unconstrained => "unconstrained",
            Reading::Rows => "rows",
            Reading::Components => "components",
        }
    }

    /// Its learning problem.
    pub fn problem(self, s: &Settings) -> ConstrainedProblem {
        match self {
            Reading::Unconstrained => ConstrainedProblem::unconstrained(ErrorNorm, everywhere()),
            Reading::Rows => s.problem.clone(),
            Reading::Components => s.components.clone(),
        }
    }
}

/// The training seed of repeat `r`: the weights' initialisation and the batch order.
pub fn training_seed(s: &Settings, r: usize) -> u64 {
    s.seed + 1000 * r as u64
}

/// Trains one model (2 hidden layers, PReLU, Adam lr 1e-3) from training seed `seed`.
pub fn train(
    name: &str,
    kind: Kind,
    problem: ConstrainedProblem,
    base: Analytic,
    data: &Dataset,
    s: &Settings,
    seed: u64,
) -> Result<Trained> {
    let recipe = Recipe {
        config: MlpConfig {
            input: data.dim(Block::Input),
            hidden: s.hidden.clone(),
            output: 3,
            activation: Activation::Prelu,
        },
        solver: &s.solver,
        batch: s.batch,
        steps: s.train_steps,
        progress: s.progress.then(|| (5, format!("  [{name}, seed {seed}]"))),
        log: None,
    };
    let fit = recipe.fit(problem, data, seed, |net| match kind {
        Kind::Full => BoxModel(Box::new(net)),
        Kind::Residual => BoxModel(Box::new(Residual::new(base, net))),
    })?;
    Ok(Trained {
        name: name.to_string(),
        kind,
        base,
        varmap: fit.varmap,
        config: recipe.config,
        report: fit.report,
        history: fit.history,
    })
}

impl Trained {
    /// The model with detached weights: for control, where weight gradients are waste.
    pub fn frozen(&self) -> Result<PaddleModel> {
        let dev = Device::Cpu;
        let data = self
            .varmap
            .data()
            .lock()
            .map_err(|_| Error::invalid("varmap", "poisoned"))?;
        let tensors: HashMap<String, Tensor> = data
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().detach()))
            .collect();
        drop(data);
        let vb = VarBuilder::from_tensors(tensors, DType::F32, &dev);
        let net = Mlp::new(&self.config, vb.pp("net"))?;
        match self.kind {
            Kind::Full => PaddleModel::full(net),
            Kind::Residual => PaddleModel::residual(self.base, net),
        }
    }

    /// How much the first constraint acted: the share of steps that ended with λ > 0,
    /// and the final λ.
    pub fn lambda_activity(&self) -> (f64, f64) {
        let lambdas: Vec<f64> = self
            .history
            .records
            .iter()
            .map(|r| r.lambda.first().copied().unwrap_or(0.0))
            .collect();
        let active = lambdas.iter().filter(|&&l| l > 0.0).count();
        (
            active as f64 / lambdas.len().max(1) as f64,
            lambdas.last().copied().unwrap_or(0.0),
        )
    }

    /// `(|f_j|, |φ_j − f_j|)` per sample and component of `data`, row-major.
    pub fn component_errors(&self, data: &Dataset) -> Result<Vec<(f64, f64)>> {
        crate::diagnostics::module_errors(&self.frozen()?, data)
    }

    /// Each constraint of `problem` over the whole of `data`.
    pub fn constraint_values(
        &self,
        problem: &ConstrainedProblem,
        data: &Dataset,
    ) -> Result<Vec<f64>> {
        let model = self.frozen()?;
        let mut totals = suffice::problem::Totals::default();
        for batch in data.chunks(4096, &Device::Cpu) {
            let batch = batch?;
            problem.accumulate(&model.forward(batch.input())?, &batch, &mut totals)?;
        }
        Ok(problem.finish(&totals).1)
    }
}
