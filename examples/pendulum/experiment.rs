//! Data from the faulty controller, the two kinds of model over seeds, episodes on seeded
//! tasks, and the paired comparison.

use lab::pendulum::mpc::{Balance, Model, policy, sqp_policy};
use lab::pendulum::system::{Pendulum, U_MAX};
use lab::table::{interval_cell, mean_cell};
use lab::train::Recipe;
use suffice::model::HostMlp;
use suffice::prelude::*;

/// What the spec's `[experiment]` table and solver say.
#[derive(Clone, Debug)]
pub struct Settings {
    pub episodes: usize,
    pub episode_steps: usize,
    pub explore: f64,
    pub seeds: usize,
    pub tasks: usize,
    pub task_steps: usize,
    pub hold_steps: usize,
    pub hold_angle: f64,
    pub train_steps: u64,
    pub batch: usize,
    pub hidden: Vec<usize>,
    pub seed: u64,
    pub solver: PrimalDualConfig,
    pub problem: ConstrainedProblem,
    /// Who decides the torques on the tasks.
    pub controller: Controller,
}

/// The controller on the tasks.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Controller {
    /// Algorithm 2: 30 Adam iterations per decision (the paper's method).
    Algorithm2,
    /// The second-order solver to a KKT residual of 1e-6, through a copy of the network
    /// whose PReLU kinks are rounded over [`SMOOTHING`] (`JetMlp::smoothed`).
    Sqp,
}

/// How far the second-order controller rounds the network's kinks (chosen on the
/// benchmark's fitted network, `benches/control.rs`, not on these tasks).
pub const SMOOTHING: f64 = 0.01;

/// Transitions `(θ, ω), u → (Δθ, Δω)` of the real pendulum under the analytic model's
/// controller, a share `explore` of its actions replaced by random torques, from starts
/// spread over ±1.2 rad and ±2 rad/s.
pub fn collect(s: &Settings, seed: u64) -> Result<Dataset> {
    let real = Pendulum::real();
    let mut rng = Rng::seed_from(seed);
    let mut controller = policy()?;
    let mut problem = Balance {
        model: Model::analytic(Pendulum::faulty()),
    };
    let (mut states, mut actions, mut targets) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..s.episodes {
        controller.reset();
        let mut x = [rng.uniform(-1.2, 1.2), rng.uniform(-2.0, 2.0)];
        for _ in 0..s.episode_steps {
            let planned = controller.decide(&mut problem, &x, None)?.action[0];
            let u = if rng.uniform(0.0, 1.0) < s.explore {
                rng.uniform(-U_MAX, U_MAX)
            } else {
                planned
            };
            let next = real.step(x, u);
            states.push([x[0] as f32, x[1] as f32]);
            actions.push([u as f32]);
            targets.push([(next[0] - x[0]) as f32, (next[1] - x[1]) as f32]);
            x = next;
        }
    }
    Dataset::from_rows(&states, &actions, &targets)
}

/// One trained model, on the host.
pub struct Trained {
    pub net: HostMlp,
    pub report: suffice::solver::Report,
}

/// Trains the MLP on `data` with `problem` from training seed `seed`.
pub fn train(
    s: &Settings,
    problem: ConstrainedProblem,
    data: &Dataset,
    seed: u64,
) -> Result<Trained> {
    let recipe = Recipe {
        config: MlpConfig {
            input: 3,
            hidden: s.hidden.clone(),
            output: 2,
            activation: Activation::Prelu,
        },
        solver: &s.solver,
        batch: s.batch,
        steps: s.train_steps,
        progress: None,
        log: None,
        probe: None,
    };
    let fit = recipe.fit(problem, data, seed, |net| net)?;
    Ok(Trained {
        net: HostMlp::from_mlp(fit.learning.model())?,
        report: fit.report,
    })
}

/// A task: where the pendulum starts.
pub fn tasks(n: usize, seed: u64) -> Vec<[f64; 2]> {
    let mut rng = Rng::seed_from(seed);
    (0..n)
        .map(|_| [rng.uniform(-0.25, 0.25), rng.uniform(-0.5, 0.5)])
        .collect()
}

/// One episode on the real pendulum under the learned model's controller.
#[derive(Clone, Debug)]
pub struct Episode {
    /// `θ` at each step, the start included.
    pub angles: Vec<f64>,
    /// Held within `hold_angle` over the last `hold_steps`.
    pub success: bool,
    /// `Σ θ² + 0.1 ω² + 0.01 u²` along the real trajectory.
    pub cost: f64,
    /// Whether the real trajectory left the constraint's box at some step.
    pub left_box: bool,
    /// Decisions whose status is converged (KKT residual within 1e-6).
    pub solved: usize,
}

