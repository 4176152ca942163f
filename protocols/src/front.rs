//! Front velocity β: dA/dt against the perimeter P(A) of the gaseous region.
