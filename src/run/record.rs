//! What a run leaves: the report, the scores on the held-out and test rows, the trained
//! model, and the record files written from them.

use crate::data::Columns;
use crate::data::episodes::EpisodeSummary;
use crate::error::{Error, Result};
use crate::model::BoxModel;
use crate::problem::Scores;
use crate::solver::{History, Report, StopReason};
use candle_nn::VarMap;
use std::path::PathBuf;

/// The best feasible model of a validated run, scored as the last one is.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Kept {
    /// Where it is (`best.safetensors` in the run's folder).
    pub file: PathBuf,
    /// The step it was taken at.
    pub step: u64,
    /// Its scores on the held-out rows.
    pub held_out: Scores,
    /// Its scores on the test rows.
    pub test: Option<Scores>,
}

/// A finished (or interrupted) run of a spec, as [`Experiment::run`] returns it.
///
/// `report.json` is [`RunRecord::json`] and `report.txt` is [`RunRecord::text`], so what a
/// program reads here is what the folder holds.
///
/// [`Experiment::run`]: crate::spec::Experiment::run
pub struct RunRecord {
    /// The spec file the run came from.
    pub spec: PathBuf,
    /// The run's folder.
    pub out: PathBuf,
    /// The solver's report on the training rows.
    pub report: Report,
    /// The trained model scored on all the held-out rows (none when nothing is held out,
    /// or on a rank that does not write).
    pub held_out: Option<Scores>,
    /// The trained model scored on the spec's test rows (none without `data.test`).
    pub test: Option<Scores>,
    /// The model validation kept (`best.safetensors`), scored the same way; none
    /// without validation, or when no scoring met every constraint (a note says so).
    pub kept: Option<Kept>,
    /// For an episode log: what was made into transitions.
    pub episodes: Option<EpisodeSummary>,
    /// The names of the state, action and target columns the model was trained on (its
    /// input is the state then the action).
    pub columns: Columns,
    /// Whether the run continued from the folder's checkpoint.
    pub resumed: bool,
    /// Whether this process wrote the folder's outputs (rank 0 of a data-parallel run).
    pub written: bool,
    /// The checkpoint file, when the spec writes one.
    pub checkpoint: Option<PathBuf>,
    /// What a user should know about how the run went (a resumed run that starts its
    /// validation afresh, a plot this build cannot draw).
    pub notes: Vec<String>,
    /// Every step's record, the steps before a resumed checkpoint included when the
    /// spec writes the metrics log.
    pub history: History,
    /// The trained model.
    pub model: BoxModel,
    /// Its weights, by name.
    pub varmap: VarMap,
}

impl RunRecord {
    /// Whether the run was stopped by [`RunOptions::stop_when`](super::RunOptions::stop_when).
    pub fn interrupted(&self) -> bool {
        self.report.stop == StopReason::Interrupted
    }

    /// The record as `report.json` holds it: spec, folder, report, and the held-out and
    /// test scores with their verdicts.
    pub fn json(&self) -> serde_json::Value {
        let mut doc =
            serde_json::json!({ "spec": self.spec, "out": self.out, "report": self.report });
        if let Some(e) = &self.episodes {
            doc["episodes"] = serde_json::json!(e);
        }
        let scored = |scores: &Scores| {
            serde_json::json!({
                "rows": scores.rows,
                "all_met": scores.all_met(),
                "all_met_with_confidence": scores.all_met_with_confidence(),
                "unmeasured": scores.unmeasured(),
                "terms": scores.terms,
            })
        };
        for (key, scores) in [("held_out", &self.held_out), ("test", &self.test)] {
            if let Some(scores) = scores {
                doc[key] = scored(scores);
            }
        }
        if let Some(k) = &self.kept {
            let mut kept = serde_json::json!({ "file": k.file, "step": k.step });
            kept["held_out"] = scored(&k.held_out);
            if let Some(t) = &k.test {
                kept["test"] = scored(t);
            }
            doc["kept"] = kept;
        }
        doc
    }

    /// The record as `report.txt` holds it: the episodes, the report, then the held-out
    /// and test scores.
    pub fn text(&self) -> String {
        let mut text = self.report.to_string();
        if let Some(e) = &self.episodes {
            text = format!("data: {e}\n{text}");
        }
        let which = if self.kept.is_some() {
            ", the last model"
        } else {
            ""
        };
        for (title, scores) in [("held-out", &self.held_out), ("test", &self.test)] {
            if let Some(scores) = scores {
                text.push_str(&format!(
                    "\n{title} rows ({}){which}:\n{scores}",
                    scores.rows
                ));
            }
        }
        if let Some(k) = &self.kept {
            let name = k.file.file_name().unwrap_or_default().to_string_lossy();
            for (title, scores) in [("held-out", Some(&k.held_out)), ("test", k.test.as_ref())] {
                if let Some(scores) = scores {
                    text.push_str(&format!(
                        "\n{title} rows ({}), the kept model ({name}, step {}):\n{scores}",
                        scores.rows, k.step
                    ));
                }
            }
        }
        text
    }

    /// Writes `report.json`, `report.txt` and, when `plot`, `training.png` into `folder`.
    pub(super) fn write(&mut self, folder: &crate::io::RunFolder, plot: bool) -> Result<()> {
        let json = serde_json::to_string_pretty(&self.json())
            .map_err(|e| Error::invalid("report", e.to_string()))?;
        crate::io::write_atomic(&folder.join("report.json"), json.as_bytes())?;
        crate::io::write_atomic(&folder.join("report.txt"), self.text().as_bytes())?;
        if plot {
            #[cfg(feature = "plot")]
            {
                let epsilons: Vec<f64> =
                    self.report.constraints.iter().map(|c| c.epsilon).collect();
                crate::plot::training_curve(
                    &folder.join("training.png"),
                    &self.history,
                    crate::plot::Style::Panels {
                        epsilons: &epsilons,
                    },
                )?;
            }
            #[cfg(not(feature = "plot"))]
            self.notes.push(
                "training.png is not written: this build has no `plot` feature \
                 (set `outputs.plot = false` to silence this)"
                    .into(),
            );
        }
        Ok(())
    }
}

/// A record crosses threads: a binding trains with its interpreter's lock released.
const _: () = {
    const fn send<T: Send>() {}
    send::<RunRecord>();
    send::<crate::spec::Experiment>();
};

impl std::fmt::Debug for RunRecord {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunRecord")
            .field("spec", &self.spec)
            .field("out", &self.out)
            .field("report", &self.report)
            .field("held_out", &self.held_out)
            .field("test", &self.test)
            .field("kept", &self.kept)
            .field("episodes", &self.episodes)
            .field("columns", &self.columns)
            .field("resumed", &self.resumed)
            .field("written", &self.written)
            .field("checkpoint", &self.checkpoint)
            .field("notes", &self.notes)
            .finish_non_exhaustive()
    }
}
