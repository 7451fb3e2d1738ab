//! The flags every experiment has, for an example to flatten into its own clap struct:
//!
//! ```no_run
//! #[derive(clap::Parser)]
//! struct Args {
//!     #[command(flatten)]
//!     common: lab::args::Common,
//!     /// The example's own flag.
//!     #[arg(long)]
//!     levers: bool,
//! }
//! ```

use std::path::PathBuf;

/// `--quick`, `--out DIR` and `--seeds N`.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct Common {
    /// Run the same experiment small, in seconds (what the tests run).
    #[arg(long)]
    pub quick: bool,
    /// Where the outputs go.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,
    /// Training seeds per model, instead of the spec's.
    #[arg(long, value_name = "N", value_parser = clap::value_parser!(u64).range(1..))]
    pub seeds: Option<u64>,
}

impl Common {
    /// `--out`, or `target/suffice/<name>` (`<name>_quick` with `--quick`).
    pub fn out_or(&self, name: &str) -> PathBuf {
        self.out.clone().unwrap_or_else(|| {
            let folder = if self.quick {
                format!("{name}_quick")
            } else {
                name.to_string()
            };
            PathBuf::from("target/suffice").join(folder)
        })
    }

    /// `--seeds`, or `default`.
    pub fn seeds_or(&self, default: usize) -> usize {
        self.seeds.map_or(default, |n| n as usize)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Args {
        #[command(flatten)]
        common: Common,
    }

    #[test]
    fn flags_and_defaults() {
        let a = Args::try_parse_from(["x", "--quick", "--seeds", "3"]).expect("parses");
        assert_eq!(
            a.common.out_or("pd"),
            PathBuf::from("target/suffice/pd_quick")
        );
        assert_eq!(a.common.seeds_or(5), 3);
        let b = Args::try_parse_from(["x", "--out", "/tmp/o"]).expect("parses");
        assert_eq!(b.common.out_or("pd"), PathBuf::from("/tmp/o"));
        assert!(Args::try_parse_from(["x", "--seeds", "0"]).is_err());
        assert!(Args::try_parse_from(["x", "--bogus"]).is_err());
    }
}