/// Runs the controller through `net` from `start` for `task_steps` steps.
pub fn episode(s: &Settings, net: &HostMlp, start: [f64; 2]) -> Result<Episode> {
    let real = Pendulum::real();
    let (mut controller, model): (Box<dyn Policy>, _) = match s.controller {
        Controller::Algorithm2 => (Box::new(policy()?), Model::learned(net)),
        Controller::Sqp => (
            Box::new(sqp_policy()?),
            Model::learned_smoothed(net, SMOOTHING)?,
        ),
    };
    let mut problem = Balance { model };
    let mut x = start;
    let (mut angles, mut cost, mut left_box, mut solved) = (vec![x[0]], 0.0, false, 0);
    for _ in 0..s.task_steps {
        let d = controller.decide(&mut problem, &x, None)?;
        solved += usize::from(d.status.converged());
        let u = d.action[0];
        cost += x[0] * x[0] + 0.1 * x[1] * x[1] + 0.01 * u * u;
        x = real.step(x, u);
        angles.push(x[0]);
        left_box |= !near_upright(&[x[0] as f32, x[1] as f32]);
    }
    let hold = &angles[angles.len().saturating_sub(s.hold_steps)..];
    Ok(Episode {
        success: hold.iter().all(|a| a.abs() < s.hold_angle),
        angles,
        cost,
        left_box,
        solved,
    })
}

impl Settings {
    /// A small run for tests: fewer episodes, seeds, tasks and steps.
    pub fn quick(&mut self) {
        self.episodes = 16;
        self.episode_steps = 20;
        self.seeds = 2;
        self.tasks = 4;
        self.task_steps = 16;
        self.hold_steps = 4;
        self.train_steps = 200;
    }

    /// The first reading: the mean error norm in the spec's box (the region of its
    /// pointwise constraint) at most 0.004, the best of three tolerances on the
    /// validation tasks.
    pub fn mean_in_box(&self) -> Result<ConstrainedProblem> {
        let p = self.problem.pointwise().first().ok_or_else(|| {
            Error::invalid(
                "problem.pointwise",
                "the pendulum spec names its region there",
            )
        })?;
        let o = self.problem.objective();
        ConstrainedProblem::builder()
            .objective(o.function.clone(), o.region.clone())
            .constraint(
                "near_upright_error",
                p.term.function.clone(),
                p.term.region.clone(),
                0.004,
            )
            .estimator(Estimator::Conditional)
            .build()
    }

    /// Eq. 1: the spec's objective alone.
    pub fn unconstrained(&self) -> Result<ConstrainedProblem> {
        let o = self.problem.objective();
        ConstrainedProblem::builder()
            .objective(o.function.clone(), o.region.clone())
            .estimator(self.problem.estimator())
            .build()
    }
}

/// The kinds of model: Eq. 1, the first reading of "accurate near upright" (the mean
/// error in the box), and the one chosen on validation tasks (every sample in the box,
/// the spec's problem).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Kind {
    Unconstrained,
    MeanInBox,
    Pointwise,
}

impl Kind {
    pub const ALL: [Kind; 3] = [Kind::Unconstrained, Kind::MeanInBox, Kind::Pointwise];

    pub fn name(self) -> &'static str {
        match self {
            Kind::Unconstrained => "unconstrained (Eq. 1)",
            Kind::MeanInBox => "mean error near upright ≤ 0.004",
            Kind::Pointwise => "every sample near upright ≤ 0.01",
        }
    }
}

/// One model's results.
pub struct Outcome {
    pub kind: Kind,
    /// Mean error norm of the increments on held-out rows near upright, elsewhere.
    pub near: f64,
    pub far: f64,
    /// The same at rest (|θ| < 0.1, |ω| < 0.2).
    pub rest: f64,
    /// Whether the trained model met its constraints on the training data.
    pub met: bool,
    pub episodes: Vec<Episode>,
}

/// Whether a state is in the constraint's region (the spec's box).
fn near_upright(x: &[f32]) -> bool {
    x[0].abs() < 0.3 && x[1].abs() < 1.0
}

