//! `--compare A B`: two runs' Table 1 episodes against each other, model by model, paired
//! on the same seeds and tasks (B − A). For runs that differ only in their controller
//! (`--controller`), where collection and training, and so the models, are the same.

use crate::table::{self, Outcomes};
use lab::ball_paddle::episodes::Episode;
use std::collections::BTreeMap;
use std::path::Path;
use suffice::{Error, Result};

/// One run's `episodes.csv`: per model (in file order), per seed, per task.
fn read(dir: &Path) -> Result<Vec<Outcomes>> {
    let path = dir.join("episodes.csv");
    let text = suffice::io::read_text(&path)?;
    let mut reader = csv::Reader::from_reader(text.as_bytes());
    let mut order: Vec<String> = Vec::new();
    let mut runs: BTreeMap<String, Vec<Vec<Episode>>> = BTreeMap::new();
    for (row, record) in reader.records().enumerate() {
        let bad = |what: &str| {
            Error::invalid(
                format!("{}, row {}", path.display(), row + 2),
                what.to_string(),
            )
        };
        let r = record.map_err(|e| bad(&e.to_string()))?;
        let (Some(model), Some(seed), Some(task), Some(failed), Some(error)) =
            (r.get(0), r.get(1), r.get(2), r.get(3), r.get(6))
        else {
            return Err(bad("needs model, seed, task, failed and landing_error"));
        };
        let seed: usize = seed.parse().map_err(|_| bad("seed is not a count"))?;
        let task: usize = task.parse().map_err(|_| bad("task is not a count"))?;
        let failed: bool = failed
            .parse()
            .map_err(|_| bad("failed is not true/false"))?;
        // Empty: a ball lost at its first hit, which never landed.
        let errors = match (error.is_empty(), failed) {
            (true, true) => Vec::new(),
            (true, false) => return Err(bad("landing_error is empty for an episode kept")),
            (false, _) => {
                let error: f64 = error
                    .parse()
                    .map_err(|_| bad("landing_error is not a number"))?;
                if !error.is_finite() {
                    return Err(bad("landing_error is not finite"));
                }
                vec![error]
            }
        };
        if !runs.contains_key(model) {
            order.push(model.to_string());
        }
        let seeds = runs.entry(model.to_string()).or_default();
        if seeds.len() <= seed {
            seeds.resize_with(seed + 1, Vec::new);
        }
        if seeds[seed].len() != task {
            return Err(bad("tasks out of order"));
        }
        // The landing error as the episode's one landing: what the paired test reads.
        seeds[seed].push(Episode {
            failed,
            errors,
            ..Episode::default()
        });
    }
    Ok(order
        .into_iter()
        .filter_map(|name| {
            runs.remove(&name)
                .map(|per_seed| Outcomes { name, per_seed })
        })
        .collect())
}

/// The comparison table of `b` against `a`, for every model both ran on the same tasks.
pub fn run(a: &Path, b: &Path) -> Result<String> {
    let (xs, ys) = (read(a)?, read(b)?);
    let mut out = format!(
        "{} against {} (each model: b − a, per task averaged over its seeds)\n\n",
        b.display(),
        a.display()
    );
    let mut rows = Vec::new();
    for (k, x) in xs.iter().enumerate() {
        let Some(y) = ys.iter().find(|y| y.name == x.name) else {
            continue;
        };
        let shape = |o: &Outcomes| o.per_seed.iter().map(Vec::len).collect::<Vec<_>>();
        if shape(x) != shape(y) {
            return Err(Error::invalid(
                format!("{}: {}", b.display(), y.name),
                "ran other seeds or tasks than the first run",
            ));
        }
        let mut c = table::compare(x, y, 0xC0 + k as u64);
        c.name.clone_from(&x.name);
        rows.push(c);
    }
    if rows.is_empty() {
        return Err(Error::invalid(
            b.display().to_string(),
            "shares no model with the first run",
        ));
    }
    out.push_str(&table::comparisons_markdown(&rows));
    Ok(out)
}
