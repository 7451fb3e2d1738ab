//! Why the controller does what it does: each model's landing points and their slopes
//! along lines in action space against the simulator's, and how much of the model error
//! the ball's spin (absent from the state) explains.

use crate::experiments::{self, Collected, Settings, Trained};
use crate::variants::Kind;
use candle_core::{Device, Module, Tensor};
use lab::ball_paddle::analytic::Analytic;
use lab::ball_paddle::sim::{self, Physics};
use lab::table::Spread;
use nalgebra::{Vector2, Vector3};
use std::fmt::Write as _;
use suffice::prelude::*;

/// Lines probed, and points per line (t from −1 to 1).
const LINES: usize = 40;
const POINTS: usize = 41;
/// A unit step along a line moves each action component by this much: m/s, m/s, m/s,
/// rad, rad.
const SCALE: [f64; 5] = [0.5, 0.5, 0.5, 0.1, 0.1];

/// One model along the probe lines, against the simulator: one value per training seed
/// (one for the simulator and the analytic model).
#[derive(Clone, Debug)]
pub struct Roughness {
    /// The model (or "simulator").
    pub name: String,
    /// Mean distance of its predicted landing point from the simulator's, m.
    pub landing_error: Vec<f64>,
    /// Mean ‖dp/dt − dp_sim/dt‖ over mean ‖dp_sim/dt‖ (central differences along the line).
    pub slope_error: Vec<f64>,
    /// Mean ‖d²p/dt²‖ along the lines, m per unit² (second differences): how much the
    /// gradient the controller follows turns.
    pub roughness: Vec<f64>,
}

/// One seed's `(landing error, slope error, roughness)`.
type Probe = (f64, f64, f64);

/// Landing displacement from the hit point for a rebound velocity; `None` if it falls.
fn landing(v: Vector3<f64>) -> Option<Vector2<f64>> {
    sim::landing(Vector2::zeros(), v).map(|(p, _, _)| p)
}

fn metrics(paths: &[Vec<Vector2<f64>>], truth: &[Vec<Vector2<f64>>]) -> Probe {
    let h = 2.0 / (POINTS - 1) as f64;
    let (mut land, mut slope_d, mut slope_n, mut rough, mut n1, mut n2) =
        (0.0, 0.0, 0.0, 0.0, 0usize, 0usize);
    for (p, q) in paths.iter().zip(truth) {
        for k in 0..POINTS {
            land += (p[k] - q[k]).norm();
            n1 += 1;
        }
        for k in 1..POINTS - 1 {
            let dp = (p[k + 1] - p[k - 1]) / (2.0 * h);
            let dq = (q[k + 1] - q[k - 1]) / (2.0 * h);
            slope_d += (dp - dq).norm();
            slope_n += dq.norm();
            rough += ((p[k + 1] - 2.0 * p[k] + p[k - 1]) / (h * h)).norm();
            n2 += 1;
        }
    }
    (
        land / n1.max(1) as f64,
        slope_d / slope_n.max(1e-12),
        rough / n2.max(1) as f64,
    )
}

impl Roughness {
    fn of(name: &str, probes: &[Probe]) -> Self {
        Roughness {
            name: name.to_string(),
            landing_error: probes.iter().map(|p| p.0).collect(),
            slope_error: probes.iter().map(|p| p.1).collect(),
            roughness: probes.iter().map(|p| p.2).collect(),
        }
    }
}

/// Landing points of `model` on every line.
fn model_paths(
    model: &dyn Module,
    lines: &[(Vector3<f64>, Vec<[f64; 5]>)],
) -> Result<Vec<Vec<Vector2<f64>>>> {
    let mut out = Vec::with_capacity(lines.len());
    for (v_in, actions) in lines {
        let rows: Vec<f32> = actions
            .iter()
            .flat_map(|a| [v_in.x, v_in.y, v_in.z, a[0], a[1], a[2], a[3], a[4]].map(|v| v as f32))
            .collect();
        let x = Tensor::from_vec(rows, (actions.len(), 8), &Device::Cpu)?;
        let v = model
            .forward(&x)?
            .to_dtype(candle_core::DType::F64)?
            .to_vec2::<f64>()?;
        // A prediction that does not rise lands where it was hit: the path stays defined.
        out.push(
            v.iter()
                .map(|r| landing(Vector3::new(r[0], r[1], r[2])).unwrap_or_else(Vector2::zeros))
                .collect(),
        );
    }
    Ok(out)
}