/// The mean error norm of `net` on `data`'s rows near upright, elsewhere, and at rest.
pub fn errors(net: &HostMlp, data: &Dataset) -> Result<(f64, f64, f64)> {
    let mut net = net.clone();
    let (states, actions) = (data.table(Block::State), data.table(Block::Action));
    let target = data.table(Block::Target);
    let (mut near, mut far, mut rest) = ((0.0, 0usize), (0.0, 0usize), (0.0, 0usize));
    for i in 0..data.len() {
        let x = [states.row(i), actions.row(i)].concat();
        let y = target.row(i);
        let p = net.forward(&x)?;
        let e = (((p[0] - y[0]) as f64).powi(2) + ((p[1] - y[1]) as f64).powi(2)).sqrt();
        let acc = if near_upright(&x) {
            &mut near
        } else {
            &mut far
        };
        acc.0 += e;
        acc.1 += 1;
        if x[0].abs() < 0.1 && x[1].abs() < 0.2 {
            rest.0 += e;
            rest.1 += 1;
        }
    }
    let mean = |(sum, n): (f64, usize)| sum / n.max(1) as f64;
    Ok((mean(near), mean(far), mean(rest)))
}

/// Trains every model and runs it on every task, on rayon's threads.
pub fn models(
    s: &Settings,
    problems: &[(Kind, ConstrainedProblem)],
    data: &Dataset,
    held: &Dataset,
    tasks: &[[f64; 2]],
) -> Result<Vec<Outcome>> {
    let jobs: Vec<(Kind, &ConstrainedProblem, u64)> = problems
        .iter()
        .flat_map(|(k, p)| (0..s.seeds).map(move |r| (*k, p, s.seed + 1000 * r as u64)))
        .collect();
    lab::jobs::parallel(&jobs, false, |(kind, problem, seed)| {
        let t = train(s, (*problem).clone(), data, *seed)?;
        let (near, far, rest) = errors(&t.net, held)?;
        let episodes = tasks
            .iter()
            .map(|&start| episode(s, &t.net, start))
            .collect::<Result<Vec<_>>>()?;
        eprintln!(
            "  {} seed {seed}: error near upright {near:.5}",
            kind.name()
        );
        Ok(Outcome {
            kind: *kind,
            near,
            far,
            rest,
            met: t.report.feasible(),
            episodes,
        })
    })
}

/// The training data (seed `s.seed`) and a held-out set a quarter its size (the next seed).
fn data_sets(s: &Settings) -> Result<(Dataset, Dataset)> {
    let held = Settings {
        episodes: (s.episodes / 4).max(1),
        ..s.clone()
    };
    Ok((collect(s, s.seed)?, collect(&held, s.seed + 1)?))
}

/// The experiment: data, both kinds over the seeds, the tasks, the table and the figure.
pub fn run(s: &Settings, out: &std::path::Path) -> Result<String> {
    let start = std::time::Instant::now();
    eprintln!(
        "collecting {} episodes with the analytic model's controller",
        s.episodes
    );
    let (data, held) = data_sets(s)?;
    data.save_safetensors(out.join("dataset.safetensors"), &Default::default())?;
    let tasks = tasks(s.tasks, 1);
    let problems = [
        (Kind::Unconstrained, s.unconstrained()?),
        (Kind::MeanInBox, s.mean_in_box()?),
        (Kind::Pointwise, s.problem.clone()),
    ];
    eprintln!(
        "training {} models and running {} tasks each",
        problems.len() * s.seeds,
        tasks.len()
    );
    let outcomes = models(s, &problems, &data, &held, &tasks)?;
    crate::plot::trajectories(&out.join("trajectory"), &outcomes, s)?;
    let table = summary(s, &outcomes, data.len(), start.elapsed().as_secs_f64());
    suffice::io::write_atomic(&out.join("table.md"), table.as_bytes())?;
    Ok(table)
}

