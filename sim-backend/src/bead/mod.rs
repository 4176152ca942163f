//! The paper's single bouncing bead: exact event-driven flights and impacts, and the paper's fixed-step method.

pub mod contact;
