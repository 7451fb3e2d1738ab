//! TOML experiment specs: every shipped spec validates, specs round-trip, malformed specs
//! fail with their location, and no input makes the loader panic.

#![allow(clippy::unwrap_used)]

use proptest::prelude::*;
use std::path::Path;
use suffice::prelude::*;
use suffice::spec::{Experiment, Registry, Spec};

const BASE: &str = r#"name = "base"

[data]
kind = "generated"
generator = "multiscale"
samples = 64
held_out = 0.25

[model]
hidden = [8, 8]
activation = "prelu"

[problem]
estimator = "joint"

[problem.objective]
function = { kind = "normalized_error" }
region = { kind = "norm_at_least", block = "target", delta = 0.1 }

[[problem.constraints]]
name = "small"
function = { kind = "error_norm" }
region = { kind = "not", region = { kind = "norm_at_least", block = "target", delta = 0.1 } }
epsilon = 0.1

[solver]
primal = { kind = "adam", lr = 1e-3 }
dual = { kind = "gradient_ascent", lr = 0.05 }
batch_size = 16
steps = 5
seed = 1
"#;

fn parse(text: &str) -> Result<Experiment> {
    Experiment::parse(text, Path::new("spec.toml"), &Registry::default())
}

/// The default names, and stand-ins for those of `examples/custom_model` (the shipped
/// `cartpole.toml` uses them; the example's own tests run it with the real ones).
fn shipped_names() -> Registry {
    let mut r = Registry::default();
    r.register_generator("cartpole", |n, seed| {
        let d = suffice::data::synthetic::multiscale(n, seed)?;
        Ok(d)
    })
    .register_function("angle_weighted", SquaredError)
    .register_region("near_goal", everywhere())
    .register_model("skip_net", |ctx| {
        candle_nn::linear(ctx.input, ctx.output, ctx.vb.pp("l")).map_err(Error::from)
    })
    // pendulum_episodes.toml's base (examples/episodes registers the real one).
    .register_base(
        "faulty_pendulum",
        candle_nn::Linear::new(
            candle_core::Tensor::zeros((2, 3), candle_core::DType::F32, &candle_core::Device::Cpu)
                .unwrap(),
            None,
        ),
    );
    r
}

#[test]
fn every_shipped_spec_validates_and_round_trips() {
    let mut seen = 0;
    let registry = shipped_names();
    for entry in std::fs::read_dir("constraints").unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let exp = Experiment::load(&path, &registry).unwrap_or_else(|e| panic!("{e}"));
            // spec → types → spec: the checked experiment writes back the same spec.
            let again = Experiment::parse(&exp.to_toml().unwrap(), &path, &registry).unwrap();
            assert_eq!(again.spec(), exp.spec(), "{}", path.display());
            seen += 1;
        }
    }
    assert!(seen >= 4, "only {seen} specs in constraints/");
}

#[test]
fn the_base_spec_builds_what_it_says() {
    let exp = parse(BASE).unwrap();
    assert_eq!(exp.problem().constraints()[0].name, "small");
    assert_eq!(exp.problem().constraints()[0].epsilon, 0.1);
    let (train, held) = exp.load_data().unwrap();
    assert_eq!((train.len(), held.len()), (48, 16));
    let spec: Spec = toml::from_str(&exp.to_toml().unwrap()).unwrap();
    assert_eq!(&spec, exp.spec());
}

