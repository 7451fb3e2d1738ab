//! `suffice eval`: a checkpoint scored on the spec's test, held-out or training rows.

use super::{Cli, json, say};
use crate::data::{Rows, Source};
use crate::prelude::*;
use crate::spec::Experiment;
use candle_nn::VarMap;
use std::path::Path;
use std::process::ExitCode;

pub(crate) fn eval(
    cli: &Cli,
    spec: &Path,
    exp: &Experiment,
    checkpoint: &Path,
) -> Result<ExitCode> {
    let dev = exp.device()?;
    // The spec's test file when it has one, else the held-out part, else all the data.
    let (data, split, part) = match exp.load_test()? {
        Some(test) => (Source::Memory(test), None, "test"),
        None => {
            // An in-place episode log's transitions are in the checkpoint's folder.
            let folder = checkpoint.parent().unwrap_or(Path::new("."));
            let (train_set, held_out) = exp.load_source(folder)?;
            let split = exp.split_fingerprint(Default::default(), &train_set, &held_out);
            match held_out.is_empty() {
                true => (train_set, Some(split), "training"),
                false => (held_out, Some(split), "held-out"),
            }
        }
    };
    let varmap = VarMap::new();
    let model = exp.build_model(&data, &varmap, &dev)?;
    let stored = crate::solver::checkpoint::load_weights(
        checkpoint,
        &varmap,
        &exp.model_fingerprint(&data)?,
    )?;
    let part = rows_part(checkpoint, &stored, split, part)?;
    // Rows the run did not train on get each constraint's bound on new rows.
    let scored = match part {
        "training" => exp.evaluate(&model, &data, &dev),
        _ => exp.evaluate_new_rows(&model, &data, &dev),
    };
    let scores = scored.map_err(|e| Error::Checkpoint {
        path: checkpoint.to_path_buf(),
        reason: e.to_string(),
    })?;
    let met = scores.all_met();
    let doc = serde_json::json!({
        "spec": spec,
        "checkpoint": checkpoint,
        "data": part,
        "rows": data.len(),
        "all_met": met,
        "all_met_with_confidence": scores.all_met_with_confidence(),
        "unmeasured": scores.unmeasured(),
        "terms": scores.terms,
    });
    if cli.json {
        json(&doc)?;
    } else if !cli.quiet {
        say!("{} {part} rows of {}", data.len(), data.origin())?;
        super::stdout(format_args!("{scores}"))?;
        for name in scores.unmeasured() {
            say!("`{name}`: no row lies in its region, so it is not counted as met")?;
        }
    }
    // 0: every constraint met; 3: one is not, or is not measured (as `train`); 2: an error.
    Ok(if met {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(3)
    })
}

/// What the evaluated rows are to the checkpoint's run: `part` as the spec says, checked
/// against the split the checkpoint records. Held-out rows that the run did not hold out
/// are an error; training rows that are not the run's are called so.
fn rows_part(
    checkpoint: &Path,
    stored: &crate::solver::checkpoint::Fingerprint,
    split: Option<crate::solver::checkpoint::Fingerprint>,
    part: &'static str,
) -> Result<&'static str> {
    let Some(split) = split else {
        return Ok(part);
    };
    let diff = split.differences(stored);
    match (diff.is_empty(), part) {
        (true, _) => Ok(part),
        (false, "held-out") => Err(Error::Checkpoint {
            path: checkpoint.to_path_buf(),
            reason: format!(
                "this spec's held-out rows are not the ones its run held out: {}",
                diff.join("; ")
            ),
        }),
        (false, _) => Ok("other (not the run's training data)"),
    }
}
