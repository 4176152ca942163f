//! Rigs: the control loop joined to instruments or to the simulator, as protocols see them.
