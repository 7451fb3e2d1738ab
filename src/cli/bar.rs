//! The progress bar of `suffice train`, as an observer of the run.

use crate::prelude::*;
use crate::solver::RunInfo;
use indicatif::{ProgressBar, ProgressStyle};

/// A progress bar as an observer.
pub(super) struct Bar(Option<ProgressBar>);

impl Observer for Bar {
    fn start(&mut self, info: &RunInfo) -> Result<()> {
        if let Some(b) = &self.0 {
            b.set_length(info.max_steps);
        }
        Ok(())
    }
    fn observe(&mut self, r: &StepRecord) -> Result<()> {
        if let Some(b) = &self.0 {
            b.set_position(r.step);
            if r.step.is_multiple_of(50) {
                b.set_message(format!("objective {:.4e} λ {:.3?}", r.objective, r.lambda));
            }
        }
        Ok(())
    }
    fn finish(&mut self, _: &Report) -> Result<()> {
        if let Some(b) = &self.0 {
            b.finish_and_clear();
        }
        Ok(())
    }
}

/// The progress bar of a run, unless `hidden` (quiet or JSON output).
pub(super) fn progress_bar(hidden: bool) -> Bar {
    Bar((!hidden).then(|| {
        let b = ProgressBar::new(0);
        b.set_style(
            ProgressStyle::with_template(
                "{bar:40} {pos}/{len} steps  {elapsed_precise} eta {eta}  {msg}",
            )
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
        );
        b
    }))
}
