//! Why a set of simulated-shaker parameters was refused (the shaker's and the plant's alike).

/// Why a set of shaker parameters was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid simulated-shaker parameter `{field}`: {message}")]
pub struct ShakerParamError {
    pub field: &'static str,
    pub message: String,
}
