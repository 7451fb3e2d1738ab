//! The paper's Section V: collect data with the faulty analytic controller, train the four
//! models, evaluate every controller on the same tasks (Table 1), and sweep the roll error
//! (Fig. 5).

use crate::variants::Kind;
use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use lab::ball_paddle::analytic::Analytic;
use lab::ball_paddle::controller::{ACTION_DIM, Constraints, control_config, paper_config};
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
    sweep_seeds: usize,
    spin_steps: u64,
    paper: PaperTable,
}

/// The `[experiment.paper]` table: the paper's controller (Eq. 14 as written).
#[derive(Clone, Debug, PartialEq, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct PaperTable {
    lr: f64,
    dual_lr: f64,
    collect_iterations: usize,
    iterations: Vec<usize>,
    target_failure: f64,
    validation_tasks: usize,
    validation_seeds: usize,
    noiseless_seeds: usize,
}

/// The paper's controller and how its iteration budget is chosen.
#[derive(Clone, Debug, PartialEq)]
pub struct Paper {
    /// Gradient step on the action.
    pub lr: f64,
    /// Dual step.
    pub dual_lr: f64,
    /// Iterations per decision while collecting the data (the faulty analytic model).
    pub collect_iterations: usize,
    /// The candidate budgets for the evaluations.
    pub iterations: Vec<usize>,
    /// The unconstrained full model's failure rate (%) on validation tasks the chosen
    /// budget comes closest to (the paper's: 20.8 %).
    pub target_failure: f64,
    /// Validation tasks (a list of their own).
    pub validation_tasks: usize,
    /// Training seeds of the unconstrained full models the budget is chosen with.
    pub validation_seeds: usize,
    /// Training seeds of the two models trained on the data without exploration noise.
    pub noiseless_seeds: usize,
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
    /// Training seeds per point of the Fig. 5 sweep.
    pub sweep_seeds: usize,
    /// Solver steps of the spin study's models (their unscaled spin inputs need more
    /// than the table's models).
    pub spin_steps: u64,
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
    /// Which controller collects and evaluates: ours or the paper's Eq. 14.
    pub constraints: Constraints,
    /// The paper's controller's settings.
    pub paper: Paper,
    /// Exploration noise on the collected actions.
    pub noise: bool,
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
            ("sweep_seeds", x.sweep_seeds),
            ("paper.collect_iterations", x.paper.collect_iterations),
            ("paper.validation_tasks", x.paper.validation_tasks),
            ("paper.validation_seeds", x.paper.validation_seeds),
            ("paper.noiseless_seeds", x.paper.noiseless_seeds),
        ] {
            if v == 0 {
                return Err(bad(format!("{name} must be at least 1")));
            }
        }
        if !x.roll_error.is_finite() || x.sweep_errors.iter().any(|e| !e.is_finite()) {
            return Err(bad("roll errors must be finite".into()));
        }
        let p = &x.paper;
        if !(p.lr.is_finite() && p.lr > 0.0 && p.dual_lr.is_finite() && p.dual_lr >= 0.0) {
            return Err(bad(format!(
                "paper.lr must be finite and > 0 and paper.dual_lr finite and ≥ 0, got {} and {}",
                p.lr, p.dual_lr
            )));
        }
        if p.iterations.is_empty() || p.iterations.contains(&0) {
            return Err(bad(format!(
                "paper.iterations needs at least one budget, each ≥ 1, got {:?}",
                p.iterations
            )));
        }
        if !(0.0..=100.0).contains(&p.target_failure) {
            return Err(bad(format!(
                "paper.target_failure is a percentage in [0, 100], got {}",
                p.target_failure
            )));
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
            sweep_seeds: x.sweep_seeds,
            spin_steps: x.spin_steps,
            solver: exp.solver().clone(),
            eval_tasks: x.eval_tasks,
            sweep_tasks: x.sweep_tasks,
            sweep_errors: x.sweep_errors,
            control_iterations: x.control_iterations,
            progress: false,
            sqp: false,
            constraints: Constraints::Ours,
            paper: Paper {
                lr: p.lr,
                dual_lr: p.dual_lr,
                collect_iterations: p.collect_iterations,
                iterations: p.iterations.clone(),
                target_failure: p.target_failure,
                validation_tasks: p.validation_tasks,
                validation_seeds: p.validation_seeds,
                noiseless_seeds: p.noiseless_seeds,
            },
            noise: true,
        })
    }

    /// The same pipeline, small: for tests.
    pub fn quick() -> Result<Self> {
        let full = Self::full()?;
        Ok(Settings {
            paper: Paper {
                collect_iterations: 20,
                iterations: vec![10, 30],
                validation_tasks: 12,
                validation_seeds: 1,
                noiseless_seeds: 2,
                ..full.paper.clone()
            },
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
            sweep_seeds: 2,
            spin_steps: 150,
            ..full
        })
    }

    /// The controller's solver (Algorithm 2) at the evaluations' budget.
    pub fn solver(&self) -> Result<ActionSolver> {
        self.solver_at(self.control_iterations)
    }

    /// The controller's solver at `iterations` per decision.
    pub fn solver_at(&self, iterations: usize) -> Result<ActionSolver> {
        match self.constraints {
            Constraints::Ours => ActionSolver::new(control_config(iterations)),
            Constraints::Paper => {
                ActionSolver::new(paper_config(iterations, self.paper.lr, self.paper.dual_lr))
            }
        }
    }

    /// The solver that collects the data.
    pub fn collect_solver(&self) -> Result<ActionSolver> {
        match self.constraints {
            Constraints::Ours => self.solver(),
            Constraints::Paper => self.solver_at(self.paper.collect_iterations),
        }
    }

    /// The controller the evaluations run: SQP, or `solver` (Algorithm 2 on ours or on
    /// the paper's constraints).
    pub fn controller<'a>(&self, solver: &'a ActionSolver) -> Result<Controller<'a>> {
        match (self.sqp, self.constraints) {
            (true, Constraints::Ours) => Ok(Controller::Sqp),
            (true, Constraints::Paper) => Err(Error::invalid(
                "--controller sqp",
                "the SQP controller solves our formulation only; run the paper's mode with Algorithm 2",
            )),
            (false, Constraints::Ours) => Ok(Controller::Algorithm2(solver)),
            (false, Constraints::Paper) => Ok(Controller::Paper(solver)),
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
    let solver = s.collect_solver()?;
    let controller = match s.constraints {
        Constraints::Ours => Controller::Algorithm2(&solver),
        Constraints::Paper => Controller::Paper(&solver),
    };
    let (mut seconds, mut round) = (0.0, 0u64);
    let (mut rows_s, mut rows_a, mut rows_f) = (Vec::new(), Vec::new(), Vec::new());
    let mut spins = Vec::new();
    let (mut episodes, mut failures) = (0, 0);
    let mut tasks_csv = String::from("sample,episode,goal_x,goal_y,v_min,v_max,obstacles\n");
    while seconds < s.minutes * 60.0 {
        let tasks = Task::list(s.collect_batch, s.seed ^ (0x0C01_1EC7 + round));
        let runner = Runner {
            physics,
            controller,
            hits: s.hits,
            noise: s
                .noise
                .then_some(([0.15, 0.15, 0.2, 0.04, 0.04], s.seed + round)),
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
    /// `(step, the penalty's share of the gradient)` every [`PROBE_EVERY`] steps of a
    /// constrained training (`lab::train::penalty_share`); empty for Eq. 1.
    pub shares: Vec<(u64, f64)>,
}

/// Steps between two measurements of the penalty's share of the gradient, and the
/// training rows it is measured on.
pub const PROBE_EVERY: u64 = 250;
const PROBE_ROWS: usize = 2048;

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
        probe: (!problem.constraints().is_empty()).then_some((PROBE_EVERY, PROBE_ROWS)),
    };
    // Regions on `f − f̂`: the network is fitted as a full model of the residual label.
    let residual_data;
    let data = if kind == Kind::ResidualLabel {
        residual_data = crate::variants::residual_labels(data, base)?;
        &residual_data
    } else {
        data
    };
    let fit = recipe.fit(problem, data, seed, |net| match kind {
        Kind::Full | Kind::ResidualLabel => BoxModel(Box::new(net)),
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
        shares: fit.shares,
    })
}