/// The candidates on the validation tasks, against the unconstrained model: the spec's
/// constraint at three tolerances, then two other readings of "accurate where it
/// matters" — the mean error at rest only, and every sample near upright within a bound
/// (docs/pendulum.md says what was chosen).
pub fn validation(s: &Settings, n: usize, out: &std::path::Path) -> Result<String> {
    let (data, held) = data_sets(s)?;
    let tasks = tasks(n, 2);
    let mean = s.mean_in_box()?;
    let mut named = vec![(
        "unconstrained (Eq. 1)".to_string(),
        Kind::Unconstrained,
        s.unconstrained()?,
    )];
    for eps in [0.001, 0.002, 0.004] {
        named.push((
            format!("mean error in the box ≤ {eps}"),
            Kind::MeanInBox,
            with_epsilon(&mean, eps)?,
        ));
    }
    let o = s.problem.objective();
    let objective = || {
        ConstrainedProblem::builder()
            .objective(o.function.clone(), o.region.clone())
            .estimator(s.problem.estimator())
    };
    let rest = in_box(Block::State, vec![-0.1, -0.2], vec![0.1, 0.2])?;
    named.push((
        "mean error at rest (θ within ±0.1, ω within ±0.2) ≤ 0.002".into(),
        Kind::MeanInBox,
        objective()
            .constraint("at_rest", ErrorNorm, rest, 0.002)
            .build()?,
    ));
    named.push((
        "every sample in the box ≤ 0.01 (pointwise)".into(),
        Kind::Pointwise,
        s.problem.clone(),
    ));
    let problems: Vec<(Kind, ConstrainedProblem)> =
        named.iter().map(|(_, k, p)| (*k, p.clone())).collect();
    let outcomes = models(s, &problems, &data, &held, &tasks)?;
    let mut text = format!(
        "{n} validation tasks (seed 2), {} seeds each; means over the seeds\n\n\
         | model | error near upright | error at rest | success | cost |\n|---|---|---|---|---|\n",
        s.seeds
    );
    let show = |v: Vec<f64>, digits: usize| mean_cell(&v, digits);
    for ((label, _, _), chunk) in named.iter().zip(outcomes.chunks(s.seeds)) {
        text += &format!(
            "| {label} | {} | {} | {} | {} |\n",
            show(chunk.iter().map(|o| o.near).collect(), 5),
            show(chunk.iter().map(|o| o.rest).collect(), 5),
            show(chunk.iter().map(|o| rate(&o.episodes)).collect(), 3),
            show(chunk.iter().map(|o| mean_cost(&o.episodes)).collect(), 2),
        );
    }
    suffice::io::write_atomic(&out.join("validation.md"), text.as_bytes())?;
    Ok(text)
}

fn with_epsilon(p: &ConstrainedProblem, eps: f64) -> Result<ConstrainedProblem> {
    let o = p.objective();
    let mut b = ConstrainedProblem::builder()
        .objective(o.function.clone(), o.region.clone())
        .estimator(p.estimator());
    for c in p.constraints() {
        b = b.constraint(&c.name, c.term.function.clone(), c.term.region.clone(), eps);
    }
    b.build()
}

fn rate(e: &[Episode]) -> f64 {
    e.iter().filter(|e| e.success).count() as f64 / e.len().max(1) as f64
}

fn mean_cost(e: &[Episode]) -> f64 {
    e.iter().map(|e| e.cost).sum::<f64>() / e.len().max(1) as f64
}

/// A named per-episode number.
type Measure<'a> = (&'a str, &'a dyn Fn(&Episode) -> f64);

