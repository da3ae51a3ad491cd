//! Why a training run can fail: the one error type of the crate's run, evaluation and export paths.

use std::path::PathBuf;

use crate::config::ConfigError;
use crate::export::ExportError;
use crate::replay::ReplayError;

/// Why a run failed.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// File-system trouble, with the path.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The configuration was rejected.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The simulator configuration was rejected.
    #[error("simulator: {0}")]
    Env(#[from] spikedrive_highway::ConfigError),
    /// A sensor refused its geometry or input.
    #[error("sensor: {0}")]
    Sensor(#[from] spikedrive_highway::sensors::SensorError),
    /// A file or folder could not be written atomically.
    #[error(transparent)]
    Output(#[from] spikedrive_files::AtomicError),
    /// The preset's scene (policy frequency, sensor geometry) cannot be built.
    #[error("scene: {0}")]
    Scene(#[from] spikedrive_scene::SceneError),
    /// The replay buffer failed.
    #[error(transparent)]
    Replay(#[from] ReplayError),
    /// Export to, or import from, the runtime's format failed.
    #[error(transparent)]
    Export(#[from] ExportError),
    /// The runtime's model code failed.
    #[error(transparent)]
    Model(#[from] spikedrive_model::ModelError),
    /// The learning-curve picture could not be drawn.
    #[error("learning curve picture: {0}")]
    Picture(#[from] spikedrive_plot::PlotError),
    /// libtorch failed.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// The device name is unknown or the device is absent.
    #[error("device `{name}`: {reason}")]
    Device {
        /// The name given.
        name: String,
        /// What is wrong.
        reason: String,
    },
    /// A run folder's files are inconsistent or the folder is not what the command expects.
    #[error("run {}: {reason}", dir.display())]
    Folder {
        /// The run folder.
        dir: PathBuf,
        /// What is wrong.
        reason: String,
    },
}