impl Trained {
    /// The network with its weights detached.
    fn net(&self) -> Result<Mlp> {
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
        Mlp::new(&self.config, vb.pp("net"))
    }

    /// The model with detached weights: for control, where weight gradients are waste.
    pub fn frozen(&self) -> Result<PaddleModel> {
        let net = self.net()?;
        match self.kind {
            Kind::Full => PaddleModel::full(net),
            Kind::Residual | Kind::ResidualLabel => PaddleModel::residual(self.base, net),
        }
    }

    /// The model (weights detached) and the data as training saw them: a
    /// [`Kind::ResidualLabel`] network alone on the residual labels, the others as they
    /// predict `f`.
    fn as_trained(&self, data: &Dataset) -> Result<(Box<dyn Module>, Dataset)> {
        let net = self.net()?;
        Ok(match self.kind {
            Kind::Full => (Box::new(net), data.clone()),
            Kind::Residual => (Box::new(Residual::new(self.base, net)), data.clone()),
            Kind::ResidualLabel => (
                Box::new(net),
                crate::variants::residual_labels(data, self.base)?,
            ),
        })
    }

    /// How much the first constraint acted: the share of steps that ended with
    /// `λ > threshold`, and the final λ.
    pub fn lambda_activity(&self, threshold: f64) -> (f64, f64) {
        let lambdas = self.lambdas();
        let active = lambdas.iter().filter(|&&l| l > threshold).count();
        (
            active as f64 / lambdas.len().max(1) as f64,
            lambdas.last().copied().unwrap_or(0.0),
        )
    }

    /// The first constraint's multiplier after every step.
    pub fn lambdas(&self) -> Vec<f64> {
        self.history
            .records
            .iter()
            .map(|r| r.lambda.first().copied().unwrap_or(0.0))
            .collect()
    }

    /// `(|f_j|, |φ_j − f_j|)` per sample and component of `data`, row-major.
    pub fn component_errors(&self, data: &Dataset) -> Result<Vec<(f64, f64)>> {
        crate::diagnostics::module_errors(&self.frozen()?, data)
    }

    /// Each constraint of `problem` over the whole of `data` as training saw them, and
    /// the share of rows (or of row-component pairs) in its region.
    pub fn constraint_values(
        &self,
        problem: &ConstrainedProblem,
        data: &Dataset,
    ) -> Result<Vec<(f64, f64)>> {
        let (model, data) = self.as_trained(data)?;
        let mut totals = suffice::problem::Totals::default();
        for batch in data.chunks(4096, &Device::Cpu) {
            let batch = batch?;
            problem.accumulate(&model.forward(batch.input())?, &batch, &mut totals)?;
        }
        let shares = totals.fractions_in_region();
        let values = problem.finish(&totals).1;
        Ok(values.into_iter().zip(shares.into_iter().skip(1)).collect())
    }
}
