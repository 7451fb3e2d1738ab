//! The results of `docs/cartpole.md`, recomputed from the per-seed records they rest on
//! (`docs/bench/cartpole/{standardised,raw}.csv`, each arm's `sweep.csv`).

#![allow(clippy::unwrap_used)]

use crate::common::stats::{clopper_pearson_lower, holm, mcnemar, mean_sd, paired_t};

const SEEDS: u64 = 20;

/// One seed's record of a part (`test`, `kept_test`, …) and term: (value, verdict,
/// confidence); `None` where the seed has no such row (no kept model).
type Row = Option<(f64, String, String)>;

/// A seed's rows: last model's test constraint and objective, then the kept model's.
type Seed = (Row, Row, Row, Row);

fn arm(name: &str) -> Vec<Seed> {
    let text = std::fs::read_to_string(format!("docs/bench/cartpole/{name}.csv")).unwrap();
    let rows: Vec<Vec<&str>> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    let find = |seed: u64, part: &str, term: &str| -> Row {
        rows.iter()
            .find(|r| r[0] == seed.to_string() && r[1] == part && r[2] == term)
            .map(|r| (r[3].parse().unwrap(), r[5].to_string(), r[6].to_string()))
    };
    // The seeds the sweep ran, in order (0–19, or a later twenty), paired by position.
    let mut seeds: Vec<u64> = rows.iter().map(|r| r[0].parse().unwrap()).collect();
    seeds.dedup();
    assert_eq!(seeds.len() as u64, SEEDS, "{name}: {seeds:?}");
    seeds
        .into_iter()
        .map(|s| {
            (
                find(s, "test", "near_goal"),
                find(s, "test", "objective"),
                find(s, "kept_test", "near_goal"),
                find(s, "kept_test", "objective"),
            )
        })
        .collect()
}

fn met(r: &Row) -> bool {
    r.as_ref().is_some_and(|(_, v, _)| v == "met")
}

fn sure(r: &Row) -> bool {
    r.as_ref()
        .is_some_and(|(_, _, c)| c == "met_with_confidence")
}

fn spread(rows: &[&Row]) -> String {
    let v: Vec<f64> = rows
        .iter()
        .filter_map(|r| r.as_ref().map(|x| x.0))
        .collect();
    match v.len() {
        0 => "—".into(),
        1 => suffice::problem::sig(v[0]),
        _ => {
            let (m, s) = mean_sd(&v);
            format!(
                "{} ± {}",
                suffice::problem::sig(m),
                suffice::problem::sig(s)
            )
        }
    }
}

#[test]
fn the_cartpole_results_are_what_the_per_seed_records_give() {
    let (std, raw) = (arm("standardised"), arm("raw"));
    let mut block = String::from(
        "| arm | kept model | kept: met on test | kept: met with confidence | kept: test value | kept: test objective | last: met on test | last: test value | last: test objective |\n|---|---|---|---|---|---|---|---|---|\n",
    );
    for (name, a) in [("standardised", &std), ("raw", &raw)] {
        let count = |f: &dyn Fn(&Seed) -> bool| a.iter().filter(|r| f(r)).count();
        let col = |k: usize| -> Vec<&Row> {
            a.iter()
                .map(|r| match k {
                    0 => &r.0,
                    1 => &r.1,
                    2 => &r.2,
                    _ => &r.3,
                })
                .collect()
        };
        block.push_str(&format!(
            "| {name} | {}/20 | {}/20 | {}/20 | {} | {} | {}/20 | {} | {} |\n",
            count(&|r| r.2.is_some()),
            count(&|r| met(&r.2)),
            count(&|r| sure(&r.2)),
            spread(&col(2)),
            spread(&col(3)),
            count(&|r| met(&r.0)),
            spread(&col(0)),
            spread(&col(1)),
        ));
    }
    block.push_str(&criterion("standardised", &std));
    block.push_str(&compare(
        ("standardised", &std),
        ("raw", &raw),
        ["Primary 1", "Primary 2"],
    ));
    let doc = std::fs::read_to_string("docs/cartpole.md").unwrap();
    assert!(doc.contains(&block), "docs/cartpole.md lacks:\n{block}");
}

