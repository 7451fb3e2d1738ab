//! Episode logs in every format: the same episodes as CSV, as an `.npz` archive, as a
//! folder of `.npy` files and as a LeRobot data set (Parquet) give the same transitions
//! and the same trained checkpoint; a 2-D state array; located errors.

#![allow(clippy::unwrap_used)]

use candle_core::{Device, Tensor};
use suffice::data::episodes::{EpisodeColumns, Label, Transitions};
use suffice::prelude::*;

/// 12 episodes of 30 steps, written four ways into `dir`: `log.csv`, `log.npz`, the
/// folder `log_npy/` and the LeRobot data set `lerobot/`; the arrays with the CSV's column names and dtypes a NumPy user
/// would have (ids and frames `int64`, done flags `uint8`, values `float32`).
pub(crate) fn write_logs(dir: &std::path::Path) {
    let mut rng = Rng::seed_from(5);
    let mut csv = String::from("episode_index,frame_index,x,v,u,next.done\n");
    let (mut ep, mut frame, mut xs, mut vs, mut us, mut done) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    for e in 0..12i64 {
        let (mut x, mut v) = (rng.uniform(-1.0, 1.0) as f32, rng.uniform(-1.0, 1.0) as f32);
        for k in 0..30i64 {
            let u = rng.uniform(-1.0, 1.0) as f32;
            // f32 values printed in full: the CSV reads back the same numbers.
            csv += &format!("{e},{k},{x:?},{v:?},{u:?},{}\n", u8::from(k == 29));
            ep.push(e);
            frame.push(k);
            xs.push(x);
            vs.push(v);
            us.push(u);
            done.push(u8::from(k == 29));
            x += 0.05 * v;
            v += 0.05 * u;
        }
    }
    std::fs::write(dir.join("log.csv"), csv).unwrap();
    let dev = Device::Cpu;
    let n = ep.len();
    #[cfg(feature = "parquet")]
    let ep_ids = ep.clone();
    let arrays = [
        ("episode_index", Tensor::from_vec(ep, n, &dev).unwrap()),
        ("frame_index", Tensor::from_vec(frame, n, &dev).unwrap()),
        ("x", Tensor::from_vec(xs.clone(), n, &dev).unwrap()),
        ("v", Tensor::from_vec(vs.clone(), n, &dev).unwrap()),
        ("u", Tensor::from_vec(us.clone(), n, &dev).unwrap()),
        ("next.done", Tensor::from_vec(done, n, &dev).unwrap()),
    ];
    Tensor::write_npz(&arrays, dir.join("log.npz")).unwrap();
    let folder = dir.join("log_npy");
    std::fs::create_dir_all(&folder).unwrap();
    for (name, t) in &arrays {
        t.write_npy(folder.join(format!("{name}.npy"))).unwrap();
    }
    // The state as one (T, 2) array, as LeRobot's `observation.state` is stored.
    let obs: Vec<f32> = xs.iter().zip(&vs).flat_map(|(x, v)| [*x, *v]).collect();
    let mut with_obs: Vec<(&str, Tensor)> = arrays.to_vec();
    with_obs.push((
        "observation.state",
        Tensor::from_vec(obs.clone(), (n, 2), &dev).unwrap(),
    ));
    with_obs.push((
        "action",
        Tensor::from_vec(us.clone(), (n, 1), &dev).unwrap(),
    ));
    Tensor::write_npz(&with_obs, dir.join("obs.npz")).unwrap();
    #[cfg(feature = "parquet")]
    suffice::data::lerobot::write(
        &dir.join("lerobot"),
        &suffice::data::lerobot::Frames {
            state: &obs,
            state_dim: 2,
            action: &us,
            action_dim: 1,
            episode: &ep_ids,
            fps: 20,
        },
    )
    .unwrap();
}

fn cols(state: &[&str]) -> EpisodeColumns {
    with_action(state, "u")
}

fn with_action(state: &[&str], action: &str) -> EpisodeColumns {
    EpisodeColumns {
        state: state.iter().map(|s| s.to_string()).collect(),
        action: vec![action.into()],
        episode: "episode_index".into(),
        order: Some("frame_index".into()),
        done: Some("next.done".into()),
    }
}