/// `(replace this, with this, the field named, the line it is on)`.
const MALFORMED: &[(&str, &str, &str, usize)] = &[
    ("name = \"base\"", "name = \"\"", "name", 1),
    ("name = \"base\"", "nam = \"base\"", "nam", 1),
    ("samples = 64", "samples = 0", "data.samples", 6),
    ("samples = 64", "samples = -3", "samples", 6),
    ("held_out = 0.25", "held_out = 1.5", "data.held_out", 7),
    (
        "generator = \"multiscale\"",
        "generator = \"nope\"",
        "data.generator",
        5,
    ),
    ("kind = \"generated\"", "kind = \"parquet\"", "kind", 4),
    ("hidden = [8, 8]", "hidden = []", "model.hidden", 10),
    ("hidden = [8, 8]", "hidden = [8, 0]", "model.hidden[1]", 10),
    (
        "activation = \"prelu\"",
        "activation = \"gelu\"",
        "activation",
        11,
    ),
    (
        "activation = \"prelu\"",
        "activation = \"prelu\"\nresidual = \"eq7\"",
        "model.residual",
        12,
    ),
    (
        "estimator = \"joint\"",
        "estimator = \"median\"",
        "estimator",
        14,
    ),
    (
        "{ kind = \"normalized_error\" }",
        "{ kind = \"normalised_error\" }",
        "kind",
        17,
    ),
    (
        "{ kind = \"normalized_error\" }",
        "{ kind = \"normalized_error\", floor = 0 }",
        "problem.objective.function.floor",
        17,
    ),
    (
        "block = \"target\", delta = 0.1 }\n\n[[",
        "block = \"target\", delta = -0.1 }\n\n[[",
        "problem.objective.region.delta",
        18,
    ),
    (
        "block = \"target\", delta = 0.1 }\n\n[[",
        "block = \"label\", delta = 0.1 }\n\n[[",
        "block",
        18,
    ),
    (
        "name = \"small\"",
        "name = \"\"",
        "problem.constraints[0].name",
        21,
    ),
    (
        "epsilon = 0.1",
        "epsilon = -0.1",
        "problem.constraints[0].epsilon",
        24,
    ),
    (
        "epsilon = 0.1",
        "epsilon = inf",
        "problem.constraints[0].epsilon",
        24,
    ),
    ("epsilon = 0.1", "epsilon = \"0.1\"", "epsilon", 24),
    ("epsilon = 0.1", "eps = 0.1", "eps", 24),
    (
        "{ kind = \"not\", region = {",
        "{ kind = \"not\", regions = {",
        "regions",
        23,
    ),
    (
        "kind = \"adam\", lr = 1e-3",
        "kind = \"adam\", lr = 0",
        "solver.primal.lr",
        27,
    ),
    (
        "kind = \"adam\", lr = 1e-3",
        "kind = \"adam\", lr = 1e-3, beta1 = 1.0",
        "solver.primal.beta1",
        27,
    ),
    (
        "kind = \"adam\", lr = 1e-3",
        "kind = \"rmsprop\", lr = 1e-3",
        "kind",
        27,
    ),
    (
        "kind = \"gradient_ascent\", lr = 0.05",
        "kind = \"gradient_ascent\", lr = -1",
        "solver.dual.lr",
        28,
    ),
    (
        "kind = \"gradient_ascent\", lr = 0.05",
        "kind = \"nu_pi\", lr = 0.1, nu = 1.0",
        "solver.dual.nu",
        28,
    ),
    ("batch_size = 16", "batch_size = 0", "solver.batch_size", 29),
    ("steps = 5", "steps = 0", "solver.steps", 30),
    ("steps = 5", "epochs = 2\nsteps = 5", "solver.epochs", 30),
    ("steps = 5\n", "", "solver.steps", 26),
    ("[solver]", "[solvers]", "solvers", 26),
    ("lr = 1e-3 }", "lr = 1e-3", "kind", 28), // where the parser notices the missing brace
    // The training controls (#22).
    (
        "steps = 5\n",
        "steps = 5\nschedule = { kind = \"step\", every = 10, factor = 2.0 }\n",
        "solver.schedule.factor",
        31,
    ),
    (
        "steps = 5\n",
        "steps = 5\nschedule = { kind = \"cosine\", steps = 0 }\n",
        "solver.schedule.steps",
        31,
    ),
    (
        "steps = 5\n",
        "steps = 5\nclip_grad_norm = -1.0\n",
        "solver.clip_grad_norm",
        31,
    ),
    (
        "steps = 5\n",
        "steps = 5\ngroups = [{ prefix = \"net.l0\", lr_scale = 0 }]\n",
        "solver.groups[0].lr_scale",
        31,
    ),
    (
        "steps = 5\n",
        "steps = 5\nvalidation = { every = 0 }\n",
        "solver.validation.every",
        31,
    ),
    (
        "kind = \"adam\", lr = 1e-3",
        "kind = \"adam\", lr = 1e-3, weight_decay = -0.1",
        "solver.primal.weight_decay",
        27,
    ),
    (
        "epsilon = 0.1",
        "epsilon = 0.1\nfeasibility = { atol = -1.0, rtol = 0.0 }",
        "problem.constraints[0].feasibility",
        25,
    ),
    ("hidden = [8, 8]", "kind = \"custom\"", "model.kind", 10),
    (
        "activation = \"prelu\"",
        "activation = \"prelu\"\nname = \"mine\"",
        "model.name",
        12,
    ),
    (
        "hidden = [8, 8]\nactivation = \"prelu\"",
        "kind = \"custom\"\nname = \"mine\"",
        "model.name",
        11,
    ),
];

