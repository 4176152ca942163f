//! The simulated camera: renders the layer as the rig sees it, only when a frame is asked for.
