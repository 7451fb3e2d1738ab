//! Episode logs to transitions: labels, horizons, boundaries and done flags never
//! crossed, whole episodes held out, and located errors.

#![allow(clippy::unwrap_used)]

use suffice::data::episodes::{EpisodeColumns, Label, Transitions};
use suffice::prelude::*;

fn cols(order: bool, done: bool) -> EpisodeColumns {
    EpisodeColumns {
        state: vec!["x".into(), "v".into()],
        action: vec!["u".into()],
        episode: "episode_index".into(),
        order: order.then(|| "frame_index".into()),
        done: done.then(|| "next.done".into()),
    }
}

fn write(name: &str, text: &str) -> std::path::PathBuf {
    let p = std::env::temp_dir().join(format!(
        "suffice-episodes-{}-{name}.csv",
        std::process::id()
    ));
    std::fs::write(&p, text).unwrap();
    p
}

/// Two episodes, the second's rows shuffled in the file, one done flag in the first.
const LOG: &str = "\
episode_index,frame_index,x,v,u,next.done
0,0,0.0,1.0,0.5,0
0,1,1.0,2.0,0.6,0
0,2,3.0,3.0,0.7,1
0,3,6.0,4.0,0.8,0
7,1,10.0,0.5,0.1,0
7,0,9.0,0.0,0.2,0
7,2,12.0,1.0,0.3,0
";

#[test]
fn labels_follow_the_frames_and_never_cross_an_end_or_a_done() {
    let p = write("log", LOG);
    let t = Transitions::from_csv(&p, &cols(true, true), Label::Delta, 1).unwrap();
    let s = t.summary;
    // Episode 0: 0→1, 1→2 formed; 2 is done (its next row is not its successor); 3 is the end.
    // Episode 7 (frames 0, 1, 2): 0→1, 1→2; 2 is the end.
    assert_eq!(
        (
            s.episodes,
            s.rows,
            s.transitions,
            s.at_episode_end,
            s.across_done
        ),
        (2, 7, 4, 2, 1)
    );
    let f = t.data.table(Block::Target);
    let rows: Vec<&[f32]> = (0..4).map(|i| f.row(i)).collect();
    assert_eq!(
        rows,
        [&[1.0, 1.0][..], &[2.0, 1.0], &[1.0, 0.5], &[2.0, 0.5]]
    );
    // Frame order, not file order: episode 7's first transition starts at frame 0 (x = 9).
    assert_eq!(t.data.table(Block::State).row(2), [9.0, 0.0]);
    assert_eq!(t.data.table(Block::Action).row(2), [0.2]);
    assert_eq!(f.names(), ["d_x", "d_v"]);
    assert_eq!(t.episode_of, [0, 0, 1, 1]);
    assert!(
        t.summary
            .to_string()
            .contains("2 episodes, 7 rows → 4 transitions")
    );

    // Next state, two steps ahead: the actions of both steps side by side.
    let t = Transitions::from_csv(&p, &cols(true, false), Label::NextState, 2).unwrap();
    assert_eq!(t.summary.transitions, 3); // 0→2, 1→3 in episode 0; 0→2 in episode 7
    assert_eq!(t.data.table(Block::Target).row(0), [3.0, 3.0]);
    assert_eq!(t.data.table(Block::Action).row(0), [0.5, 0.6]);
    assert_eq!(t.data.table(Block::Action).names(), ["u@0", "u@1"]);
    // With the done flag, nothing two steps on crosses it: only episode 7's remains.
    let t = Transitions::from_csv(&p, &cols(true, true), Label::NextState, 2).unwrap();
    assert_eq!(t.summary.transitions, 2);
    std::fs::remove_file(p).unwrap();
}

#[test]
fn whole_episodes_are_held_out() {
    let mut text = String::from("episode_index,x,v,u\n");
    for e in 0..20 {
        for k in 0..5 {
            text += &format!("{e},{},{},{}\n", k as f32, e as f32, 0.1 * k as f32);
        }
    }
    let p = write("many", &text);
    let t = Transitions::from_csv(&p, &cols(false, false), Label::Delta, 1).unwrap();
    assert_eq!(t.summary.transitions, 80);
    let (train, held) = t.split_by_episode(0.25, 3).unwrap();
    assert_eq!((train.len(), held.len()), (60, 20));
    // The state's v is the episode id: no id on both sides.
    let ids = |d: &Dataset| -> std::collections::BTreeSet<i32> {
        (0..d.len())
            .map(|i| d.table(Block::State).row(i)[1] as i32)
            .collect()
    };
    assert!(ids(&train).is_disjoint(&ids(&held)));
    assert_eq!(ids(&held).len(), 5);
    std::fs::remove_file(p).unwrap();
}

