//! The progress bar of `suffice train`, as an observer of the run.

use crate::prelude::*;
use crate::solver::RunInfo;
use indicatif::{ProgressBar, ProgressStyle};

/// A progress bar as an observer: a fresh bar for each run it observes (a sweep's runs
/// one after another).
pub(super) struct Bar {
    shown: bool,
    bar: Option<ProgressBar>,
}

impl Observer for Bar {
    fn start(&mut self, info: &RunInfo) -> Result<()> {
        self.bar = self.shown.then(|| {
            let b = ProgressBar::new(info.max_steps);
            b.set_style(
                ProgressStyle::with_template(
                    "{bar:40} {pos}/{len} steps  {elapsed_precise} eta {eta}  {msg}",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
            );
            b
        });
        Ok(())
    }
    fn observe(&mut self, r: &StepRecord) -> Result<()> {
        if let Some(b) = &self.bar {
            b.set_position(r.step);
            if r.step.is_multiple_of(50) {
                b.set_message(format!("objective {:.4e} λ {:.3?}", r.objective, r.lambda));
            }
        }
        Ok(())
    }
    fn finish(&mut self, _: &Report) -> Result<()> {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
        Ok(())
    }
}

/// The progress bar of a run, unless `hidden` (quiet or JSON output).
pub(super) fn progress_bar(hidden: bool) -> Bar {
    Bar {
        shown: !hidden,
        bar: None,
    }
}
