//! The table of `docs/margin.md`, recomputed from the per-seed records it rests on
//! (`docs/bench/margin/{none,auto}.csv`, each arm's `sweep.csv`).

#![allow(clippy::unwrap_used)]

use crate::common::stats::{holm, mcnemar, mean_sd, paired_t};

/// Per seed: (test constraint value, met on test, met with confidence, test objective).
fn arm(name: &str) -> Vec<(u64, f64, bool, bool, f64)> {
    let text = std::fs::read_to_string(format!("docs/bench/margin/{name}.csv")).unwrap();
    let rows: Vec<Vec<String>> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_owned).collect())
        .collect();
    let mut seeds: Vec<u64> = rows.iter().map(|r| r[0].parse().unwrap()).collect();
    seeds.dedup();
    seeds
        .into_iter()
        .map(|s| {
            let find = |part: &str, term: &str| {
                rows.iter()
                    .find(|r| r[0] == s.to_string() && r[1] == part && r[2] == term)
                    .unwrap()
                    .clone()
            };
            let c = find("test", "small_label_error");
            let o = find("test", "objective");
            (
                s,
                c[3].parse().unwrap(),
                c[5] == "met",
                c[6] == "met_with_confidence",
                o[3].parse().unwrap(),
            )
        })
        .collect()
}

#[test]
fn the_docs_table_is_what_the_per_seed_records_give() {
    let (none, auto) = (arm("none"), arm("auto"));
    assert_eq!(none.len(), 20);
    assert_eq!(
        none.iter().map(|r| r.0).collect::<Vec<_>>(),
        auto.iter().map(|r| r.0).collect::<Vec<_>>()
    );
    let sig = suffice::problem::sig;
    let mut block = String::from(
        "| arm | met on test | met with confidence on test | test value, mean ± sd | test objective, mean ± sd |\n|---|---|---|---|---|\n",
    );
    for (name, a) in [("none", &none), ("auto", &auto)] {
        let met = a.iter().filter(|r| r.2).count();
        let sure = a.iter().filter(|r| r.3).count();
        let (vm, vs) = mean_sd(&a.iter().map(|r| r.1).collect::<Vec<_>>());
        let (om, os) = mean_sd(&a.iter().map(|r| r.4).collect::<Vec<_>>());
        block.push_str(&format!(
            "| {name} | {met}/20 | {sure}/20 | {} ± {} | {} ± {} |\n",
            sig(vm),
            sig(vs),
            sig(om),
            sig(os)
        ));
    }
    let b = none.iter().zip(&auto).filter(|(n, a)| n.2 && !a.2).count() as u64;
    let c = none.iter().zip(&auto).filter(|(n, a)| !n.2 && a.2).count() as u64;
    let p1 = mcnemar(b, c);
    let d: Vec<f64> = none.iter().zip(&auto).map(|(n, a)| a.4 - n.4).collect();
    let (dm, ds, t, p2) = paired_t(&d);
    let adjusted = holm(&[p1, p2]);
    let (h1, h2) = (adjusted[0], adjusted[1]);
    block.push_str(&format!(
        "\n- met on test, exact McNemar: {b} seeds met only without the margin, {c} only with it; p = {:.4}, Holm {:.4}\n",
        p1, h1
    ));
    block.push_str(&format!(
        "- test objective, auto − none: {} ± {} over seeds, paired t = {:.3} (19 df), p = {:.4}, Holm {:.4}\n",
        sig(dm),
        sig(ds),
        t,
        p2,
        h2
    ));
    let doc = std::fs::read_to_string("docs/margin.md").unwrap();
    assert!(doc.contains(&block), "docs/margin.md lacks:\n{block}");
}

/// Per seed: whether the model of `part` met on the test rows (a seed without one: not).
fn met(name: &str, part: &str) -> Vec<bool> {
    let text = std::fs::read_to_string(format!("docs/bench/margin/{name}.csv")).unwrap();
    (0..20)
        .map(|s| {
            text.lines().any(|l| {
                let r: Vec<&str> = l.split(',').collect();
                r[0] == s.to_string()
                    && r[1] == part
                    && r[2] == "small_label_error"
                    && r[5] == "met"
            })
        })
        .collect()
}

#[test]
fn the_kept_model_analysis_is_what_its_records_give() {
    // The rerun is the same run: its last-model rows are Analysis 1's, line for line.
    for arm in ["none", "auto"] {
        let first = std::fs::read_to_string(format!("docs/bench/margin/{arm}.csv")).unwrap();
        let again = std::fs::read_to_string(format!("docs/bench/margin/{arm}2.csv")).unwrap();
        let last = |t: &str| -> Vec<String> {
            t.lines()
                .filter(|l| !l.contains(",kept_"))
                .map(str::to_owned)
                .collect()
        };
        assert_eq!(last(&first), last(&again), "{arm}");
    }
    let pairs = [
        (
            "kept vs last, no margin",
            met("none2", "kept_test"),
            met("none2", "test"),
        ),
        (
            "kept vs last, auto margin",
            met("auto2", "kept_test"),
            met("auto2", "test"),
        ),
        (
            "kept: auto vs no margin",
            met("auto2", "kept_test"),
            met("none2", "kept_test"),
        ),
    ];
    let p: Vec<f64> = pairs
        .iter()
        .map(|(_, a, b)| {
            let only_a = a.iter().zip(b).filter(|(x, y)| **x && !**y).count() as u64;
            let only_b = a.iter().zip(b).filter(|(x, y)| !**x && **y).count() as u64;
            mcnemar(only_a, only_b)
        })
        .collect();
    let holm = holm(&p);
    let mut block = String::new();
    for (k, (name, a, b)) in pairs.iter().enumerate() {
        let (na, nb) = (
            a.iter().filter(|x| **x).count(),
            b.iter().filter(|x| **x).count(),
        );
        block.push_str(&format!(
            "- {name}: met on test {na}/20 against {nb}/20; exact McNemar p = {:.4}, Holm {:.4}\n",
            p[k], holm[k]
        ));
    }
    let doc = std::fs::read_to_string("docs/margin.md").unwrap();
    assert!(doc.contains(&block), "docs/margin.md lacks:\n{block}");
}