#[test]
fn malformed_logs_get_located_errors() {
    let bad = |name: &str, text: &str, c: EpisodeColumns| {
        let p = write(name, text);
        let e = Transitions::from_csv(&p, &c, Label::Delta, 1)
            .unwrap_err()
            .to_string();
        std::fs::remove_file(p).unwrap();
        e
    };
    let e = bad(
        "frac",
        "episode_index,x,v,u\n0.5,1,2,3\n",
        cols(false, false),
    );
    assert!(
        e.contains("row 2") && e.contains("`episode_index`") && e.contains("whole number"),
        "{e}"
    );
    let e = bad(
        "twice",
        "episode_index,frame_index,x,v,u\n0,0,1,2,3\n0,0,1,2,3\n",
        cols(true, false),
    );
    assert!(
        e.contains("row 3") && e.contains("appears twice") && e.contains("row 2"),
        "{e}"
    );
    // Frames 0, 1, 3, 4: frames 1 and 3 are no step of the log.
    let e = bad(
        "gap",
        "episode_index,frame_index,x,v,u\n7,0,1,2,3\n7,1,1,2,3\n7,3,1,2,3\n7,4,1,2,3\n",
        cols(true, false),
    );
    assert!(
        e.contains("row 4")
            && e.contains("`frame_index`")
            && e.contains("episode 7: frame 3 follows frame 1 (row 3)"),
        "{e}"
    );
    let e = bad(
        "flag",
        "episode_index,x,v,u,next.done\n0,1,2,3,0.5\n0,1,2,3,0\n",
        cols(false, true),
    );
    assert!(e.contains("`next.done`") && e.contains("0 or 1"), "{e}");
    let e = bad("missing", "episode,x,v,u\n0,1,2,3\n", cols(false, false));
    assert!(e.contains("episode_index"), "{e}");
    let p = write("h0", LOG);
    let e = Transitions::from_csv(&p, &cols(true, true), Label::Delta, 0).unwrap_err();
    assert!(e.to_string().contains("horizon"), "{e}");
    // A horizon past the log's end is refused before one column per step is named
    // (10¹² steps had asked for as many names).
    let e = Transitions::from_csv(&p, &cols(true, true), Label::Delta, 1_000_000_000_000)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("horizon") && e.contains("no row has a label that far on"),
        "{e}"
    );
    std::fs::remove_file(p).unwrap();
}

/// A double integrator logged over 12 episodes of 30 steps, with a done flag at the end.
fn log_text() -> String {
    let mut rng = Rng::seed_from(5);
    let mut t = String::from("episode_index,frame_index,x,v,u,next.done\n");
    for e in 0..12 {
        let (mut x, mut v) = (rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0));
        for k in 0..30 {
            let u = rng.uniform(-1.0, 1.0);
            t += &format!("{e},{k},{x},{v},{u},{}\n", u8::from(k == 29));
            x += 0.05 * v;
            v += 0.05 * u;
        }
    }
    t
}

/// A spec of `log.csv` (beside it) with `extra` lines in its `[data]` table.
fn log_spec(name: &str, extra: &str) -> String {
    format!(
        r#"name = "{name}"
[data]
kind = "episodes"
path = "log.csv"
state = ["x", "v"]
action = ["u"]
episode = "episode_index"
order = "frame_index"
done = "next.done"
{extra}
[model]
hidden = [16]
[problem.objective]
function = {{ kind = "squared_error" }}
[solver]
primal = {{ kind = "adam", lr = 1e-2 }}
batch_size = 32
steps = 30
"#
    )
}

