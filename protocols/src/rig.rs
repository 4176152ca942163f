//! The rig a protocol runs against: set Γ, quench, perturb, observe.
