//! One spec over many training seeds: a run per seed in one folder, and the table over
//! seeds that a claim about the method rests on (each seed's run is one draw: its
//! initial weights, its batches and its held-out split).

use super::{RunOptions, RunRecord, Section};
use crate::error::{Error, Result};
use crate::problem::{Confidence, Scores, Verdict};
use crate::spec::{Experiment, Registry};
use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, StudentsT};
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

/// What a sweep does to each seed's experiment before it runs.
pub type Prepare<'a> = dyn Fn(&mut Experiment) -> Result<()> + 'a;

/// How a sweep runs: where, and whether its runs continue from their checkpoints.
#[derive(Default)]
pub struct SweepOptions<'a> {
    /// The sweep's folder (default: the spec's `outputs.dir/<name>-seeds-A-B`).
    pub out: Option<PathBuf>,
    /// Continue each seed's run from its checkpoint (a finished one stays as it is).
    pub resume: Option<Vec<Section>>,
    /// Stops the sweep before its next step, as [`RunOptions::stop_when`].
    pub stop: Option<&'a AtomicBool>,
    /// Called before each seed's run with the seed, its position and the count.
    pub on_seed: Option<&'a mut dyn FnMut(u64, usize, usize)>,
    /// Observes every seed's run in turn.
    pub observer: Option<&'a mut dyn crate::solver::Observer>,
    /// Applied to each seed's experiment before it runs (another data file, a device).
    pub prepare: Option<&'a Prepare<'a>>,
}

/// One seed's run, as the sweep keeps it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedRun {
    /// The training seed (`solver.seed`).
    pub seed: u64,
    /// The run's folder.
    pub out: PathBuf,
    /// Steps taken.
    pub steps: u64,
    /// Every constraint met on the training rows (the solver's report).
    pub feasible: bool,
    /// Per constraint, its value on the training rows and whether it meets ε there.
    pub training: Vec<(String, f64, bool)>,
    /// The scores on the held-out rows, with certificates.
    pub held_out: Option<Scores>,
    /// The scores on the test rows, with certificates.
    pub test: Option<Scores>,
    /// The model validation kept, scored the same way (none without one).
    #[serde(default)]
    pub kept: Option<super::Kept>,
}

/// One term on one part of the data, over the seeds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SeedSummary {
    /// `training`, `held_out` or `test`.
    pub part: String,
    /// The term's name.
    pub term: String,
    /// Seeds with a value (a region empty on a seed's rows gives none).
    pub seeds: usize,
    /// The mean over them.
    pub mean: f64,
    /// Their standard deviation (`None` for one seed).
    pub sd: Option<f64>,
    /// The 95 % t-interval of the mean over seeds (`None` for one seed).
    pub interval: Option<(f64, f64)>,
    /// Seeds whose value meets ε (constraints only).
    pub met: Option<usize>,
    /// Seeds whose bound meets ε (held-out and test constraints only).
    pub met_with_confidence: Option<usize>,
}

/// A finished sweep.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SweepRecord {
    /// The spec.
    pub spec: PathBuf,
    /// The sweep's folder.
    pub out: PathBuf,
    /// Every seed's run, in order.
    pub runs: Vec<SeedRun>,
    /// Every term on every part, over the seeds.
    pub summary: Vec<SeedSummary>,
}