/// Probes `models` (every training seed of each) and the analytic base along seeded
/// random lines through held-out impacts; the simulator's ball arrives without spin.
pub fn roughness(
    physics: &Physics,
    models: &[(String, Vec<&Trained>)],
    base: &Analytic,
    held_out: &Dataset,
    seed: u64,
) -> Result<Vec<Roughness>> {
    let mut rng = Rng::seed_from(seed ^ 0x90F);
    let mut lines = Vec::new();
    let mut truth = Vec::new();
    let (state, action) = (held_out.table(Block::State), held_out.table(Block::Action));
    let mut tries = 0;
    while lines.len() < LINES.min(held_out.len()) && tries < 50 * LINES {
        tries += 1;
        let i = rng.below(held_out.len());
        let (s, a0) = (state.row(i), action.row(i));
        let v_in = Vector3::new(s[0] as f64, s[1] as f64, s[2] as f64);
        let mut d: [f64; 5] = std::array::from_fn(|_| rng.normal());
        let norm = d.iter().map(|x| x * x).sum::<f64>().sqrt().max(1e-12);
        for (j, x) in d.iter_mut().enumerate() {
            *x *= SCALE[j] / norm;
        }
        let actions: Vec<[f64; 5]> = (0..POINTS)
            .map(|k| {
                let t = -1.0 + 2.0 * k as f64 / (POINTS - 1) as f64;
                std::array::from_fn(|j| a0[j] as f64 + t * d[j])
            })
            .collect();
        let path: Option<Vec<Vector2<f64>>> = actions
            .iter()
            .map(|a| {
                let out = physics.impact(
                    v_in,
                    Vector3::zeros(),
                    Vector3::new(a[0], a[1], a[2]),
                    a[3],
                    a[4],
                );
                landing(out.velocity)
            })
            .collect();
        // Lines along which the true ball stops rising are not what the controller sees.
        if let Some(path) = path {
            truth.push(path);
            lines.push((v_in, actions));
        }
    }
    let mut rows = vec![Roughness::of(
        "simulator (no spin)",
        &[metrics(&truth, &truth)],
    )];
    rows.push(Roughness::of(
        "analytic (roll off by 0.1 rad)",
        &[metrics(&model_paths(base, &lines)?, &truth)],
    ));
    for (name, seeds) in models {
        let probes = seeds
            .iter()
            .map(|t| Ok(metrics(&model_paths(&t.frozen()?, &lines)?, &truth)))
            .collect::<Result<Vec<Probe>>>()?;
        rows.push(Roughness::of(name, &probes));
    }
    Ok(rows)
}

/// The probe as Markdown: each cell the spread over training seeds; then, per pair
/// `(b, a)` of rows, the roughness difference b − a paired by seed.
pub fn roughness_markdown(rows: &[Roughness], pairs: &[(usize, usize)]) -> String {
    let cell = |v: &[f64], p: usize| lab::table::spread_cell(Spread::of(v), p);
    let mut s = format!(
        "| model ({LINES} lines × {POINTS} points; spread over training seeds) | landing point vs simulator, m | slope error (relative) | roughness ‖d²p/dt²‖ |\n|---|---|---|---|\n"
    );
    for r in rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} |",
            r.name,
            cell(&r.landing_error, 4),
            cell(&r.slope_error, 3),
            cell(&r.roughness, 3)
        );
    }
    if !pairs.is_empty() {
        s.push_str("\n| roughness, b − a, paired by seed | mean (95 % t-interval), exact sign-flip p |\n|---|---|\n");
    }
    for &(b, a) in pairs {
        let (Some(x), Some(y)) = (rows.get(a), rows.get(b)) else {
            continue;
        };
        let d: Vec<Vec<f64>> = y
            .roughness
            .iter()
            .zip(&x.roughness)
            .map(|(p, q)| vec![p - q])
            .collect();
        let cell = lab::stats::over_seeds(&d, 0x90F).map_or("—".into(), |o| {
            format!(
                "{:+.3} ({:+.3} to {:+.3}), p = {:.3}",
                o.mean, o.t_ci.0, o.t_ci.1, o.p
            )
        });
        let _ = writeln!(s, "| {} − {} | {cell} |", y.name, x.name);
    }
    s
}

/// Held-out error of a model family with and without the ball's spin in its input.
#[derive(Clone, Debug)]
pub struct SpinRow {
    /// Which model.
    pub name: String,
    /// Mean ‖φ − f‖ over the held-out impacts, spread over seeds (m/s).
    pub error: Option<Spread>,
    /// Mean |φ_j − f_j| per component x, y, z (mean over seeds).
    pub components: [f64; 3],
    /// Mean |φ_j − f_j| over the small lateral components (|f_j| < 0.1, j = x, y).
    pub small: f64,
}

/// What adding the spin to the state buys.
#[derive(Clone, Debug)]
pub struct SpinStudy {
    /// Rows: analytic models, then the networks.
    pub rows: Vec<SpinRow>,
}

impl SpinStudy {
    /// As Markdown.
    pub fn markdown(&self) -> String {
        let mut s = String::from(
            "| model (held-out impacts) | mean ‖φ − f‖, m/s (seeds) | \\|e_x\\| | \\|e_y\\| | \\|e_z\\| | \\|e\\| on small x, y |\n|---|---|---|---|---|---|\n",
        );
        for r in &self.rows {
            let e = r.error.map_or("—".into(), |e| format!("{e:.4}"));
            let _ = writeln!(
                s,
                "| {} | {e} | {:.4} | {:.4} | {:.4} | {:.4} |",
                r.name, r.components[0], r.components[1], r.components[2], r.small
            );
        }
        s
    }
}

