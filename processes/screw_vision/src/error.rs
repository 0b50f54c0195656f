//! Why an image could not be processed.

use shared_types::validate::SampleError;

/// Why an image could not be processed.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// The frame failed validation (size, encoding, stride, a non-finite q, ...).
    #[error("camera/image rejected: {0}")]
    Frame(SampleError),
    /// OpenCV failed.
    #[error("OpenCV: {0}")]
    OpenCv(#[from] opencv::Error),
}
