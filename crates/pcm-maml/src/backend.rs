//! The dynamics a run trains or adapts on, chosen by name: the physics twin or an LSTM
//! surrogate directory, behind one [`BatchDynamics`] type ([`AnyBatch`]).

use crate::MamlError;
use pcm_dynamics::twin::{Twin, TwinConfig};
use pcm_dynamics::{BatchDynamics, DynamicsError, Position, Pressures};
use pcm_env::ParBatch;
use std::path::PathBuf;

/// Which dynamics: `twin` or the path of a trained surrogate.
#[derive(Debug, Clone, PartialEq)]
pub enum DynamicsSpec {
    /// The physics twin with this configuration.
    Twin(TwinConfig),
    /// An LSTM surrogate saved in this directory.
    Surrogate(PathBuf),
}

impl DynamicsSpec {
    /// `"twin"` → the default twin; anything else is a surrogate directory.
    pub fn parse(s: &str) -> Self {
        if s == "twin" {
            Self::Twin(TwinConfig::default())
        } else {
            Self::Surrogate(PathBuf::from(s))
        }
    }

    /// A short description for logs and reports.
    pub fn describe(&self) -> String {
        match self {
            Self::Twin(_) => "twin".into(),
            Self::Surrogate(p) => format!("surrogate {}", p.display()),
        }
    }
}

/// A loaded backend that makes batches of B arms.
#[derive(Debug, Clone)]
pub struct Backend {
    spec: DynamicsSpec,
    twin: TwinConfig,
    surrogate: Option<pcm_dynamics::surrogate::Surrogate>,
}

impl Backend {
    /// Open the backend (load the surrogate).
    pub fn open(spec: DynamicsSpec) -> Result<Self, MamlError> {
        match &spec {
            DynamicsSpec::Twin(cfg) => {
                Twin::new(cfg.clone()).map_err(|e| MamlError::Config(format!("twin: {e}")))?;
                Ok(Self {
                    twin: cfg.clone(),
                    spec,
                    surrogate: None,
                })
            }
            DynamicsSpec::Surrogate(dir) => {
                let s = pcm_dynamics::surrogate::Surrogate::load(dir).map_err(|e| {
                    MamlError::Checkpoint {
                        path: dir.display().to_string(),
                        reason: format!("cannot load the surrogate: {e}"),
                    }
                })?;
                Ok(Self {
                    twin: TwinConfig::default(),
                    spec,
                    surrogate: Some(s),
                })
            }
        }
    }

    /// The specification.
    pub fn spec(&self) -> &DynamicsSpec {
        &self.spec
    }

    /// The twin configuration used as the workspace model (reachability of targets).
    pub fn twin_config(&self) -> &TwinConfig {
        &self.twin
    }

    /// `n` arms.
    pub fn batch(&self, n: usize) -> Result<AnyBatch, MamlError> {
        match &self.surrogate {
            Some(s) => Ok(AnyBatch::Surrogate(Box::new(s.batch(n)))),
            None => {
                let twin = Twin::new(self.twin.clone())
                    .map_err(|e| MamlError::Config(format!("twin: {e}")))?;
                Ok(AnyBatch::Twin(ParBatch::new(twin, n)))
            }
        }
    }
}

/// A batch of twins or of surrogate arms.
pub enum AnyBatch {
    /// Twins, stepped in parallel chunks.
    Twin(ParBatch<Twin>),
    /// The surrogate's native batch.
    Surrogate(Box<pcm_dynamics::surrogate::SurrogateBatch>),
}

macro_rules! each {
    ($self:ident, $b:ident => $e:expr) => {
        match $self {
            AnyBatch::Twin($b) => $e,
            AnyBatch::Surrogate($b) => $e,
        }
    };
}

impl BatchDynamics for AnyBatch {
    fn len(&self) -> usize {
        each!(self, b => b.len())
    }
    fn dt(&self) -> f64 {
        each!(self, b => b.dt())
    }
    fn p_max(&self) -> f64 {
        each!(self, b => b.p_max())
    }
    fn reset_arm(
        &mut self,
        arm: usize,
        pressures: &Pressures,
        seed: u64,
    ) -> Result<Position, DynamicsError> {
        each!(self, b => b.reset_arm(arm, pressures, seed))
    }
    fn step_all(
        &mut self,
        commands: &[Pressures],
        positions: &mut [Position],
    ) -> Result<(), DynamicsError> {
        each!(self, b => b.step_all(commands, positions))
    }
}
