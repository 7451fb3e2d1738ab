//! [`Experiment::run`](crate::spec::Experiment::run): the steps of a run, in order.

use super::{Kept, RunOptions, RunRecord};
use crate::data::{Block, Columns, Rows};
use crate::error::{Error, Result};
use crate::io::RunFolder;
use crate::solver::{
    CsvLog, History, ModelLearning, StochasticProblem, Trainer, Validation, checkpoint,
};
use crate::spec::Experiment;
use crate::spec::schema::DataSpec;
use candle_nn::VarMap;

/// Every file a run may write, and those it reads back when it resumes.
const OUTPUTS: [&str; 6] = [
    "checkpoint.safetensors",
    "metrics.csv",
    "report.json",
    "report.txt",
    "training.png",
    "best.safetensors",
];
const READ_BACK: [&str; 2] = ["checkpoint.safetensors", "metrics.csv"];

impl Experiment {
    /// Trains the spec's model as `suffice train` does and returns the record it wrote.
    ///
    /// Before any training: the device opens (before anything is written), the folder is
    /// writable and no other run holds it, the data pass the spec's gate and fit this
    /// machine's memory, and the test file is read, so a bad one fails before any work.
    /// With [`RunOptions::resume`], a checkpoint in the folder is refused unless its run
    /// matches this one's [fingerprint](Experiment::fingerprint) (less the parts allowed
    /// to change). Over several ranks, rank 0 holds the folder and writes every output;
    /// the others train alike and return a record with `written == false`.
    pub fn run(&self, options: RunOptions<'_>) -> Result<RunRecord> {
        let RunOptions {
            out,
            checkpoint_every,
            resume,
            collective,
            stop,
            mut observers,
        } = options;
        let s = self.spec();
        let out = match out {
            Some(o) => o,
            None => self.output_dir()?,
        };
        let leads = collective.rank() == 0;
        if collective.size() > 1 && matches!(s.data, DataSpec::Episodes { in_place: true, .. }) {
            return Err(Error::invalid(
                "data.in_place",
                "an episode log read in place is made into transition files in the run's folder \
                 by one process: under MPI, convert it first (`kind = \"safetensors\"`, \
                 `in_place = true` on the converted file) or read it into memory",
            ));
        }
        let dev = self.device()?;
        let folder = if leads {
            let folder = RunFolder::lock(&out)?;
            folder.check_outputs(&OUTPUTS, &READ_BACK)?;
            Some(folder)
        } else {
            None
        };
        let crate::spec::RunData {
            train,
            held_out,
            episodes,
        } = self.load_source_checked(&out)?;
        let test_set = self.load_test()?;
        if let Some(t) = &test_set {
            self.check_test_widths(t, &train)?;
        }
        let fingerprint = self.fingerprint(&train, &held_out)?;
        let names = |b| train.names(b).to_vec();
        let columns = Columns {
            state: names(Block::State),
            action: names(Block::Action),
            target: names(Block::Target),
        };
        let varmap = VarMap::new();
        let model = self.build_model(&train, &varmap, &dev)?;
        let mut learning =
            ModelLearning::from_varmap(self.problem().clone(), model, &varmap, train)?
                .batch_size(s.solver.batch_size)
                .seed(s.solver.seed)
                .device(&dev)
                .collective(collective);
        if s.solver.validation.is_some() {
            learning = learning.validation(held_out.clone());
        }
        let mut learning = learning.build()?;
        let mut solver = self.solver().build()?;

        let path = out.join("checkpoint.safetensors");
        let resumed = resume.is_some() && path.exists();
        let (mut stored_validation, mut ended) = (None, None);
        if let Some(allowed) = resume.filter(|_| resumed) {
            let expected = allowed
                .iter()
                .fold(fingerprint.clone(), |fp, s| fp.without(s.key()));
            checkpoint::resume(&path, &varmap, &mut solver, &mut learning, &expected)?;
            stored_validation = checkpoint::stored_validation(&path, &expected)?;
            ended = checkpoint::stored_end(&path, &expected)?;
        }
        let mut notes = Vec::new();
        if !resumed {
            // As `check` warns: a start orders of magnitude above ε is a matter of scale.
            let first = match learning.data() {
                crate::data::Source::Memory(d) => {
                    d.subset(&(0..d.len().min(64)).collect::<Vec<_>>())?
                }
                crate::data::Source::InPlace(f) => f.head(64)?,
            };
            for far in self.far_above_epsilon(&first)? {
                notes.push(format!("on the first {} training rows, {far}", first.len()));
            }
        }
        let mut history = History::default();
        // The log is rewritten with every checkpoint (and before it), so a resumed run
        // finds every row up to its checkpoint.
        let mut metrics =
            CsvLog::new(out.join("metrics.csv")).every(checkpoint_every.unwrap_or(1000));
        if resumed && s.outputs.metrics {
            // The steps before the checkpoint, from the log: the plot and the diagnosis of
            // the resumed run cover the whole run, as an uninterrupted one's do.
            metrics = metrics.resume_from(solver.steps())?;
            history.records = metrics.records().to_vec();
        }
        let earlier = history.records.clone();
        // Before the first step: a term no training row can measure, or (with validation)
        // no held-out row, could never count as met.
        self.refuse_empty_regions(learning.data(), "training ", Self::EMPTY_REGION)?;
        if s.solver.validation.is_some() {
            self.refuse_empty_regions(
                &held_out,
                "held-out ",
                "validation could never find every constraint met there (no best model, \
                 and early stopping on nothing); widen the region, hold out more rows or \
                 drop [solver.validation]",
            )?;
        }
        let best = out.join("best.safetensors");
        if !resumed && leads && best.exists() {
            // A fresh run: an earlier run's best model would pass for this one's.
            std::fs::remove_file(&best).map_err(|e| Error::io(&best, e))?;
        }
        // Each constraint's margin: fixed ones from the start, "auto" ones (None) from
        // each validation scoring on.
        let margins: Vec<Option<f64>> = s
            .problem
            .constraints
            .iter()
            .map(|c| match c.margin {
                None => Some(0.0),
                Some(crate::spec::schema::Margin::Fixed(m)) => Some(m),
                Some(crate::spec::schema::Margin::Auto(_)) => None,
            })
            .collect();
        if margins.iter().any(|m| m != &Some(0.0)) {
            let fixed: Vec<f64> = margins.iter().map(|m| m.unwrap_or(0.0)).collect();
            learning.set_margins(&fixed)?;
        }
        let validation = match &s.solver.validation {
            Some(v) => {
                let mut plan = Validation::every(v.every);
                if let Some(p) = v.patience {
                    plan = plan.patience(p);
                }
                if v.keep_best {
                    plan = plan.keep_best(&best, &varmap);
                }
                if margins.iter().any(Option::is_none) {
                    plan = plan.margins(crate::solver::Margins {
                        level: s.problem.confidence,
                        per_constraint: margins.clone(),
                    });
                }
                match stored_validation {
                    Some(state) => plan = plan.resume(state),
                    None if resumed => notes.push(format!(
                        "the checkpoint's run did not validate; validation starts at step {}",
                        solver.steps()
                    )),
                    None => {}
                }
                Some(plan)
            }
            None => None,
        };

        let start = solver.steps();
        let mut trainer = Trainer::new(&mut learning, &mut solver)
            .earlier(earlier)
            .fingerprint(fingerprint)
            .feasibility(s.solver.feasibility)
            .duality_gap(s.solver.gap_steps)
            .resumed_end(ended)
            .observe(&mut history);
        for o in observers.iter_mut() {
            trainer = trainer.observe(&mut **o);
        }
        if s.outputs.metrics && leads {
            trainer = trainer.observe(&mut metrics);
        }
        if let Some(plan) = validation {
            trainer = trainer.validate(plan);
        }
        if s.outputs.checkpoint {
            trainer =
                trainer.checkpoint_every(checkpoint_every.unwrap_or(u64::MAX), &path, &varmap);
        }
        trainer = match (s.solver.steps, s.solver.epochs) {
            (Some(n), _) => trainer.max_steps(n),
            (None, Some(e)) => trainer.max_epochs(e),
            (None, None) => trainer.max_steps(1),
        };
        if let Some(flag) = stop {
            trainer = trainer.stop_when(flag);
        }
        let report = trainer.run()?;
        let trained_to = learning.tolerances();
        for ((c, target), auto) in self
            .problem()
            .constraints()
            .iter()
            .zip(&trained_to)
            .zip(&margins)
        {
            if *target != c.epsilon {
                notes.push(format!(
                    "`{}` was trained against ε − margin = {} (ε = {}, margin {}{}); the \
                     report judges ε",
                    c.name,
                    crate::problem::sig(*target),
                    crate::problem::sig(c.epsilon),
                    crate::problem::sig(c.epsilon - target),
                    if auto.is_none() {
                        ": the held-out bound's half-width at the last scoring"
                    } else {
                        ""
                    }
                ));
            }
        }
        if let Some(e) = ended.filter(|_| report.steps == start) {
            notes.push(format!(
                "the checkpoint's run had ended ({:?} at step {start}, under a limit of {} \
                 steps): nothing was trained; raise the step limit to extend it",
                e.reason, e.limit
            ));
        }

        let score = |rows: Option<&dyn Rows>| {
            rows.filter(|_| leads)
                .map(|r| self.evaluate_new_rows(learning.model(), r, &dev))
                .transpose()
        };
        let held = score(Some(&held_out as &dyn Rows).filter(|r| !r.is_empty()))?;
        let test = score(test_set.as_ref().map(|t| t as &dyn Rows))?;
        let kept = match report.validation.as_ref() {
            Some(v) if leads => match (&v.kept, &v.best) {
                (Some(file), Some(best)) => {
                    let test = test_set.as_ref().map(|t| t as &dyn Rows);
                    Some(self.score_kept(file, best.step, &held_out, test, &dev)?)
                }
                _ => {
                    if s.solver.validation.as_ref().is_some_and(|v| v.keep_best) {
                        notes.push(
                            "no held-out scoring met every constraint: no best model was \
                             written, and the scores are the last model's"
                                .into(),
                        );
                    }
                    None
                }
            },
            _ => None,
        };
        let mut record = RunRecord {
            spec: self.file().to_path_buf(),
            out,
            report,
            held_out: held,
            test,
            kept,
            episodes,
            columns,
            resumed,
            written: folder.is_some(),
            checkpoint: s.outputs.checkpoint.then_some(path),
            notes,
            history,
            model: learning.into_model(),
            varmap,
        };
        if let Some(folder) = &folder {
            record.write(folder, s.outputs.plot)?;
        }
        Ok(record)
    }
}

impl Experiment {
    /// The model `validation` kept (`file`, from `step`) scored on the held-out and test
    /// rows, as the last one is.
    fn score_kept(
        &self,
        file: &std::path::Path,
        step: u64,
        held_out: &dyn Rows,
        test: Option<&dyn Rows>,
        dev: &candle_core::Device,
    ) -> Result<Kept> {
        let varmap = VarMap::new();
        let model = self.build_model(held_out, &varmap, dev)?;
        checkpoint::load_weights(file, &varmap, &self.model_fingerprint(held_out)?)?;
        Ok(Kept {
            file: file.to_path_buf(),
            step,
            held_out: self.evaluate_new_rows(&model, held_out, dev)?,
            test: test
                .map(|t| self.evaluate_new_rows(&model, t, dev))
                .transpose()?,
        })
    }
}
