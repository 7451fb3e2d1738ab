//! What Table 1 trains: which network on which label ([`Kind`]), under which learning
//! problem ([`Reading`]), and the pairs of the two the table reports ([`Variant`]).

use crate::experiments::Settings;
use candle_core::{Device, Module};
use lab::ball_paddle::analytic::Analytic;
use lab::ball_paddle::model::PaddleModel;
use suffice::prelude::*;

/// Which network, trained on which label.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// The network predicts `f(s, a)`.
    Full,
    /// The network predicts `f − f̂` over the analytic model; the regions and the
    /// normalisation of Eq. 5 read the full label `f`.
    Residual,
    /// The same network, with the regions and the normalisation on the residual label
    /// `f − f̂` (it is trained as a full model of `f − f̂`).
    ResidualLabel,
}

impl Kind {
    /// A name for tables.
    pub fn name(self) -> &'static str {
        match self {
            Kind::Full => "full",
            Kind::Residual => "residual",
            Kind::ResidualLabel => "residual, K on f − f̂",
        }
    }

    /// A name for files.
    pub fn file(self) -> &'static str {
        match self {
            Kind::Full => "full",
            Kind::Residual => "residual",
            Kind::ResidualLabel => "residual_label",
        }
    }

    /// Whether the network adds to the analytic base.
    pub fn residual(self) -> bool {
        self != Kind::Full
    }
}

/// Which learning problem.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reading {
    /// Eq. 1: `min E‖φ − f‖`.
    Unconstrained,
    /// Eq. 5 over whole rows: `K = {‖f‖ ≥ δ}`.
    Rows,
    /// Eq. 5 per component: `K_j = {|f_j| ≥ δ}`, the conditional estimator (the spec's).
    Components,
    /// The same with the joint estimator (the paper's batch mean).
    ComponentsJoint,
}

impl Reading {
    /// A name for tables and files.
    pub fn name(self) -> &'static str {
        match self {
            Reading::Unconstrained => "unconstrained",
            Reading::Rows => "Eq. 5 rows",
            Reading::Components => "Eq. 5 components",
            Reading::ComponentsJoint => "Eq. 5 components, joint",
        }
    }

    /// A name for files.
    pub fn file(self) -> &'static str {
        match self {
            Reading::Unconstrained => "unconstrained",
            Reading::Rows => "rows",
            Reading::Components => "components",
            Reading::ComponentsJoint => "components_joint",
        }
    }

    /// Its learning problem.
    pub fn problem(self, s: &Settings) -> ConstrainedProblem {
        match self {
            Reading::Unconstrained => ConstrainedProblem::unconstrained(ErrorNorm, everywhere()),
            Reading::Rows => s.problem.clone(),
            Reading::Components => s.components.clone(),
            Reading::ComponentsJoint => s.components.clone().with_estimator(Estimator::Joint),
        }
    }
}

/// One row of Table 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Variant {
    /// The network and its label.
    pub kind: Kind,
    /// The learning problem.
    pub reading: Reading,
}

/// Table 1's models in table order: the full ones, then the residual ones; each family's
/// unconstrained model first, the one its constrained models are compared with.
pub const VARIANTS: [Variant; 8] = [
    Variant::new(Kind::Full, Reading::Unconstrained),
    Variant::new(Kind::Full, Reading::Rows),
    Variant::new(Kind::Full, Reading::Components),
    Variant::new(Kind::Full, Reading::ComponentsJoint),
    Variant::new(Kind::Residual, Reading::Unconstrained),
    Variant::new(Kind::Residual, Reading::Rows),
    Variant::new(Kind::Residual, Reading::Components),
    Variant::new(Kind::ResidualLabel, Reading::Components),
];

impl Variant {
    /// `kind` under `reading`.
    pub const fn new(kind: Kind, reading: Reading) -> Self {
        Variant { kind, reading }
    }

    /// A name for tables.
    pub fn name(self) -> String {
        format!("{}, {}", self.kind.name(), self.reading.name())
    }

    /// A name for files.
    pub fn file(self) -> String {
        format!("{}_{}", self.kind.file(), self.reading.file())
    }

    /// The unconstrained model of the same family (full or residual): what it is
    /// compared with. `None` for that model itself.
    pub fn baseline(self) -> Option<Variant> {
        let family = if self.kind.residual() {
            Kind::Residual
        } else {
            Kind::Full
        };
        let base = Variant::new(family, Reading::Unconstrained);
        (base != self).then_some(base)
    }
}

/// `data` with its labels replaced by the residual `f − f̂(s, a)` of `base`.
pub fn residual_labels(data: &Dataset, base: Analytic) -> Result<Dataset> {
    let analytic = PaddleModel::analytic(base);
    let mut residual = Vec::with_capacity(data.len() * data.dim(Block::Target));
    for batch in data.chunks(4096, &Device::Cpu) {
        let batch = batch?;
        let r = (batch.target() - analytic.forward(batch.input())?)?;
        residual.extend(r.flatten_all()?.to_vec1::<f32>()?);
    }
    let target = Table::new(data.table(Block::Target).names().to_vec(), residual)?;
    Dataset::new(
        data.table(Block::State).clone(),
        data.table(Block::Action).clone(),
        target,
    )
}