#[test]
fn controls_that_cannot_take_effect_are_refused_by_field() {
    let warm = BASE.replacen(
        "steps = 5\n",
        "steps = 5\nschedule = { kind = \"constant\", warmup = 5 }\n",
        1,
    );
    let e = parse(&warm).unwrap_err().to_string();
    assert!(
        e.contains("solver.schedule.warmup") && e.contains("run of 5"),
        "{e}"
    );
    let groups = BASE.replacen(
        "steps = 5\n",
        "steps = 5\ngroups = [{ prefix = \"net\", lr_scale = 0.5 }, { prefix = \"net.l0\", lr_scale = 2.0 }]\n",
        1,
    );
    let e = parse(&groups).unwrap_err().to_string();
    assert!(
        e.contains("groups[1].prefix") && e.contains("groups[0]"),
        "{e}"
    );
}

#[test]
fn the_training_controls_parse_round_trip_and_reach_the_solver() {
    let text = BASE.replacen(
        "steps = 5\n",
        "steps = 6\nschedule = { kind = \"cosine\", steps = 100, floor = 0.1, warmup = 5 }\n\
         clip_grad_norm = 2.0\ngroups = [{ prefix = \"net.l0\", lr_scale = 0.5 }]\n\
         validation = { every = 2, patience = 3 }\n",
        1,
    );
    let exp = parse(&text).unwrap();
    let s = &exp.spec().solver;
    assert_eq!(
        s.schedule,
        suffice::solver::Schedule::Cosine {
            steps: 100,
            floor: 0.1,
            warmup: 5
        }
    );
    let v = s.validation.as_ref().unwrap();
    assert_eq!((v.every, v.patience, v.keep_best), (2, Some(3), true));
    let c = exp.solver();
    assert_eq!((c.clip_grad_norm, c.groups.len()), (Some(2.0), 1));
    let again = parse(&exp.to_toml().unwrap()).unwrap();
    assert_eq!(again.spec(), exp.spec());
    // Validation scores the held-out rows: without any it is refused at its key.
    let e = parse(&text.replacen("held_out = 0.25\n", "", 1))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("`solver.validation`") && e.contains("data.held_out"),
        "{e}"
    );
}

#[test]
fn malformed_specs_fail_with_their_location() {
    assert!(MALFORMED.len() >= 25);
    let mut wrong = Vec::new();
    for (from, to, field, line) in MALFORMED {
        assert!(BASE.contains(from), "base lacks {from:?}");
        let text = BASE.replacen(from, to, 1);
        match parse(&text) {
            Err(Error::Spec {
                file,
                line: l,
                column,
                field: f,
                message,
            }) => {
                assert_eq!(file, Path::new("spec.toml"));
                assert!(column >= 1);
                assert!(!message.is_empty());
                if f != *field || l != *line {
                    wrong.push(format!(
                        "{to:?}: got `{f}` at line {l} ({message}), want `{field}` at {line}"
                    ));
                }
            }
            Err(e) => panic!("{to:?}: not a spec error: {e}"),
            Ok(_) => panic!("{to:?} was accepted"),
        }
    }
    assert!(wrong.is_empty(), "{}", wrong.join("\n"));
}