/// Runs `spec` (with `overrides`) once per seed in `seeds`, each into `seed-N/` of the
/// sweep's folder, and writes `sweep.json`, `sweep.csv` (one row per seed, part and
/// term) and `sweep.txt` (the table over seeds) there.
pub fn sweep(
    spec: &Path,
    registry: &Registry,
    overrides: &[(String, toml::Value)],
    seeds: &[u64],
    mut options: SweepOptions<'_>,
) -> Result<SweepRecord> {
    let (Some(&first), Some(&last)) = (seeds.first(), seeds.last()) else {
        return Err(Error::invalid("seeds", "a sweep needs at least one seed"));
    };
    let load = |seed: u64| {
        let mut o = overrides.to_vec();
        o.push((
            "solver.seed".into(),
            toml::Value::Integer(seed_value(seed)?),
        ));
        Experiment::load_with(spec, registry, &o)
    };
    let out = match &options.out {
        Some(o) => o.clone(),
        None => {
            let base = load(first)?.output_dir()?;
            let name = base.file_name().map(|n| n.to_string_lossy().into_owned());
            base.with_file_name(format!("{}-seeds-{first}-{last}", name.unwrap_or_default()))
        }
    };
    let mut runs = Vec::with_capacity(seeds.len());
    for (i, &seed) in seeds.iter().enumerate() {
        if let Some(f) = options.on_seed.as_mut() {
            f(seed, i, seeds.len());
        }
        let mut exp = load(seed)?;
        if let Some(p) = options.prepare {
            p(&mut exp)?;
        }
        let mut run = RunOptions::default().out(out.join(format!("seed-{seed}")));
        if let Some(allowed) = &options.resume {
            run = run.resume(allowed);
        }
        if let Some(flag) = options.stop {
            run = run.stop_when(flag);
        }
        if let Some(o) = options.observer.as_deref_mut() {
            run = run.observe(o);
        }
        let record = exp.run(run)?;
        let stopped = record.interrupted();
        runs.push(seed_run(seed, record));
        if stopped {
            return Err(Error::invalid(
                "sweep",
                format!("interrupted during seed {seed}; `--resume` continues the sweep"),
            ));
        }
    }
    let record = SweepRecord {
        spec: spec.to_path_buf(),
        summary: summarise(&runs),
        out,
        runs,
    };
    record.write()?;
    Ok(record)
}

fn seed_value(seed: u64) -> Result<i64> {
    i64::try_from(seed).map_err(|_| Error::invalid("seeds", format!("{seed} is too large")))
}

fn seed_run(seed: u64, r: RunRecord) -> SeedRun {
    SeedRun {
        seed,
        out: r.out,
        steps: r.report.steps,
        feasible: r.report.feasible(),
        training: r
            .report
            .constraints
            .iter()
            .map(|c| (c.name.clone(), c.value, c.satisfied))
            .collect(),
        held_out: r.held_out,
        test: r.test,
        kept: r.kept,
    }
}

/// Mean, standard deviation and 95 % t-interval of the mean.
fn spread(values: &[f64]) -> (f64, Option<f64>, Option<(f64, f64)>) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    if values.len() < 2 {
        return (mean, None, None);
    }
    let sd = (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt();
    let t = StudentsT::new(0.0, 1.0, n - 1.0)
        .map(|d| d.inverse_cdf(0.975))
        .unwrap_or(f64::NAN);
    let half = t * sd / n.sqrt();
    (mean, Some(sd), Some((mean - half, mean + half)))
}

fn summarise(runs: &[SeedRun]) -> Vec<SeedSummary> {
    let mut out = Vec::new();
    let Some(first) = runs.first() else {
        return out;
    };
    for (name, ..) in &first.training {
        let found: Vec<(f64, bool)> = runs
            .iter()
            .filter_map(|r| r.training.iter().find(|x| &x.0 == name).map(|x| (x.1, x.2)))
            .collect();
        let values: Vec<f64> = found.iter().map(|x| x.0).collect();
        if values.is_empty() {
            continue;
        }
        let (mean, sd, interval) = spread(&values);
        out.push(SeedSummary {
            part: "training".into(),
            term: name.clone(),
            seeds: values.len(),
            mean,
            sd,
            interval,
            met: Some(found.iter().filter(|x| x.1).count()),
            met_with_confidence: None,
        });
    }
    type Part = fn(&SeedRun) -> Option<&Scores>;
    let parts: [(&str, Part); 4] = [
        ("held_out", |r| r.held_out.as_ref()),
        ("test", |r| r.test.as_ref()),
        ("kept_held_out", |r| r.kept.as_ref().map(|k| &k.held_out)),
        ("kept_test", |r| {
            r.kept.as_ref().and_then(|k| k.test.as_ref())
        }),
    ];
    for (part, of) in parts {
        let Some(scores) = of(first) else { continue };
        for term in &scores.terms {
            let scored: Vec<_> = runs
                .iter()
                .filter_map(|r| of(r).and_then(|s| s.get(&term.name)))
                .collect();
            let values: Vec<f64> = scored.iter().filter_map(|t| t.value).collect();
            if values.is_empty() {
                continue;
            }
            let (mean, sd, interval) = spread(&values);
            let constraint = term.epsilon.is_some();
            let count = |p: &dyn Fn(&crate::problem::TermScore) -> bool| {
                constraint.then(|| scored.iter().filter(|t| p(t)).count())
            };
            out.push(SeedSummary {
                part: part.into(),
                term: term.name.clone(),
                seeds: values.len(),
                mean,
                sd,
                interval,
                met: count(&|t| t.verdict == Some(Verdict::Met)),
                met_with_confidence: count(&|t| {
                    t.certificate.as_ref().map(|c| c.confidence)
                        == Some(Confidence::MetWithConfidence)
                }),
            });
        }
    }
    out
}