/// The table: per kind, held-out errors, success and cost over seeds (95 % t-intervals),
/// then the paired differences over tasks (each task's mean over seeds).
// Long on purpose: the summary text, section by section, in the order it prints.
pub fn summary(s: &Settings, outcomes: &[Outcome], rows: usize, seconds: f64) -> String {
    use lab::stats::{mean, paired};
    let fmt = interval_cell;
    let decisions: usize = outcomes
        .iter()
        .flat_map(|o| &o.episodes)
        .map(|e| e.angles.len() - 1)
        .sum();
    let solved: usize = outcomes
        .iter()
        .flat_map(|o| &o.episodes)
        .map(|e| e.solved)
        .sum();
    let controller = match s.controller {
        Controller::Algorithm2 => "Algorithm 2 (30 Adam iterations)".to_string(),
        Controller::Sqp => {
            format!("the second-order solver (SQP), the network's kinks rounded over {SMOOTHING}")
        }
    };
    let mut t = format!(
        "controller: {controller}; decisions solved to KKT 1e-6: {solved} of {decisions}\n"
    );
    t += &format!(
        "{} training rows; {} seeds per kind; {} tasks; {seconds:.0} s\n\n\
         | model | error near upright, held-out | error elsewhere | success rate | cost per task |\n\
         |---|---|---|---|---|\n",
        rows, s.seeds, s.tasks
    );
    let of = |k: Kind| outcomes.iter().filter(move |o| o.kind == k);
    let kinds: Vec<Kind> = Kind::ALL
        .into_iter()
        .filter(|&k| of(k).next().is_some())
        .collect();
    for &kind in &kinds {
        let near: Vec<f64> = of(kind).map(|o| o.near).collect();
        let far: Vec<f64> = of(kind).map(|o| o.far).collect();
        let succ: Vec<f64> = of(kind).map(|o| rate(&o.episodes)).collect();
        let cost: Vec<f64> = of(kind).map(|o| mean_cost(&o.episodes)).collect();
        let met = match kind {
            Kind::Unconstrained => String::new(),
            _ => format!(
                " ({}/{} met ε on the training data)",
                of(kind).filter(|o| o.met).count(),
                near.len()
            ),
        };
        t += &format!(
            "| {}{met} | {} | {} | {} | {} |\n",
            kind.name(),
            fmt(&near, 5),
            fmt(&far, 5),
            fmt(&succ, 3),
            fmt(&cost, 4)
        );
    }
    let per_task = |k: Kind, f: &dyn Fn(&Episode) -> f64| -> Vec<f64> {
        (0..s.tasks)
            .map(|i| mean(&of(k).map(|o| f(&o.episodes[i])).collect::<Vec<_>>()).unwrap_or(0.0))
            .collect()
    };
    t += "\nWhere the tasks go (all seeds): the share whose real trajectory leaves the box \
          (|θ| < 0.3, |ω| < 1), and the success rate of those that leave and of those that stay:\n\n";
    for &kind in &kinds {
        let all: Vec<&Episode> = of(kind).flat_map(|o| &o.episodes).collect();
        let share = |left: bool| {
            let part: Vec<&&Episode> = all.iter().filter(|e| e.left_box == left).collect();
            let ok = part.iter().filter(|e| e.success).count();
            (part.len(), ok as f64 / part.len().max(1) as f64)
        };
        let ((n_left, ok_left), (n_in, ok_in)) = (share(true), share(false));
        t += &format!(
            "- {}: {:.3} leave; success {ok_left:.3} of those ({n_left}), {ok_in:.3} of the rest ({n_in})\n",
            kind.name(),
            n_left as f64 / all.len().max(1) as f64
        );
    }
    t += "\nPaired comparisons, each constrained kind − unconstrained. First over tasks (each \
          task's mean over seeds; 95 % bootstrap interval, sign-flip p): a statement about \
          these trained models; then with the training seed as the unit (each seed's mean \
          over tasks, the two models of a seed paired; 95 % t-interval over seeds, a \
          seed × task bootstrap interval, the exact sign-flip p over seeds): what a claim \
          about the training method rests on, since another training draws other models:\n\n";
    let success = |e: &Episode| f64::from(u8::from(e.success));
    let cost = |e: &Episode| e.cost;
    let measures: [Measure; 2] = [("success", &success), ("cost", &cost)];
    for (kind, (what, f)) in kinds
        .iter()
        .skip(1)
        .flat_map(|&k| measures.iter().map(move |m| (k, *m)))
    {
        let (u, c) = (per_task(Kind::Unconstrained, f), per_task(kind, f));
        let d: Vec<f64> = c.iter().zip(&u).map(|(c, u)| c - u).collect();
        let by_seed: Vec<Vec<f64>> = of(kind)
            .zip(of(Kind::Unconstrained))
            .map(|(c, u)| {
                c.episodes
                    .iter()
                    .zip(&u.episodes)
                    .map(|(c, u)| f(c) - f(u))
                    .collect()
            })
            .collect();
        let seeds = match lab::stats::over_seeds(&by_seed, 12) {
            Some(o) => format!(
                "; over seeds {:+.4}, t [{:+.4}, {:+.4}], seed × task bootstrap [{:+.4}, {:+.4}], exact sign-flip p = {:.3} ({} seeds)",
                o.mean, o.t_ci.0, o.t_ci.1, o.boot_ci.0, o.boot_ci.1, o.p, o.seeds
            ),
            None => "; over seeds: fewer than two seeds".into(),
        };
        t += &match paired(&d, 11) {
            // The permutation test's smallest p is 1 / 10 001: below 0.001 says so.
            Some(p) => format!(
                "- {}, {what}: over tasks {:+.4} [{:+.4}, {:+.4}], {} ({} tasks){seeds}\n",
                kind.name(),
                p.mean,
                p.ci.0,
                p.ci.1,
                if p.p < 0.001 {
                    "p < 0.001".to_string()
                } else {
                    format!("p = {:.3}", p.p)
                },
                p.n
            ),
            None => format!("- {}, {what}: no tasks\n", kind.name()),
        };
    }
    t
}
