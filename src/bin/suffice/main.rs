//! `suffice`: check, train and evaluate constrained-learning runs declared in TOML specs.
//! Everything is in [`suffice::cli`]; a program with its own models, regions or
//! functions calls [`suffice::cli::main_with`] with its registry instead.

// glibc's allocator page-faults on candle's large temporaries (docs/performance.md).
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    suffice::cli::main_with(suffice::spec::Registry::default())
}