impl SweepRecord {
    fn write(&self) -> Result<()> {
        let io = crate::io::write_atomic;
        let json = serde_json::to_string_pretty(self)
            .map_err(|e| Error::invalid("sweep", e.to_string()))?;
        io(&self.out.join("sweep.json"), json.as_bytes())?;
        io(&self.out.join("sweep.csv"), self.csv().as_bytes())?;
        io(&self.out.join("sweep.txt"), self.to_string().as_bytes())
    }

    /// One row per seed, part and term: `seed,part,term,value,upper,verdict,confidence`
    /// (empty where there is none).
    pub fn csv(&self) -> String {
        let mut s = String::from("seed,part,term,value,upper,verdict,confidence\n");
        let opt = |v: Option<f64>| v.map_or_else(String::new, |v| format!("{v:e}"));
        for r in &self.runs {
            for (name, v, met) in &r.training {
                let verdict = if *met { "met" } else { "not_met" };
                s.push_str(&format!("{},training,{name},{v:e},,{verdict},\n", r.seed));
            }
            let kept = r.kept.as_ref();
            let parts = [
                ("held_out", r.held_out.as_ref()),
                ("test", r.test.as_ref()),
                ("kept_held_out", kept.map(|k| &k.held_out)),
                ("kept_test", kept.and_then(|k| k.test.as_ref())),
            ];
            for (part, scores) in parts {
                for t in scores.iter().flat_map(|s| &s.terms) {
                    let c = t.certificate.as_ref();
                    s.push_str(&format!(
                        "{},{part},{},{},{},{},{}\n",
                        r.seed,
                        t.name,
                        opt(t.value),
                        opt(c.and_then(|c| c.upper)),
                        t.verdict.map_or_else(String::new, |v| snake(&v)),
                        c.map_or_else(String::new, |c| snake(&c.confidence)),
                    ));
                }
            }
        }
        s
    }
}

/// A unit enum's serde name.
fn snake<T: Serialize>(v: &T) -> String {
    serde_json::to_value(v)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_default()
}

impl std::fmt::Display for SweepRecord {
    /// The table over seeds.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let sig = crate::problem::sig;
        writeln!(
            f,
            "{} seeds ({}); each value over seeds: mean ± sd [95 % t-interval of the mean]",
            self.runs.len(),
            self.runs
                .iter()
                .map(|r| r.seed.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        )?;
        writeln!(
            f,
            "| rows | term | seeds | value | met | met with confidence |"
        )?;
        writeln!(f, "|---|---|---|---|---|---|")?;
        for s in &self.summary {
            let value = match (s.sd, s.interval) {
                (Some(sd), Some((lo, hi))) => {
                    format!("{} ± {} [{}, {}]", sig(s.mean), sig(sd), sig(lo), sig(hi))
                }
                _ => sig(s.mean),
            };
            let of =
                |k: Option<usize>| k.map_or_else(|| "—".into(), |k| format!("{k}/{}", s.seeds));
            writeln!(
                f,
                "| {} | {} | {} | {value} | {} | {} |",
                s.part.replace('_', "-"),
                s.term,
                s.seeds,
                of(s.met),
                of(s.met_with_confidence)
            )?;
        }
        Ok(())
    }
}