/// A p-value to four places, or in two figures below 1e-4.
fn shown(p: f64) -> String {
    if p < 1e-4 {
        format!("{p:.1e}")
    } else {
        format!("{p:.4}")
    }
}

/// The criterion's line: the arm's kept models met on test, with the rate's bound.
fn criterion(name: &str, a: &[Seed]) -> String {
    let x = a.iter().filter(|r| met(&r.2)).count() as u64;
    let lower = clopper_pearson_lower(x, SEEDS, 0.95);
    format!(
        "\n- criterion (≥ 19 of 20 {name} seeds' kept models met on test): {x}/20, **{}**; one-sided 95 % Clopper–Pearson lower bound on the rate {lower:.3}\n",
        if x >= 19 { "met" } else { "not met" }
    )
}

/// Two arms' kept models, paired by seed: met on test (exact McNemar) and the test
/// objective (paired t over the seeds where both kept one), Holm over the two.
fn compare(a: (&str, &[Seed]), b: (&str, &[Seed]), labels: [&str; 2]) -> String {
    let ((na, a), (nb, b)) = (a, b);
    let only_a = a
        .iter()
        .zip(b)
        .filter(|(x, y)| met(&x.2) && !met(&y.2))
        .count() as u64;
    let only_b = a
        .iter()
        .zip(b)
        .filter(|(x, y)| !met(&x.2) && met(&y.2))
        .count() as u64;
    let p1 = mcnemar(only_a, only_b);
    let both: Vec<f64> = a
        .iter()
        .zip(b)
        .filter_map(|(x, y)| Some(x.3.as_ref()?.0 - y.3.as_ref()?.0))
        .collect();
    // An untested comparison keeps its place in the family at p = 1 (conservative).
    let (p2, line2) = if both.len() >= 3 {
        let (dm, ds, t, p) = paired_t(&both);
        let df = both.len() - 1;
        (
            p,
            format!(
                "kept test objective, {na} − {nb}: {} ± {} over {} seeds, paired t = {t:.3} ({df} df), p = {}",
                suffice::problem::sig(dm),
                suffice::problem::sig(ds),
                both.len(),
                shown(p)
            ),
        )
    } else {
        (
            1.0,
            format!(
                "kept test objective, {na} − {nb}: not tested, {} seeds kept a model in both arms (fewer than 3)",
                both.len()
            ),
        )
    };
    let h = holm(&[p1, p2]);
    format!(
        "- {}, kept met on test, exact McNemar: {only_a} seeds met only {na}, {only_b} only {nb}; p = {}, Holm {}\n- {}, {line2}; Holm {}\n",
        labels[0],
        shown(p1),
        shown(h[0]),
        labels[1],
        shown(h[1])
    )
}

/// An analysis's block: arm `a`'s kept models and criterion, then `a` against `b`.
fn analysis(a: (&str, &str), b: (&str, &str), labels: [&str; 2]) -> String {
    let (ra, rb) = (arm(a.1), arm(b.1));
    let kept = ra.iter().filter(|r| r.2.is_some()).count();
    let mut block = format!(
        "{}: {kept}/20 seeds kept a model; kept test value {}, kept test objective {}\n",
        a.0,
        spread(&ra.iter().map(|r| &r.2).collect::<Vec<_>>()),
        spread(&ra.iter().map(|r| &r.3).collect::<Vec<_>>())
    );
    block.push_str(&criterion(a.0, &ra));
    block.push_str(&compare((a.0, &ra), (b.0, &rb), labels));
    block
}

#[test]
fn the_relative_dual_step_results_are_what_the_per_seed_records_give() {
    let block = analysis(
        ("relative", "relative"),
        ("gradient ascent", "standardised"),
        ["Primary A", "Primary B"],
    );
    let doc = std::fs::read_to_string("docs/cartpole.md").unwrap();
    assert!(doc.contains(&block), "docs/cartpole.md lacks:\n{block}");
}

#[test]
fn the_longer_runs_results_are_what_the_per_seed_records_give() {
    let block = analysis(
        ("relative, 120 epochs", "relative120"),
        ("gradient ascent, 120 epochs", "ascent120"),
        ["Primary A′", "Primary B′"],
    );
    let doc = std::fs::read_to_string("docs/cartpole.md").unwrap();
    assert!(doc.contains(&block), "docs/cartpole.md lacks:\n{block}");
}