#[test]
fn an_episode_spec_checks_trains_and_reports_what_it_built() {
    let dir = std::env::temp_dir().join(format!("suffice-episodes-spec-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("log.csv"), log_text()).unwrap();
    let spec = log_spec("episodes", "held_out = 0.25");
    let path = dir.join("spec.toml");
    std::fs::write(&path, &spec).unwrap();
    let exp = suffice::spec::Experiment::load(&path, &suffice::spec::Registry::default()).unwrap();
    let pre = exp.preflight().unwrap();
    let e = pre.episodes.unwrap();
    // 29 transitions per episode: the last row of each is both its end and a done.
    assert_eq!((e.episodes, e.rows, e.transitions), (12, 360, 348));
    assert!(
        pre.to_string()
            .contains("12 episodes, 360 rows → 348 transitions"),
        "{pre}"
    );
    let (train, held) = exp.load_data().unwrap();
    assert_eq!((train.len(), held.len()), (9 * 29, 3 * 29));
    let out = dir.join("out");
    let report = crate::common::cli::train_in_process(&path, &out);
    assert!(
        report.starts_with("data: 12 episodes, 360 rows → 348 transitions"),
        "{report}"
    );
    // A horizon of 0 is refused at its key.
    let e = suffice::spec::Experiment::parse(
        &spec.replace("held_out = 0.25", "held_out = 0.25\nhorizon = 0"),
        &path,
        &suffice::spec::Registry::default(),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("`data.horizon`"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// `Δx = 0.05 v`, `Δv = 0.05 u`: the step `log_text` integrates, as an analytic base.
struct Euler;

impl candle_core::Module for Euler {
    fn forward(&self, xs: &candle_core::Tensor) -> candle_core::Result<candle_core::Tensor> {
        xs.narrow(1, 1, 2)?.affine(0.05, 0.0)
    }
}

#[test]
fn a_residual_label_against_a_registered_base() {
    let dir = std::env::temp_dir().join(format!("suffice-episodes-res-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("log.csv"), log_text()).unwrap();
    let spec = log_spec("residual_labels", "residual = \"euler\"");
    let path = dir.join("spec.toml");
    std::fs::write(&path, &spec).unwrap();
    let mut registry = suffice::spec::Registry::default();
    registry.register_base("euler", Euler);
    let exp = suffice::spec::Experiment::load(&path, &registry).unwrap();
    let (train, _) = exp.load_data().unwrap();
    // The log is that very step: what is left of each delta is rounding.
    let t = train.table(Block::Target);
    assert_eq!(t.names(), ["r_d_x", "r_d_v"]);
    let worst = (0..train.len())
        .flat_map(|i| t.row(i).to_vec())
        .fold(0f32, |m, v| m.max(v.abs()));
    assert!(worst < 1e-5, "{worst}");
    // Against plain deltas of the same log, the residual is exactly delta − base.
    let c = cols(true, true);
    let plain = Transitions::from_csv(dir.join("log.csv"), &c, Label::Delta, 1).unwrap();
    let r = plain.clone().residual_against(&Euler, "euler").unwrap();
    let (d, rr) = (plain.data.table(Block::Target), r.data.table(Block::Target));
    let input = plain.data.table(Block::State);
    let actions = plain.data.table(Block::Action);
    for i in [0, 17, 200] {
        let (v, u) = (input.row(i)[1], actions.row(i)[0]);
        assert_eq!(rr.row(i), [d.row(i)[0] - 0.05 * v, d.row(i)[1] - 0.05 * u]);
    }
    // An unknown base is refused at its key, naming the ones there are.
    let e = suffice::spec::Experiment::load(&path, &suffice::spec::Registry::default())
        .and_then(|x| x.load_data())
        .unwrap_err()
        .to_string();
    assert!(e.contains("data.residual") && e.contains("euler"), "{e}");
    // A base of the wrong width is a shape error naming it.
    struct Wide;
    impl candle_core::Module for Wide {
        fn forward(&self, xs: &candle_core::Tensor) -> candle_core::Result<candle_core::Tensor> {
            Ok(xs.clone())
        }
    }
    let e = plain
        .residual_against(&Wide, "wide")
        .unwrap_err()
        .to_string();
    assert!(e.contains("`wide`") && e.contains("[348, 3]"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_label_from_a_registered_function() {
    let dir = std::env::temp_dir().join(format!("suffice-episodes-fn-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join("log.csv"), log_text()).unwrap();
    let spec = log_spec("label_function", "label_function = \"speed\"");
    let path = dir.join("spec.toml");
    std::fs::write(&path, &spec).unwrap();
    // The change of speed and the speed next, from (s_t, a_t, s_{t+1}).
    let mut registry = suffice::spec::Registry::default();
    registry.register_label("speed", &["d_v", "v_next"], |s, _, next| {
        vec![next[1] - s[1], next[1]]
    });
    let exp = suffice::spec::Experiment::load(&path, &registry).unwrap();
    let (data, _) = exp.load_data().unwrap();
    let next =
        Transitions::from_csv(dir.join("log.csv"), &cols(true, true), Label::NextState, 1).unwrap();
    let (t, n, s) = (
        data.table(Block::Target),
        next.data.table(Block::Target),
        next.data.table(Block::State),
    );
    assert_eq!(t.names(), ["d_v", "v_next"]);
    assert_eq!(data.len(), next.data.len());
    for i in [0, 9, 300] {
        assert_eq!(t.row(i), [n.row(i)[1] - s.row(i)[1], n.row(i)[1]]);
    }
    // Not registered, or given with `label` too: refused at the key when loading.
    let load = |text: &str, r: &suffice::spec::Registry| {
        suffice::spec::Experiment::parse(text, &path, r)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default()
    };
    let e = load(&spec, &suffice::spec::Registry::default());
    assert!(
        e.contains("`data.label_function`") && e.contains("speed"),
        "{e}"
    );
    let e = load(
        &spec.replace(
            "label_function = \"speed\"",
            "label = \"delta\"\nlabel_function = \"speed\"",
        ),
        &registry,
    );
    assert!(e.contains("either `label` or `label_function`"), "{e}");
    // A function that gives the wrong number of values: the transition and the function.
    let bad =
        suffice::data::episodes::LabelFn::new(vec!["a".into(), "b".into()], |_, _, _| vec![1.0]);
    let e = next.relabel(&bad, "short").unwrap_err().to_string();
    assert!(
        e.contains("row 0") && e.contains("`short`") && e.contains("gave 1 values"),
        "{e}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
