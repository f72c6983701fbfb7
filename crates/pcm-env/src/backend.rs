//! The dynamics an environment runs on, chosen by name: `"twin"`, `"twin:PATH.toml"` (a plant:
//! a twin described by a TOML file of [`TwinConfig`]'s fields) or the directory of a saved LSTM
//! surrogate, behind one [`Dynamics`] type ([`AnyArm`]) and one [`BatchDynamics`] type
//! ([`AnyBatch`]), so that callers (the Python binding, training, the CLI) write one code path.

use std::path::{Path, PathBuf};

use pcm_core::{BatchDynamics, Dynamics, DynamicsError, Position, Pressures};
use pcm_surrogate::{Surrogate, SurrogateBatch};
use pcm_twin::{Twin, TwinBatch, TwinConfig};

use crate::error::EnvError;

/// A loaded backend: the twin (with its configuration) or a surrogate, plus the twin
/// configuration that defines the reachable workspace for task sampling (a surrogate imitates
/// that twin).
#[derive(Debug, Clone)]
pub enum DynamicsSource {
    /// The physics twin.
    Twin(TwinConfig),
    /// A plant: the twin described by the TOML file `path` (`twin:PATH`).
    Plant {
        /// The plant's configuration (the file's fields, the rest default).
        config: TwinConfig,
        /// The plant file.
        path: PathBuf,
    },
    /// An LSTM surrogate loaded from `dir`; `workspace` is the twin used for reachability.
    Surrogate {
        /// The loaded model (one arm, settled at rest).
        model: Box<Surrogate>,
        /// Where it was loaded from.
        dir: PathBuf,
        /// The twin configuration used as the workspace model.
        workspace: TwinConfig,
    },
}

impl DynamicsSource {
    /// Open `name`: `"twin"` → the twin with configuration `twin`; `"twin:PATH"` → the plant
    /// described by the TOML file PATH (any subset of [`TwinConfig`]'s fields, the rest default;
    /// `twin` is not used), which is also its workspace; anything else is the directory of a
    /// saved surrogate (`surrogate.safetensors` + `surrogate.json`), with `twin` as its
    /// workspace model. The twin configuration is validated either way; a plant file that
    /// cannot be read, has an unknown key or an out-of-range value is [`EnvError::TwinFile`],
    /// naming the file and the key or field.
    pub fn open(name: &str, twin: TwinConfig) -> Result<Self, EnvError> {
        if let Some(path) = name.strip_prefix("twin:") {
            let config = TwinConfig::load(path)?;
            return Ok(Self::Plant {
                config,
                path: PathBuf::from(path),
            });
        }
        twin.validate()?;
        if name == "twin" {
            return Ok(Self::Twin(twin));
        }
        let dir = PathBuf::from(name);
        let model = Surrogate::load(&dir)?;
        Ok(Self::Surrogate {
            model: Box::new(model),
            dir,
            workspace: twin,
        })
    }

    /// The twin configuration that defines the reachable workspace.
    pub fn workspace(&self) -> &TwinConfig {
        match self {
            Self::Twin(c) | Self::Plant { config: c, .. } => c,
            Self::Surrogate { workspace, .. } => workspace,
        }
    }

    /// The surrogate directory, if this is a surrogate.
    pub fn surrogate_dir(&self) -> Option<&Path> {
        match self {
            Self::Twin(_) | Self::Plant { .. } => None,
            Self::Surrogate { dir, .. } => Some(dir),
        }
    }

    /// A short description for logs: `twin`, `twin:PATH` or `surrogate DIR`.
    pub fn describe(&self) -> String {
        match self {
            Self::Twin(_) => "twin".into(),
            Self::Plant { path, .. } => format!("twin:{}", path.display()),
            Self::Surrogate { dir, .. } => format!("surrogate {}", dir.display()),
        }
    }

    /// One arm.
    pub fn arm(&self) -> Result<AnyArm, EnvError> {
        match self {
            Self::Twin(c) | Self::Plant { config: c, .. } => {
                Ok(AnyArm::Twin(Twin::new(c.clone())?))
            }
            Self::Surrogate { model, .. } => Ok(AnyArm::Surrogate((**model).clone())),
        }
    }

    /// `n` arms stepped together: the batched twin ([`TwinBatch`]: structure of arrays,
    /// vectorised over arms, parallel over groups; every arm bit for bit the scalar twin) or
    /// the surrogate's native batch (one forward pass for all arms).
    pub fn batch(&self, n: usize) -> Result<AnyBatch, EnvError> {
        match self {
            Self::Twin(c) | Self::Plant { config: c, .. } => {
                Ok(AnyBatch::Twin(TwinBatch::new(c.clone(), n)?))
            }
            Self::Surrogate { model, .. } => Ok(AnyBatch::Surrogate(Box::new(model.batch(n)))),
        }
    }
}

/// One arm: the physics twin or the LSTM surrogate.
// One value per environment, stepped in the hot loop: kept inline rather than boxed.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
pub enum AnyArm {
    /// The physics twin.
    Twin(Twin),
    /// The LSTM surrogate.
    Surrogate(Surrogate),
}

macro_rules! each_arm {
    ($self:expr, $a:ident => $e:expr) => {
        match $self {
            AnyArm::Twin($a) => $e,
            AnyArm::Surrogate($a) => $e,
        }
    };
}

impl Dynamics for AnyArm {
    fn dt(&self) -> f64 {
        each_arm!(self, a => a.dt())
    }
    fn p_max(&self) -> f64 {
        each_arm!(self, a => a.p_max())
    }
    fn reset(&mut self, pressures: &Pressures, seed: u64) -> Result<Position, DynamicsError> {
        each_arm!(self, a => a.reset(pressures, seed))
    }
    fn step(&mut self, command: &Pressures) -> Result<Position, DynamicsError> {
        each_arm!(self, a => a.step(command))
    }
}

/// B arms stepped together: the batched twin, or the surrogate's batched forward pass.
#[derive(Debug, Clone)]
pub enum AnyBatch {
    /// Twins, stepped together in SIMD groups, the groups in parallel over rayon.
    Twin(TwinBatch),
    /// The surrogate's native batch (one matrix product per gate block per step).
    Surrogate(Box<SurrogateBatch>),
}

macro_rules! each_batch {
    ($self:expr, $b:ident => $e:expr) => {
        match $self {
            AnyBatch::Twin($b) => $e,
            AnyBatch::Surrogate($b) => $e,
        }
    };
}

impl BatchDynamics for AnyBatch {
    fn len(&self) -> usize {
        each_batch!(self, b => b.len())
    }
    fn dt(&self) -> f64 {
        each_batch!(self, b => b.dt())
    }
    fn p_max(&self) -> f64 {
        each_batch!(self, b => b.p_max())
    }
    fn reset_arm(
        &mut self,
        arm: usize,
        pressures: &Pressures,
        seed: u64,
    ) -> Result<Position, DynamicsError> {
        each_batch!(self, b => b.reset_arm(arm, pressures, seed))
    }
    fn step_all(
        &mut self,
        commands: &[Pressures],
        positions: &mut [Position],
    ) -> Result<(), DynamicsError> {
        each_batch!(self, b => b.step_all(commands, positions))
    }
    fn reset_masked(
        &mut self,
        mask: &[bool],
        pressures: &[Pressures],
        seeds: &[u64],
        positions: &mut [Position],
    ) -> Result<(), DynamicsError> {
        each_batch!(self, b => b.reset_masked(mask, pressures, seeds, positions))
    }
}