/// Per-sample `(|f_j|, |e_j|)` in row-major order, summarised.
fn summarise_errors(errors: &[(f64, f64)]) -> (f64, [f64; 3], f64) {
    let rows = errors.len() / 3;
    let mut total = 0.0;
    let mut comp = [0.0; 3];
    let (mut small, mut n_small) = (0.0, 0usize);
    for r in 0..rows {
        let e = &errors[3 * r..3 * r + 3];
        total += e.iter().map(|(_, x)| x * x).sum::<f64>().sqrt();
        for j in 0..3 {
            comp[j] += e[j].1;
            if j < 2 && e[j].0 < 0.1 {
                small += e[j].1;
                n_small += 1;
            }
        }
    }
    let n = rows.max(1) as f64;
    (
        total / n,
        comp.map(|c| c / n),
        small / n_small.max(1) as f64,
    )
}

/// Errors of a plain module over a data set, as `(|f_j|, |e_j|)` row-major.
pub fn module_errors(model: &dyn Module, data: &Dataset) -> Result<Vec<(f64, f64)>> {
    let mut out = Vec::with_capacity(3 * data.len());
    for batch in data.chunks(4096, &Device::Cpu) {
        let batch = batch?;
        let pred = model.forward(batch.input())?;
        let err = (pred - batch.target())?
            .abs()?
            .flatten_all()?
            .to_vec1::<f32>()?;
        let f = batch.target().abs()?.flatten_all()?.to_vec1::<f32>()?;
        out.extend(f.iter().zip(&err).map(|(a, b)| (*a as f64, *b as f64)));
    }
    Ok(out)
}

/// Trains unconstrained full models with and without the incoming spin in the state (the
/// first `min(seeds, 3)` training seeds) and compares their held-out errors with the
/// analytic models'.
pub fn spin_study(collected: &Collected, s: &Settings) -> Result<SpinStudy> {
    let data = &collected.data;
    let with_spin = with_state_columns(data, &collected.spin)?;
    // The same seed splits both the same way: the same rows are held out.
    let (train, held) = data.split(0.1, s.seed)?;
    let (train_spin, held_spin) = with_spin.split(0.1, s.seed)?;
    let mut rows = Vec::new();
    for (name, roll_error) in [
        ("analytic, roll off by 0.1 rad", s.roll_error),
        ("analytic, exact roll (Eq. 15)", 0.0),
    ] {
        let a = Analytic {
            alpha: lab::ball_paddle::sim::Physics::default().restitution,
            roll_error,
        };
        let (total, components, small) = summarise_errors(&module_errors(&a, &held)?);
        rows.push(SpinRow {
            name: name.into(),
            error: Spread::of(&[total]),
            components,
            small,
        });
    }
    let base = Analytic {
        alpha: lab::ball_paddle::sim::Physics::default().restitution,
        roll_error: s.roll_error,
    };
    let variants = [
        ("full, unconstrained (state: v_in)", &train, &held),
        (
            "full, unconstrained, state v_in and spin",
            &train_spin,
            &held_spin,
        ),
    ];
    let k = s.seeds.clamp(1, 3);
    let jobs: Vec<(usize, usize)> = (0..2).flat_map(|v| (0..k).map(move |r| (v, r))).collect();
    let runs = lab::jobs::parallel(&jobs, false, |&(v, r)| {
        let (name, tr, ho) = variants[v];
        let t = experiments::train(
            name,
            Kind::Full,
            ConstrainedProblem::unconstrained(ErrorNorm, everywhere()),
            base,
            tr,
            &Settings {
                train_steps: s.spin_steps,
                ..s.clone()
            },
            experiments::training_seed(s, r),
        )?;
        Ok(summarise_errors(&t.component_errors(ho)?))
    })?;
    for (v, chunk) in runs.chunks(k).enumerate() {
        let totals: Vec<f64> = chunk.iter().map(|c| c.0).collect();
        let comps: [f64; 3] =
            std::array::from_fn(|j| chunk.iter().map(|c| c.1[j]).sum::<f64>() / k as f64);
        rows.push(SpinRow {
            name: variants[v].0.into(),
            error: Spread::of(&totals),
            components: comps,
            small: chunk.iter().map(|c| c.2).sum::<f64>() / k as f64,
        });
    }
    Ok(SpinStudy { rows })
}

/// The data set with `extra` columns appended to its state (row by row).
pub fn with_state_columns(data: &Dataset, extra: &Table) -> Result<Dataset> {
    let state = data.table(Block::State);
    let (a, b) = (state.dim(), extra.dim());
    let mut values = Vec::with_capacity(data.len() * (a + b));
    for i in 0..data.len() {
        values.extend_from_slice(state.row(i));
        values.extend_from_slice(extra.row(i));
    }
    let names = state.names().iter().chain(extra.names()).cloned().collect();
    Dataset::new(
        Table::new(names, values)?,
        data.table(Block::Action).clone(),
        data.table(Block::Target).clone(),
    )
}
