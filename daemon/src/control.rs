//! The constant-amplitude feedback loop.
