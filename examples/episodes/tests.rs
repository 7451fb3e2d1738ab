//! The episode example: its logs are the same bytes every time, the spec checks and
//! trains through the example's registry, and its report says what was built.

#![allow(clippy::unwrap_used)]

use std::process::ExitCode;

#[test]
fn the_logs_repeat_and_the_spec_trains_from_them() {
    let dir = std::env::temp_dir().join(format!("suffice-episodes-ex-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    super::log::write_logs(&dir).unwrap();
    let episode = "lerobot/data/chunk-000/episode_000007.parquet";
    let first = [
        std::fs::read(dir.join("log.npz")).unwrap(),
        std::fs::read(dir.join(episode)).unwrap(),
    ];
    super::log::write_logs(&dir).unwrap();
    assert_eq!(first[0], std::fs::read(dir.join("log.npz")).unwrap());
    assert_eq!(first[1], std::fs::read(dir.join(episode)).unwrap());
    // The shipped spec on these logs, shorter.
    let text = std::fs::read_to_string("constraints/pendulum_episodes.toml")
        .unwrap()
        .replace("../target/suffice/episodes/", "")
        .replace("steps = 8000", "steps = 40");
    let spec = dir.join("pendulum_episodes.toml");
    std::fs::write(&spec, &text).unwrap();
    // The same spec on log.npz: the same episodes, so the same transitions and model.
    let npz = dir.join("pendulum_npz.toml");
    assert!(text.contains("path = \"lerobot\""), "{text}");
    std::fs::write(
        &npz,
        text.replace("path = \"lerobot\"", "path = \"log.npz\""),
    )
    .unwrap();
    let train = |spec: &std::path::Path, out: &std::path::Path| {
        let mut registry = suffice::spec::Registry::default();
        registry.register_base("faulty_pendulum", super::log::FaultyDelta);
        suffice::cli::run(
            registry,
            [
                "episodes",
                "--quiet",
                "train",
                spec.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ],
        )
    };
    let (out, out_npz) = (dir.join("out"), dir.join("out_npz"));
    let code = train(&spec, &out);
    // 40 steps need not meet ε: the run then exits 3 (trained, a constraint not met).
    assert!(
        code == ExitCode::SUCCESS || code == ExitCode::from(3),
        "{code:?}"
    );
    assert_eq!(train(&npz, &out_npz), code);
    let weights = |o: &std::path::Path| std::fs::read(o.join("checkpoint.safetensors")).unwrap();
    assert_eq!(weights(&out), weights(&out_npz));
    let report = std::fs::read_to_string(out.join("report.txt")).unwrap();
    // 400 episodes of 50 steps; the last of each is done: 49 transitions each.
    assert!(
        report.starts_with("data: 400 episodes, 20000 rows → 19600 transitions"),
        "{report}"
    );
    assert!(report.contains("small_residual_error"), "{report}");
    // Without the base registered the spec is refused at `data.residual`.
    let code = suffice::cli::run(
        suffice::spec::Registry::default(),
        ["episodes", "--quiet", "check", spec.to_str().unwrap()],
    );
    assert_ne!(code, ExitCode::SUCCESS);
    std::fs::remove_dir_all(&dir).unwrap();
}
