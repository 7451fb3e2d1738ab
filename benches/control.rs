//! Horizon decisions solved to a KKT residual of 1e-6: the second-order solver
//! ([`SqpPolicy`]) beside Algorithm 2 ([`HorizonPolicy`], stopping as soon as it is solved),
//! on the pendulum example's problem (`lab::pendulum::mpc`, `T = 20`) through a
//! 3 → 64 → 64 → 2 network fitted to the pendulum, PReLU and tanh. Receding-horizon
//! sequences: each decision warm-started from the last, the state moved on by the real
//! pendulum under the second-order solver's action; Algorithm 2 decides from the same
//! states with its own warm start. One thread.
//!
//! Writes `target/suffice/control.json`: the weights, every decision's state and the
//! plan and multipliers the second-order solver started from, and both solvers' results,
//! for `benches/baseline/control.py` (the same problems in CasADi + IPOPT, the Algorithm 2
//! loop under `jax.jit`). Run: `cargo bench --bench control` (`-- --quick` for a short
//! run).

use lab::pendulum::fit::fitted;
use lab::pendulum::mpc::{self, Balance, Model};
use lab::pendulum::system::{Pendulum, U_MAX};
use serde_json::{Value, json};
use std::time::Instant;
use suffice::control::{ActionStep, ControlConfig, HorizonPolicy, Outcome};
use suffice::model::{Activation, HostMlp};
use suffice::prelude::*;

/// The width over which the third run rounds PReLU's kinks.
const SMOOTHING: f64 = 0.01;

/// Algorithm 2's iteration cap when it runs until solved.
const ALGORITHM2_CAP: usize = 3000;

struct Row {
    ms: Vec<f64>,
    solved: usize,
    kkt: Vec<f64>,
    iterations: Vec<usize>,
}

impl Row {
    fn new() -> Self {
        Row {
            ms: Vec::new(),
            solved: 0,
            kkt: Vec::new(),
            iterations: Vec::new(),
        }
    }
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        f64::NAN
    } else {
        v[v.len() / 2]
    }
}

/// One network: the SQP through it (its PReLU kinks rounded over `tau` if `tau > 0`) and,
/// when `tau = 0`, Algorithm 2 from the same states.
fn run(
    activation: Activation,
    tau: f64,
    episodes: usize,
    steps: usize,
) -> Result<(Value, Row, Row)> {
    let net = fitted(activation, &[64, 64], 3000, 1)?;
    let mut sqp = mpc::sqp_policy()?;
    let mut alg2 = HorizonPolicy::new(
        ControlConfig {
            step: ActionStep::Adam { lr: 0.3 },
            dual_lr: 0.5,
            iterations: ALGORITHM2_CAP,
            stop_when_solved: true,
            lower: vec![-U_MAX],
            upper: vec![U_MAX],
            ..ControlConfig::default()
        },
        20,
    )?;
    let mut problem = Balance {
        model: Model::learned_smoothed(&net, tau)?,
    };
    let real = Pendulum::real();
    let mut rng = Rng::seed_from(9);
    let (mut a, mut b) = (Row::new(), Row::new());
    let mut decisions = Vec::new();
    for _ in 0..episodes {
        sqp.reset();
        alg2.reset();
        let mut x = [rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5)];
        for _ in 0..steps {
            let warm = sqp.warm_start(1);
            let t = Instant::now();
            let d = sqp.decide(&mut problem, &x, None)?;
            a.ms.push(t.elapsed().as_secs_f64() * 1e3);
            a.solved += usize::from(d.status.outcome == Outcome::Converged);
            a.kkt.push(d.status.kkt.max());
            a.iterations.push(d.iterations);
            if tau > 0.0 {
                decisions.push(
                    json!({"state": x, "sqp": {"cost": d.cost, "kkt": d.status.kkt.max(),
                    "outcome": format!("{:?}", d.status.outcome), "ms": a.ms.last()}}),
                );
                x = real.step(x, d.action[0]);
                continue;
            }
            let t = Instant::now();
            let e = alg2.decide(&mut problem, &x, None)?;
            b.ms.push(t.elapsed().as_secs_f64() * 1e3);
            b.solved += usize::from(e.status.outcome == Outcome::Converged);
            b.kkt.push(e.status.kkt.max());
            b.iterations.push(e.iterations);
            decisions.push(json!({
                "state": x,
                "warm_plan": warm.as_ref().map(|w| w.0.clone()),
                "warm_lambda": warm.as_ref().map(|w| w.1.clone()),
                "sqp": {"plan": d.plan, "lambda": d.lambda, "cost": d.cost, "kkt": d.status.kkt.max(),
                        "outcome": format!("{:?}", d.status.outcome), "iterations": d.iterations,
                        "ms": a.ms.last()},
                "algorithm2": {"plan": e.plan, "cost": e.cost, "kkt": e.status.kkt.max(),
                               "outcome": format!("{:?}", e.status.outcome), "iterations": e.iterations,
                               "ms": b.ms.last()},
            }));
            x = real.step(x, d.action[0]);
        }
    }
    Ok((
        json!({"activation": format!("{activation:?}"), "network": weights(&net),
               "decisions": decisions}),
        a,
        b,
    ))
}

fn weights(net: &HostMlp) -> Value {
    let (layers, slopes) = net.weights();
    json!({
        "layers": layers.iter().map(|l| json!({"weight": l.weight, "bias": l.bias,
                                                "n_in": l.n_in, "n_out": l.n_out})).collect::<Vec<_>>(),
        "slopes": slopes,
    })
}