fn temp(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("suffice-npz-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn values(d: &Dataset, b: Block) -> Vec<f32> {
    let t = d.table(b);
    (0..d.len()).flat_map(|i| t.row(i).to_vec()).collect()
}

/// The same transitions: summary, episodes, values bit for bit, and names if `names`.
fn assert_same(a: &Transitions, b: &Transitions, names: bool) {
    assert_eq!(a.summary, b.summary);
    assert_eq!(a.episode_of, b.episode_of);
    for block in [Block::State, Block::Action, Block::Target] {
        if names {
            assert_eq!(a.data.table(block).names(), b.data.table(block).names());
        }
        let (x, y) = (values(&a.data, block), values(&b.data, block));
        assert_eq!(x.len(), y.len());
        assert!(x.iter().zip(&y).all(|(a, b)| a.to_bits() == b.to_bits()));
    }
}

#[test]
fn csv_npz_npy_folder_and_lerobot_give_the_same_transitions_and_checkpoint() {
    let dir = temp("same");
    write_logs(&dir);
    let c = cols(&["x", "v"]);
    let read = |p: &str| Transitions::from_path(dir.join(p), &c, Label::Delta, 2).unwrap();
    let (csv, npz, npy) = (read("log.csv"), read("log.npz"), read("log_npy"));
    // Horizon 2: frames 28 and 29 of each episode have no row two steps on.
    assert_eq!(csv.summary.transitions, 12 * 28);
    for other in [&npz, &npy] {
        assert_same(other, &csv, true);
    }
    // LeRobot's columns are lists: named `observation.state[j]` as the 2-D array is.
    let lerobot_cols = with_action(&["observation.state"], "action");
    let read_as =
        |p: &str| Transitions::from_path(dir.join(p), &lerobot_cols, Label::Delta, 2).unwrap();
    let obs = read_as("obs.npz");
    assert_same(&obs, &csv, false);
    #[allow(unused_mut)]
    let mut formats = vec![("csv", &csv), ("npz", &npz), ("npy", &npy)];
    #[cfg(feature = "parquet")]
    let lerobot = read_as("lerobot");
    #[cfg(feature = "parquet")]
    {
        assert_same(&lerobot, &obs, true);
        formats.push(("lerobot", &lerobot));
    }
    // The same data trains the same model, to the byte.
    let checkpoint = |t: &Transitions, name: &str| -> Vec<u8> {
        let problem = ConstrainedProblem::unconstrained(SquaredError, everywhere());
        let vars = candle_nn::VarMap::new();
        let model = Mlp::seeded(&MlpConfig::paper(4, 2), &vars, "net", 1, &Device::Cpu).unwrap();
        let mut learning = ModelLearning::builder(problem, model, vars.all_vars(), t.data.clone())
            .batch_size(32)
            .seed(3)
            .build()
            .unwrap();
        let mut solver = PrimalDualConfig::default().build().unwrap();
        Trainer::new(&mut learning, &mut solver)
            .max_steps(30)
            .run()
            .unwrap();
        let path = dir.join(format!("{name}.safetensors"));
        vars.save(&path).unwrap();
        std::fs::read(path).unwrap()
    };
    let reference = checkpoint(&csv, "csv");
    for (name, t) in &formats[1..] {
        assert_eq!(checkpoint(t, name), reference, "{name}");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_two_dimensional_state_array_gives_one_column_per_entry() {
    let dir = temp("obs");
    write_logs(&dir);
    let one = Transitions::from_npz(
        dir.join("obs.npz"),
        &cols(&["observation.state"]),
        Label::NextState,
        1,
    )
    .unwrap();
    let two = Transitions::from_npz(dir.join("obs.npz"), &cols(&["x", "v"]), Label::NextState, 1)
        .unwrap();
    assert_eq!(
        one.data.table(Block::State).names(),
        ["observation.state[0]", "observation.state[1]"]
    );
    for b in [Block::State, Block::Action, Block::Target] {
        assert_eq!(values(&one.data, b), values(&two.data, b));
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn malformed_arrays_get_errors_that_name_the_file_the_array_and_the_index() {
    let dir = temp("bad");
    write_logs(&dir);
    let dev = Device::Cpu;
    let err = |p: &str, c: &EpisodeColumns| {
        Transitions::from_path(dir.join(p), c, Label::Delta, 1)
            .unwrap_err()
            .to_string()
    };
    // A missing array: the file and the arrays it has.
    let e = err("log.npz", &cols(&["x", "speed"]));
    assert!(
        e.contains("log.npz") && e.contains("no array `speed`") && e.contains("\"v\""),
        "{e}"
    );
    // A NaN: the array and its index.
    let mut v: Vec<f32> = (0..360).map(|i| i as f32).collect();
    v[41] = f32::NAN;
    let ids: Vec<i64> = (0..360).map(|i| i / 30).collect();
    let write =
        |name: &str, arrays: &[(&str, Tensor)]| Tensor::write_npz(arrays, dir.join(name)).unwrap();
    let base = |x: Vec<f32>| {
        vec![
            (
                "episode_index",
                Tensor::from_vec(ids.clone(), 360, &dev).unwrap(),
            ),
            ("x", Tensor::from_vec(x, 360, &dev).unwrap()),
        ]
    };
    write("nan.npz", &base(v));
    let plain = EpisodeColumns {
        state: vec!["x".into()],
        action: vec![],
        episode: "episode_index".into(),
        order: None,
        done: None,
    };
    let e = err("nan.npz", &plain);
    assert!(
        e.contains("nan.npz") && e.contains("row 41") && e.contains("`x`") && e.contains("NaN"),
        "{e}"
    );
    // An array of another length: its shape against the episode ids'.
    let mut short = base((0..360).map(|i| i as f32).collect());
    short[1].1 = Tensor::from_vec(vec![0f32; 359], 359, &dev).unwrap();
    write("short.npz", &short);
    let e = err("short.npz", &plain);
    assert!(
        e.contains("short.npz") && e.contains("`x` has shape [359]") && e.contains("(360,)"),
        "{e}"
    );
    // An id array of two columns.
    let mut wide = base((0..360).map(|i| i as f32).collect());
    wide[0].1 = Tensor::from_vec(vec![0i64; 720], (360, 2), &dev).unwrap();
    write("wide.npz", &wide);
    let e = err("wide.npz", &plain);
    assert!(e.contains("`episode_index` has 2 columns"), "{e}");
    // A file that is no archive: named, with what this build reads.
    std::fs::write(dir.join("junk.npz"), b"not a zip").unwrap();
    let e = err("junk.npz", &plain);
    assert!(e.contains("junk.npz") && e.contains("np.savez"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn an_npz_episode_spec_trains_from_the_cli() {
    let dir = temp("spec");
    write_logs(&dir);
    let spec = r#"name = "episodes_npz"
[data]
kind = "episodes"
path = "log.npz"
state = ["x", "v"]
action = ["u"]
episode = "episode_index"
order = "frame_index"
done = "next.done"
held_out = 0.25
[model]
hidden = [16]
[problem.objective]
function = { kind = "squared_error" }
[solver]
primal = { kind = "adam", lr = 1e-2 }
batch_size = 32
steps = 30
"#;
    let path = dir.join("spec.toml");
    std::fs::write(&path, spec).unwrap();
    let exp = suffice::spec::Experiment::load(&path, &suffice::spec::Registry::default()).unwrap();
    let (train, held) = exp.load_data().unwrap();
    assert_eq!((train.len(), held.len()), (9 * 29, 3 * 29));
    let out = dir.join("out");
    let report = crate::common::cli::train_in_process(&path, &out);
    assert!(
        report.starts_with("data: 12 episodes, 360 rows → 348 transitions"),
        "{report}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

fn mkfifo(path: &std::path::Path) {
    let ok = std::process::Command::new("mkfifo")
        .arg(path)
        .status()
        .unwrap();
    assert!(ok.success(), "mkfifo {}", path.display());
}

/// A FIFO where a file should be is refused at once (it would block the reader), and a
/// link out of a data folder is not followed; in every format that reads a folder or a
/// file by itself.
#[test]
fn fifos_and_links_out_of_data_folders_are_refused() {
    let dir = temp("gate");
    write_logs(&dir);
    let c = cols(&["x", "v"]);
    let refused = |p: &std::path::Path, c: &EpisodeColumns| {
        Transitions::from_path(p, c, Label::Delta, 1)
            .unwrap_err()
            .to_string()
    };
    let err = |p: &std::path::Path| refused(p, &c);
    // A FIFO as the .npz archive, as one .npy of a folder, and as a LeRobot chunk file.
    let fifo = dir.join("fifo.npz");
    mkfifo(&fifo);
    assert!(err(&fifo).contains("not a regular file"), "{}", err(&fifo));
    let npy = dir.join("log_npy");
    std::fs::rename(npy.join("x.npy"), dir.join("x_outside.npy")).unwrap();
    mkfifo(&npy.join("x.npy"));
    assert!(err(&npy).contains("not a regular file"), "{}", err(&npy));
    // The same .npy as a link to a file outside the folder.
    std::fs::remove_file(npy.join("x.npy")).unwrap();
    std::os::unix::fs::symlink(dir.join("x_outside.npy"), npy.join("x.npy")).unwrap();
    assert!(
        err(&npy).contains("outside the data folder"),
        "{}",
        err(&npy)
    );
    #[cfg(feature = "parquet")]
    {
        let lc = with_action(&["observation.state"], "action");
        let err = |p: &std::path::Path| refused(p, &lc);
        let set = dir.join("lerobot");
        let chunk = set.join("data/chunk-000");
        let file = std::fs::read_dir(&chunk)
            .unwrap()
            .next()
            .unwrap()
            .unwrap()
            .path();
        let outside = dir.join("outside.parquet");
        std::fs::rename(&file, &outside).unwrap();
        std::os::unix::fs::symlink(&outside, &file).unwrap();
        assert!(
            err(&set).contains("outside the data folder"),
            "{}",
            err(&set)
        );
        // The chunk folder itself as a link out.
        std::fs::remove_file(&file).unwrap();
        std::fs::rename(&outside, &file).unwrap();
        let moved = dir.join("chunk-elsewhere");
        std::fs::rename(&chunk, &moved).unwrap();
        std::os::unix::fs::symlink(&moved, &chunk).unwrap();
        assert!(
            err(&set).contains("outside the data folder"),
            "{}",
            err(&set)
        );
        std::fs::remove_file(&chunk).unwrap();
        std::fs::rename(&moved, &chunk).unwrap();
        assert!(Transitions::from_path(&set, &lc, Label::Delta, 1).is_ok());
        // A FIFO as a chunk file.
        std::fs::remove_file(&file).unwrap();
        mkfifo(&file);
        assert!(err(&set).contains("not a regular file"), "{}", err(&set));
    }
}