#[test]
fn unknown_kinds_list_the_known_ones() {
    let err = parse(&BASE.replacen("kind = \"adam\"", "kind = \"lion\"", 1))
        .unwrap_err()
        .to_string();
    assert!(err.contains("adam") && err.contains("sgd"), "{err}");
    let err = parse(&BASE.replacen("kind = \"not\"", "kind = \"xor\"", 1))
        .unwrap_err()
        .to_string();
    for k in [
        "everywhere",
        "norm_at_least",
        "box",
        "half_space",
        "and",
        "or",
        "not",
        "custom",
    ] {
        assert!(err.contains(k), "{err}");
    }
}

#[test]
fn user_regions_functions_and_bases_are_found_by_name() {
    let mut reg = Registry::default();
    reg.register_region(
        "positive_action",
        |b: &Batch| -> Result<candle_core::Tensor> {
            Ok(b.block(Block::Action)
                .squeeze(1)?
                .ge(0.0)?
                .to_dtype(candle_core::DType::F32)?)
        },
    );
    reg.register_function(
        "l1",
        |p: &candle_core::Tensor, b: &Batch| -> Result<candle_core::Tensor> {
            Ok(p.sub(b.target())?.abs()?.sum(1)?)
        },
    );
    reg.register_base("zero", |x: &candle_core::Tensor| {
        x.narrow(1, 0, 3)?.zeros_like()
    });
    let text = BASE
        .replacen("{ kind = \"error_norm\" }", "{ kind = \"custom\", name = \"l1\" }", 1)
        .replacen(
            "{ kind = \"not\", region = { kind = \"norm_at_least\", block = \"target\", delta = 0.1 } }",
            "{ kind = \"custom\", name = \"positive_action\" }",
            1,
        )
        .replacen("activation = \"prelu\"", "activation = \"prelu\"\nresidual = \"zero\"", 1);
    let exp = Experiment::parse(&text, Path::new("spec.toml"), &reg).unwrap();
    let (train, _) = exp.load_data().unwrap();
    let vm = candle_nn::VarMap::new();
    let model = exp
        .build_model(&train, &vm, &candle_core::Device::Cpu)
        .unwrap();
    let mut learning = ModelLearning::new(
        exp.problem().clone(),
        model,
        vm.all_vars(),
        train,
        16,
        0,
        &candle_core::Device::Cpu,
    )
    .unwrap();
    let mut solver = exp.solver().build().unwrap();
    let report = Trainer::new(&mut learning, &mut solver)
        .max_steps(3)
        .run()
        .unwrap();
    assert!(report.constraints[0].value.is_finite());
    // Without the registration, the name is an error that says what is registered.
    let err = parse(&text).unwrap_err().to_string();
    assert!(
        err.contains("none are registered") || err.contains("no "),
        "{err}"
    );
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn random_bytes_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..400)) {
        let text = String::from_utf8_lossy(&bytes);
        let _ = parse(&text);
    }

    #[test]
    fn mutated_specs_never_panic(pos in 0usize..2000, len in 0usize..12, insert in "[ -~\n]{0,12}") {
        let mut text = BASE.to_string();
        let start = pos % text.len();
        let mut end = (start + len).min(text.len());
        while !text.is_char_boundary(end) { end -= 1; }
        let mut start = start.min(end);
        while !text.is_char_boundary(start) { start -= 1; }
        text.replace_range(start..end, &insert);
        if let Ok(exp) = parse(&text) {
            // Whatever parses, builds and loads without panicking too.
            let _ = exp.load_data();
        }
    }
}

#[test]
fn an_empty_solver_section_has_the_solvers_own_defaults() {
    let s: suffice::spec::schema::SolverSpec =
        toml::from_str("primal = { kind = \"adam\", lr = 1e-3 }\nbatch_size = 8\nsteps = 1\n")
            .unwrap();
    assert_eq!(s.config(&[]), PrimalDualConfig::default());
}