/// `-- --profile tanh|prelu`: SQP decisions alone for a few seconds, for `perf`.
fn profile(activation: Activation) -> Result<()> {
    let net = fitted(activation, &[64, 64], 3000, 1)?;
    let mut sqp = mpc::sqp_policy()?;
    let tau: f64 = std::env::var("SMOOTH")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0);
    let mut problem = Balance {
        model: Model::learned_smoothed(&net, tau)?,
    };
    let real = Pendulum::real();
    let mut rng = Rng::seed_from(9);
    let (mut solved, mut cost) = (0, 0.0);
    let t = Instant::now();
    let mut n = 0;
    while t.elapsed().as_secs_f64() < 8.0 {
        sqp.reset();
        let mut x = [rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5)];
        for _ in 0..20 {
            let d = sqp.decide(&mut problem, &x, None)?;
            solved += usize::from(d.status.converged());
            cost += x[0] * x[0] + 0.1 * x[1] * x[1];
            x = real.step(x, d.action[0]);
            n += 1;
        }
    }
    println!(
        "{n} decisions, {:.3} ms each, {solved} solved, closed-loop cost per decision {:.5}",
        t.elapsed().as_secs_f64() * 1e3 / n as f64,
        cost / n as f64
    );
    Ok(())
}

/// `-- --jet`: µs per `JetMlp::linearize` and per `curvature` of the 3 → 64 → 64 → 2 tanh network.
fn jet() -> Result<()> {
    let act = if std::env::var("JET_PRELU").is_ok() {
        Activation::Prelu
    } else {
        Activation::Tanh
    };
    let net = fitted(act, &[64, 64], 10, 1)?;
    let jet = suffice::model::JetMlp::from_host(&net);
    let mut tape = suffice::model::Jet::default();
    let (mut y, mut j, mut h) = ([0.0; 2], [0.0; 6], [0.0; 9]);
    let n = 200_000;
    let t = Instant::now();
    for k in 0..n {
        let x = [0.1 + 1e-6 * k as f64, -0.2, 0.3];
        jet.linearize(&x, &mut y, &mut j, &mut tape)?;
    }
    let lin = t.elapsed().as_secs_f64() / n as f64 * 1e6;
    let t = Instant::now();
    for _ in 0..n {
        jet.curvature(&tape, &[0.3, -0.7], &mut h)?;
    }
    let curv = t.elapsed().as_secs_f64() / n as f64 * 1e6;
    println!("linearize {lin:.3} µs, curvature {curv:.3} µs ({y:?})");
    Ok(())
}

fn main() -> Result<()> {
    if std::env::args().any(|a| a == "--jet") {
        return jet();
    }
    if let Some(kind) = std::env::args().skip_while(|a| a != "--profile").nth(1) {
        return profile(if kind == "prelu" {
            Activation::Prelu
        } else {
            Activation::Tanh
        });
    }
    let quick = std::env::args().any(|a| a == "--quick");
    let (episodes, steps) = if quick { (2, 10) } else { (10, 20) };
    let mut out = Vec::new();
    println!(
        "horizon T = 20, 3 → 64 → 64 → 2 fitted to the pendulum, {} decisions each, KKT tolerance 1e-6",
        episodes * steps
    );
    // `-- --only tanh|prelu`: one network (for `perf`).
    let only = std::env::args()
        .skip_while(|a| a != "--only")
        .nth(1)
        .map(|s| s.to_lowercase());
    // PReLU's kinks make the problem non-smooth: the third run plans through a copy
    // whose kinks are rounded over SMOOTHING (`JetMlp::smoothed`).
    for (activation, tau) in [
        (Activation::Tanh, 0.0),
        (Activation::Prelu, 0.0),
        (Activation::Prelu, SMOOTHING),
    ] {
        let name = format!("{activation:?}").to_lowercase();
        if only.as_ref().is_some_and(|o| *o != name) {
            continue;
        }
        let (value, sqp, alg2) = run(activation, tau, episodes, steps)?;
        out.push(value);
        let n = sqp.ms.len();
        let rows: &[(&str, &Row)] = if tau > 0.0 {
            &[("SQP, kinks rounded", &sqp)]
        } else {
            &[("SQP", &sqp), ("Algorithm 2", &alg2)]
        };
        for (name, r) in rows {
            let its: Vec<f64> = r.iterations.iter().map(|&i| i as f64).collect();
            println!(
                "  {activation:?} {name:<19} median {:>8.3} ms, mean {:>8.3} ms; solved {:>3} / {n}; median residual {:.1e}; median iterations {:.0}",
                median(&r.ms),
                r.ms.iter().sum::<f64>() / n as f64,
                r.solved,
                median(&r.kkt),
                median(&its),
            );
        }
        if tau == 0.0 {
            println!(
                "  {activation:?} SQP / Algorithm 2 median time: {:.1}x faster",
                median(&alg2.ms) / median(&sqp.ms)
            );
        }
    }
    let path = std::path::Path::new("target/suffice/control.json");
    let body = serde_json::to_vec(&json!({"horizon": 20, "u_max": U_MAX,
                                          "algorithm2_cap": ALGORITHM2_CAP, "runs": out}))
    .map_err(|e| Error::invalid("control.json", e.to_string()))?;
    suffice::io::write_atomic(path, &body)?;
    println!("wrote {}", path.display());
    Ok(())
}