/// Names are compared as a reader sees them: NFC "é" and NFD "e\u{301}" are one name,
/// and a pointwise constraint may not take an expected constraint's name.
#[test]
fn term_names_are_unique_after_normalisation_and_across_kinds() {
    let twice = BASE.replace(
        "[solver]",
        "[[problem.constraints]]\nname = \"sma\u{6c}l\u{65}\u{301}\"\nfunction = { kind = \"error_norm\" }\nepsilon = 0.1\n\n[solver]",
    );
    let composed = twice.replace("name = \"small\"", "name = \"small\u{e9}\"");
    let e = parse(&composed).unwrap_err().to_string();
    assert!(
        e.contains("problem.constraints[1].name") && e.contains("also problem.constraints[0]"),
        "{e}"
    );
    let pointwise = BASE.replace(
        "[solver]",
        "[[problem.pointwise]]\nname = \"small\"\nfunction = { kind = \"error_norm\" }\nregion = { kind = \"norm_below\", block = \"target\", delta = 0.1 }\nepsilon = 0.5\n\n[solver]",
    );
    let e = parse(&pointwise).unwrap_err().to_string();
    assert!(
        e.contains("problem.pointwise[0].name") && e.contains("names problem.constraints[0] too"),
        "{e}"
    );
    // The builder refuses both as well.
    let k = norm_at_least(Block::Target, 0.1).unwrap();
    let e = ConstrainedProblem::builder()
        .objective(SquaredError, everywhere())
        .constraint("caf\u{e9}", ErrorNorm, k, 0.1)
        .constraint("cafe\u{301}", ErrorNorm, k, 0.1)
        .build()
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("constraints[1].name") && e.contains("also constraints[0]"),
        "{e}"
    );
    let e = ConstrainedProblem::builder()
        .objective(SquaredError, everywhere())
        .constraint("small", ErrorNorm, k, 0.1)
        .pointwise("small", ErrorNorm, k.not(), 0.5)
        .build()
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("pointwise[0].name") && e.contains("also the name of constraints[0]"),
        "{e}"
    );
}

/// `--set KEY=VALUE` and `Experiment::load_with`: values by dotted key, into tables that
/// exist or not and into arrays by index, then every check of a spec file.
#[test]
fn overrides_set_values_by_key_and_are_checked_like_the_file() {
    let dir = std::env::temp_dir().join(format!("suffice-overrides-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("base.toml");
    std::fs::write(&path, BASE).unwrap();
    let set = |args: &[&str]| {
        let o: Vec<_> = args
            .iter()
            .map(|a| suffice::spec::parse_override(a).unwrap())
            .collect();
        Experiment::load_with(&path, &Registry::default(), &o)
    };
    let exp = set(&[
        "solver.steps=800",
        "solver.seed=4",
        "name=sweep-4",
        "model.hidden=[64, 64]",
        "problem.constraints[0].epsilon=0.25",
        "solver.schedule={ kind = \"cosine\", steps = 800 }",
    ])
    .unwrap();
    let s = exp.spec();
    assert_eq!(
        (s.solver.steps, s.solver.seed, s.name.as_str()),
        (Some(800), 4, "sweep-4")
    );
    assert_eq!(s.model.hidden, [64, 64]);
    assert_eq!(exp.problem().constraints()[0].epsilon, 0.25);
    assert!(exp.output_dir().unwrap().ends_with("sweep-4"));
    // Each refusal names what it refuses.
    let e = set(&["solver.primal.lr=-1"]).unwrap_err().to_string();
    assert!(
        e.contains("solver.primal") && e.contains("--set applied"),
        "{e}"
    );
    let e = set(&["problem.constraints[3].epsilon=1"])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("--set problem.constraints[3].epsilon")
            && e.contains("index 3 of an array of 1"),
        "{e}"
    );
    let e = set(&["solver.unknown_field=1"]).unwrap_err().to_string();
    assert!(e.contains("unknown_field"), "{e}");
    assert!(suffice::spec::parse_override("no-equals").is_err());
    // No overrides: the file as it is.
    assert_eq!(set(&[]).unwrap().spec(), parse(BASE).unwrap().spec());
    std::fs::remove_dir_all(&dir).unwrap();
}
